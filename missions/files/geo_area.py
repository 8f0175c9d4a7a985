"""A survey area drawn on a map (WGS84 latitude and longitude) and its conversion to the mission frame.

The readers of GeoJSON (:mod:`~ecfleet.missions.files.geojson_area`) and of QGroundControl
plans (:mod:`~ecfleet.missions.files.qgc_plan`) both produce a :class:`GeoArea`: an outline
and holes, each a polygon of ``(latitude, longitude)`` vertices or a circle. The mission frame
is only known once the origin is (the area's own centroid when the file gives no ``[origin]``),
so the conversion is a separate step, :meth:`GeoArea.to_mission`, through the project's one
geodetic conversion (:class:`~ecfleet.fleet.mavlink.frames.MissionFrame`).

Circles become regular polygons of :data:`CIRCLE_VERTICES` vertices in the mission frame, on
the safe side of the circle: a no-fly circle is covered by the polygon whose edges touch it
(vertices at ``r / cos(pi / n)``, 0.5 % further out for 32 vertices), an inclusion circle holds
the polygon whose vertices lie on it (edges at most 0.5 % of ``r`` inside it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import NDArray

from ecfleet.errors import InputError
from ecfleet.fleet.mavlink.frames import Geodetic, MissionFrame

__all__ = [
    "CIRCLE_VERTICES",
    "AreaFileError",
    "GeoArea",
    "GeoCircle",
    "GeoRing",
    "LatLon",
    "circle_polygon",
    "finite_number",
    "json_kind",
    "position",
]

#: Vertices of the regular polygon that stands for a circle of a plan.
CIRCLE_VERTICES = 32

LatLon = tuple[float, float]
Ring = tuple[tuple[float, float], ...]


class AreaFileError(InputError):
    """An area file that cannot be used; ``problem`` completes ``domain.file <problem>``.

    Parameters
    ----------
    problem : str
        One line, e.g. ``"(area.geojson): geometry.type must be 'Polygon' ..., got 'Point'"``.
    """

    def __init__(self, problem: str) -> None:
        self.problem = problem
        super().__init__(problem)


@dataclass(frozen=True)
class GeoRing:
    """A polygon drawn on the map.

    Attributes
    ----------
    vertices : tuple of (latitude, longitude)
        Degrees, WGS84, in order; with or without the closing repeat.
    where : str
        Where it was read from, for messages (``"geometry.coordinates[1]"``).
    """

    vertices: tuple[LatLon, ...]
    where: str

    @property
    def open(self) -> tuple[LatLon, ...]:
        """The vertices without the closing repeat (GeoJSON rings end where they start)."""
        v = self.vertices
        return v[:-1] if len(v) > 1 and v[0] == v[-1] else v


@dataclass(frozen=True)
class GeoCircle:
    """A circle drawn on the map (a QGroundControl fence circle).

    Attributes
    ----------
    centre : (latitude, longitude)
        Degrees, WGS84.
    radius : float
        Metres (> 0).
    where : str
        Where it was read from, for messages.
    """

    centre: LatLon
    radius: float
    where: str


GeoShape = GeoRing | GeoCircle


def finite_number(value: object) -> bool:
    """A JSON number (not a boolean) that is finite."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def json_kind(value: object) -> str:
    """A JSON value's kind for a message (``a string``, ``an object``, ``3 items``...)."""
    if isinstance(value, dict):
        return "an object"
    if isinstance(value, list):
        return f"a list of {len(value)}"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, bool):
        return "a boolean"
    if value is None:
        return "null"
    return "a number"


def position(value: object, where: str, *, lon_first: bool) -> LatLon:
    """``(latitude, longitude)`` of a JSON position, or :class:`AreaFileError` naming ``where``.

    Parameters
    ----------
    value : object
        ``[longitude, latitude]`` (GeoJSON, ``lon_first``) or ``[latitude, longitude]``
        (QGroundControl), degrees, optionally followed by an altitude (ignored).
    where : str
        The position's place in the file, for the message.
    """
    order = "[longitude, latitude]" if lon_first else "[latitude, longitude]"
    if not (isinstance(value, list) and len(value) in (2, 3) and all(map(finite_number, value))):
        text = repr(value)
        got = text if len(text) <= 50 else text[:47] + "..."
        raise AreaFileError(f"{where} must be a {order} pair of finite numbers, got {got}")
    lon, lat = (value[0], value[1]) if lon_first else (value[1], value[0])
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise AreaFileError(
            f"{where} must be {order} in degrees (latitude within +-90, longitude within "
            f"+-180), got {value[:2]}"
        )
    return float(lat), float(lon)


@dataclass(frozen=True)
class GeoArea:
    """A survey area in latitude and longitude: one outline and the no-fly zones inside it.

    Attributes
    ----------
    outline : GeoRing or GeoCircle
    holes : tuple of GeoRing or GeoCircle
    """

    outline: GeoShape
    holes: tuple[GeoShape, ...] = ()

    def centroid(self, altitude: float) -> LatLon:
        """``(latitude, longitude)`` of the outline's area centroid (holes not subtracted).

        The outline is laid out in the tangent plane at its first vertex, its centroid taken
        there and mapped back to latitude and longitude; a circle's centroid is its centre.
        ``altitude`` (m AMSL) is the height of that plane.
        """
        if isinstance(self.outline, GeoCircle):
            return self.outline.centre
        lat, lon = self.outline.vertices[0]
        frame = MissionFrame(Geodetic(lat, lon, altitude))
        ring = _to_plane(frame, self.outline.open, altitude)
        polygon = shapely.Polygon(ring)
        if not (shapely.is_valid(polygon) and polygon.area > 0.0):
            # An outline that Domain will refuse (self-intersecting, flat): a point near it,
            # so that the refusal names the geometry rather than the distance to the origin.
            return lat, lon
        c = polygon.centroid
        g = frame.to_geodetic(float(c.x), float(c.y), 0.0)
        return g.latitude, g.longitude

    def to_mission(self, origin: Geodetic) -> tuple[Ring, tuple[Ring, ...]]:
        """The outline and holes as ``[north, east]`` metres in the mission frame at ``origin``.

        Returns
        -------
        vertices : tuple of (north, east)
            The outline, metres.
        holes : tuple of tuple of (north, east)
            Each hole, metres.
        """
        frame = MissionFrame(origin)
        outline = _shape_to_mission(frame, self.outline, origin.altitude, inclusion=True)
        holes = tuple(
            _shape_to_mission(frame, h, origin.altitude, inclusion=False) for h in self.holes
        )
        return outline, holes


def _to_plane(
    frame: MissionFrame, vertices: tuple[LatLon, ...], altitude: float
) -> NDArray[np.float64]:
    """``[north, east]`` metres (k, 2) of geodetic vertices at ``altitude`` in ``frame``."""
    out = np.empty((len(vertices), 2), dtype=np.float64)
    for i, (lat, lon) in enumerate(vertices):
        n, e, _ = frame.from_geodetic(Geodetic(lat, lon, altitude))
        out[i] = n, e
    return out


def _shape_to_mission(
    frame: MissionFrame, shape: GeoShape, altitude: float, *, inclusion: bool
) -> Ring:
    if isinstance(shape, GeoRing):
        ring = _to_plane(frame, shape.open, altitude)
    else:
        centre = _to_plane(frame, (shape.centre,), altitude)[0]
        ring = circle_polygon(centre, shape.radius, inside=inclusion)
    return tuple((float(n), float(e)) for n, e in ring)


def circle_polygon(
    centre: NDArray[np.float64], radius: float, *, inside: bool, vertices: int = CIRCLE_VERTICES
) -> NDArray[np.float64]:
    """A regular polygon for a circle, on the safe side of it.

    Parameters
    ----------
    centre : array of shape (2,)
        ``[north, east]``, metres.
    radius : float
        Metres (> 0).
    inside : bool
        True: the polygon lies inside the circle (its vertices on it; an inclusion region).
        False: the polygon contains the circle (its edges touch it; a no-fly zone).
    vertices : int
        Number of vertices (>= 3).

    Returns
    -------
    ring : array of shape (vertices, 2)
        Counter-clockwise, metres.
    """
    reach = radius if inside else radius / math.cos(math.pi / vertices)
    angle = 2.0 * math.pi * np.arange(vertices) / vertices
    return np.asarray(centre, dtype=np.float64) + reach * np.column_stack(
        [np.cos(angle), np.sin(angle)]
    )
