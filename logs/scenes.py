"""Payloads of the geometric topics: the posterior grid (``/ec/estimate``, foxglove.Grid), the
Voronoi partition (``/ec/partition``, foxglove.SceneUpdate) and the survey area with its holes
(``/ec/area``, foxglove.SceneUpdate, and ``/ec/area/geojson``, foxglove.GeoJSON for the Map
panel), built and decoded (pure)."""

from __future__ import annotations

import base64
import binascii
import json
import re
from typing import Any

import numpy as np
import shapely

from ecfleet.fleet.mavlink.frames import Geodetic, MissionFrame
from ecfleet.logs.topics import MAP_FRAME, stamp

_IDENTITY_POSE = {
    "position": {"x": 0.0, "y": 0.0, "z": 0.0},
    "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
}
_FLOAT32 = 7
_CELL_ID = re.compile(r"cell-([0-9]{1,9})")
_GRID_FIELDS = [("mean", 0, _FLOAT32), ("variance", 4, _FLOAT32)]


def grid_payload(k: int, grid: Any, mean: Any, variance: Any, ns: int) -> dict[str, Any]:
    """Payload of ``/ec/estimate`` (foxglove.Grid, fields mean and variance as FLOAT32).

    Rows run north and columns east, so in the ENU ``map`` frame x = east and y = north;
    lattice cells outside the domain are NaN.
    """
    rows, cols = (int(n) for n in grid.shape)
    mu = grid.to_lattice(np.asarray(mean, dtype=np.float64))
    var = grid.to_lattice(np.asarray(variance, dtype=np.float64))
    data = np.stack([mu, var], axis=-1).astype("<f4").reshape(rows, cols, 2)
    origin = np.asarray(grid.origin, dtype=np.float64)
    step = float(grid.step)
    return {
        "timestamp": stamp(ns),
        "frame_id": MAP_FRAME,
        "pose": {
            "position": {"x": float(origin[1]), "y": float(origin[0]), "z": 0.0},
            "orientation": dict(_IDENTITY_POSE["orientation"]),
        },
        "column_count": cols,
        "cell_size": {"x": step, "y": step},
        "row_stride": 8 * cols,
        "cell_stride": 8,
        "fields": [
            {"name": "mean", "offset": 0, "type": _FLOAT32},
            {"name": "variance", "offset": 4, "type": _FLOAT32},
        ],
        "data": base64.b64encode(data.tobytes()).decode("ascii"),
        "k": int(k),
    }


def decode_grid(payload: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """Mean and variance lattices, each of shape (rows, cols) float32, from a Grid payload.

    Raises
    ------
    ValueError
        Naming the field, for a payload that is not the mean/variance FLOAT32 layout of
        :func:`grid_payload` (a foreign or damaged Grid).
    """
    cols = payload.get("column_count")
    if isinstance(cols, bool) or not isinstance(cols, int) or cols < 1:
        raise ValueError(f"column_count must be an integer >= 1, got {cols!r}")
    if payload.get("cell_stride") != 8 or payload.get("row_stride") != 8 * cols:
        raise ValueError(
            f"cell_stride and row_stride must be 8 and {8 * cols} (two FLOAT32 fields), "
            f"got {payload.get('cell_stride')!r} and {payload.get('row_stride')!r}"
        )
    size = payload.get("cell_size")
    steps = [size.get(a) for a in ("x", "y")] if isinstance(size, dict) else []
    if not steps or not all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0 for v in steps
    ):
        raise ValueError(f"cell_size must have x and y > 0, got {size!r:.80}")
    fields = payload.get("fields")
    layout = [
        (f.get("name"), f.get("offset"), f.get("type"))
        for f in (fields if isinstance(fields, list) else [])
        if isinstance(f, dict)
    ]
    if layout != _GRID_FIELDS:
        raise ValueError(f"fields must be {_GRID_FIELDS} (name, offset, type), got {layout[:4]}")
    data = payload.get("data")
    try:
        raw = base64.b64decode(data if isinstance(data, str) else b"!", validate=True)
    except binascii.Error:
        raise ValueError("data must be base64 text") from None
    if not raw or len(raw) % (8 * cols):
        raise ValueError(f"data holds {len(raw)} bytes, not a whole number of {cols}-cell rows")
    lattice = np.frombuffer(raw, dtype="<f4").reshape(-1, cols, 2)
    return lattice[..., 0], lattice[..., 1]


_PALETTE = [
    (0.12, 0.47, 0.71),
    (1.0, 0.5, 0.05),
    (0.17, 0.63, 0.17),
    (0.84, 0.15, 0.16),
    (0.58, 0.4, 0.74),
    (0.55, 0.34, 0.29),
    (0.89, 0.47, 0.76),
    (0.5, 0.5, 0.5),
]


def _line_loop(
    ring: Any, color: tuple[float, float, float], thickness: float = 0.5
) -> dict[str, Any]:
    """A LINE_LOOP primitive through ``ring`` (m, 2) [north, east] (ENU: x = east, y = north)."""
    r, g, b = color
    return {
        "type": 1,
        "pose": {
            "position": dict(_IDENTITY_POSE["position"]),
            "orientation": dict(_IDENTITY_POSE["orientation"]),
        },
        "thickness": thickness,
        "scale_invariant": False,
        "points": [{"x": float(e), "y": float(n), "z": 0.0} for n, e in ring],
        "color": {"r": r, "g": g, "b": b, "a": 1.0},
        "colors": [],
        "indices": [],
    }


def _scene_entity(
    entity_id: str, lines: list[dict[str, Any]], metadata: dict[str, str], ns: int
) -> dict[str, Any]:
    return {
        "timestamp": stamp(ns),
        "frame_id": MAP_FRAME,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [{"key": k, "value": v} for k, v in metadata.items()],
        "arrows": [],
        "cubes": [],
        "spheres": [],
        "cylinders": [],
        "lines": lines,
        "triangles": [],
        "texts": [],
        "models": [],
    }


def _cell_rings(cell: Any) -> list[np.ndarray]:
    """The rings (m, 2) of a cell, its outline first: a Polygon's exterior and interiors, or
    those of each part of a MultiPolygon (a region split by a hole); none for an empty one."""
    rings = []
    for part in shapely.get_parts(cell):
        if isinstance(part, shapely.Polygon) and not part.is_empty:
            for ring in (part.exterior, *part.interiors):
                rings.append(np.asarray(ring.coords, dtype=np.float64)[:-1, :2])
    return rings


def _entity(k: int, vehicle: int, cell: Any, ns: int, index: int) -> dict[str, Any]:
    # Shapely coordinates are (north, east); ENU puts east on x and north on y.
    rings = _cell_rings(cell) or [np.zeros((0, 2))]
    color = _PALETTE[index % len(_PALETTE)]
    lines = [_line_loop(ring, color) for ring in rings]
    metadata = {"vehicle": str(int(vehicle)), "k": str(int(k))}
    return _scene_entity(f"cell-{int(vehicle)}", lines, metadata, ns)


_OUTLINE_COLOR = (1.0, 1.0, 1.0)
_HOLE_COLOR = (0.9, 0.1, 0.1)


def area_payload(vertices: Any, holes: Any, ns: int) -> dict[str, Any]:
    """Payload of ``/ec/area`` (foxglove.SceneUpdate): the survey area, entity ``area``.

    One LINE_LOOP for the outline (white), then one per hole (red, the no-fly zones); rings
    are (m, 2) [north, east] metres in the mission frame.
    """
    lines = [_line_loop(np.asarray(vertices, dtype=np.float64), _OUTLINE_COLOR, 1.0)]
    lines += [_line_loop(np.asarray(h, dtype=np.float64), _HOLE_COLOR, 1.0) for h in holes]
    entity = _scene_entity("area", lines, {"holes": str(len(lines) - 1)}, ns)
    return {"deletions": [], "entities": [entity]}


def area_rings(payload: dict[str, Any]) -> list[np.ndarray]:
    """The outline, then each hole, (m, 2) [north, east], from an ``/ec/area`` payload."""
    (entity,) = [e for e in payload["entities"] if e["id"] == "area"]
    return [
        np.asarray([(p["y"], p["x"]) for p in line["points"]], dtype=np.float64).reshape(-1, 2)
        for line in entity["lines"]
    ]


def area_geojson_payload(
    vertices: Any, holes: Any, origin: tuple[float, float, float]
) -> dict[str, Any]:
    """Payload of ``/ec/area/geojson`` (foxglove.GeoJSON, the Map panel): the area as a Polygon.

    ``origin`` is the mission frame's (latitude, longitude, altitude); positions are
    ``[longitude, latitude]`` (RFC 7946), the outline first, each hole after it.
    """
    frame = MissionFrame(Geodetic(*origin))
    rings = []
    for ring in (vertices, *holes):
        v = np.asarray(ring, dtype=np.float64).reshape(-1, 2)
        ned = np.column_stack([v, np.zeros(len(v))])
        lat, lon, _ = frame.to_geodetic_many(ned)
        coords = [[float(a), float(b)] for a, b in zip(lon, lat, strict=True)]
        rings.append([*coords, coords[0]] if coords else coords)
    feature = {
        "type": "Feature",
        "properties": {"name": "survey area", "holes": len(rings) - 1},
        "geometry": {"type": "Polygon", "coordinates": rings},
    }
    return {"geojson": json.dumps({"type": "FeatureCollection", "features": [feature]})}


def config_area(
    config: dict[str, Any],
) -> tuple[Any, list[Any], tuple[float, float, float] | None] | None:
    """The area of a logged mission config: (vertices, holes, origin or None), or None.

    None when the config has no usable ``domain.vertices`` (a log written without a mission).
    """
    domain = config.get("domain")
    if not isinstance(domain, dict):
        return None
    try:
        vertices = np.asarray(domain.get("vertices"), dtype=np.float64)
        holes = [np.asarray(h, dtype=np.float64) for h in domain.get("holes", [])]
    except (TypeError, ValueError):
        return None
    if vertices.ndim != 2 or vertices.shape[1:] != (2,) or len(vertices) < 3:
        return None
    if any(h.ndim != 2 or h.shape[1:] != (2,) for h in holes):
        return None
    o = config.get("origin")
    keys = ("latitude", "longitude", "altitude")
    origin = None
    if isinstance(o, dict) and all(isinstance(o.get(k), (int, float)) for k in keys):
        origin = (float(o["latitude"]), float(o["longitude"]), float(o["altitude"]))
    return vertices, holes, origin


def partition_payload(k: int, vehicles: list[int], cells: list[Any], ns: int) -> dict[str, Any]:
    """Payload of ``/ec/partition`` (foxglove.SceneUpdate, one entity per vehicle).

    Each entity has a LINE_LOOP per ring of the cell: its outline, then the holes it wraps
    (a cell of a holed area), for each of its parts (a MultiPolygon).
    """
    if len(vehicles) != len(cells):
        raise ValueError(f"partition: {len(vehicles)} vehicles but {len(cells)} cells")
    return {
        "deletions": [],
        "entities": [
            _entity(k, v, c, ns, i) for i, (v, c) in enumerate(zip(vehicles, cells, strict=True))
        ],
    }


def partition_cells(payload: dict[str, Any]) -> dict[int, np.ndarray]:
    """Vehicle -> polygon vertices of shape (m, 2) [north, east] from a SceneUpdate payload.

    Each cell's outline: the first line of its entity (a cell around a hole or in two
    parts has further lines, see :func:`partition_payload`).

    The payload must be valid against the ``foxglove.SceneUpdate`` schema.

    Raises
    ------
    ValueError
        For an entity id that is not ``cell-<vehicle>``.
    """
    out: dict[int, np.ndarray] = {}
    for entity in payload["entities"]:
        match = _CELL_ID.fullmatch(entity["id"])
        if match is None:
            raise ValueError(f"entity id must be 'cell-<vehicle>', got {entity['id'][:40]!r}")
        lines = entity["lines"]  # the cell's outline first, then its holes or other parts
        pts = [(p["y"], p["x"]) for p in lines[0]["points"]] if lines else []
        out[int(match.group(1))] = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    return out
