"""Payloads of the geometric topics: the posterior grid (``/ec/estimate``, foxglove.Grid) and the
Voronoi partition (``/ec/partition``, foxglove.SceneUpdate), built and decoded (pure)."""

from __future__ import annotations

import base64
import binascii
import re
from typing import Any

import numpy as np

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


def _entity(k: int, vehicle: int, cell: Any, ns: int, index: int) -> dict[str, Any]:
    # Shapely exterior coordinates are (north, east); ENU puts east on x and north on y.
    ring = (
        np.asarray(cell.exterior.coords, dtype=np.float64)[:-1]
        if not cell.is_empty
        else np.zeros((0, 2))
    )
    r, g, b = _PALETTE[index % len(_PALETTE)]
    line = {
        "type": 1,
        "pose": {
            "position": dict(_IDENTITY_POSE["position"]),
            "orientation": dict(_IDENTITY_POSE["orientation"]),
        },
        "thickness": 0.5,
        "scale_invariant": False,
        "points": [{"x": float(e), "y": float(n), "z": 0.0} for n, e in ring],
        "color": {"r": r, "g": g, "b": b, "a": 1.0},
        "colors": [],
        "indices": [],
    }
    return {
        "timestamp": stamp(ns),
        "frame_id": MAP_FRAME,
        "id": f"cell-{int(vehicle)}",
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [
            {"key": "vehicle", "value": str(int(vehicle))},
            {"key": "k", "value": str(int(k))},
        ],
        "arrows": [],
        "cubes": [],
        "spheres": [],
        "cylinders": [],
        "lines": [line],
        "triangles": [],
        "texts": [],
        "models": [],
    }


def partition_payload(k: int, vehicles: list[int], cells: list[Any], ns: int) -> dict[str, Any]:
    """Payload of ``/ec/partition`` (foxglove.SceneUpdate, one LINE_LOOP entity per vehicle)."""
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
        pts = [(p["y"], p["x"]) for line in entity["lines"] for p in line["points"]]
        out[int(match.group(1))] = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    return out
