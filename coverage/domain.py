"""The coverage domain X: a validated convex polygon in the mission frame."""

from __future__ import annotations

from typing import Any

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from ecfleet.checks import check_points, check_positive
from ecfleet.coverage.errors import GeometryError

_EXPECTED = "a convex polygon with >= 3 vertices"
# A turn (cross product of consecutive edges) below this fraction of the product of the two
# edge lengths (the sine of the turning angle), or within the round-off of the coordinates,
# counts as collinear: such vertices are dropped rather than called reflex. Relative to the
# edges, not to the extent: a fine convex polygon (100,000 vertices on a circle) turns by
# 6e-5 rad per vertex, far below extent**2 * 1e-12.
_COLLINEAR_RTOL = 1e-12
_EPS = float(np.finfo(np.float64).eps)


class Domain:
    """A compact convex polygon ``X`` (the paper's Section "Mathematical preliminaries").

    Points are rows ``[north, east]`` (column 0, column 1) in metres in the mission frame, or
    unitless on the paper's unit square.

    Parameters
    ----------
    polygon : shapely.Polygon
        A simple, convex polygon without holes and with positive area. Repeated and
        collinear vertices are dropped.

    Raises
    ------
    GeometryError
        If the polygon is not a polygon, is empty, has holes, non-finite coordinates,
        fewer than 3 distinct vertices, zero area, self-intersects, or is not convex.

    Attributes
    ----------
    polygon : shapely.Polygon
        The normalised polygon: counter-clockwise in the (column 0, column 1) plane (positive
        signed area with column 0 as the first coordinate), starting at the lexicographically
        smallest vertex, no repeated or collinear vertices.
    vertices : array of shape (k, 2)
        The vertices of :attr:`polygon` without the closing repeat (read-only).
    bounds : tuple of 4 floats
        ``(min0, min1, max0, max1)`` over columns 0 and 1.
    area : float
        Area, in squared units of the coordinates.
    centroid : array of shape (2,)
        Area centroid.
    diameter : float
        Largest distance between two points of the domain (between two vertices).
    """

    def __init__(self, polygon: shapely.Polygon) -> None:
        self._set(_normalised_vertices(polygon, "polygon"))

    @classmethod
    def from_vertices(cls, vertices: ArrayLike) -> Domain:
        """Build a domain from its vertices, in either orientation.

        Parameters
        ----------
        vertices : array_like of shape (k, 2)
            Polygon vertices in order, with or without the closing repeat.
        """
        arr = _vertex_array(vertices)
        distinct = np.unique(arr, axis=0).shape[0]
        if distinct < 3:
            raise GeometryError("vertices", "Domain", _EXPECTED, f"{distinct} distinct vertices")
        domain = cls.__new__(cls)
        domain._set(_normalised_vertices(shapely.Polygon(arr), "vertices"))
        return domain

    @classmethod
    def square(cls, side: float = 1.0, origin: tuple[float, float] = (0.0, 0.0)) -> Domain:
        """The axis-aligned square ``[o0, o0 + side] x [o1, o1 + side]``.

        Parameters
        ----------
        side : float
            Side length (> 0).
        origin : tuple of 2 floats
            Lower corner ``(min col0, min col1)``.
        """
        side = check_positive(side, "side", "Domain.square")
        o = check_points(origin, "origin", "Domain.square")[0]
        unit = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
        return cls.from_vertices(o + side * unit)

    def _set(self, vertices: NDArray[np.float64]) -> None:
        vertices.setflags(write=False)
        self._vertices = vertices
        self._polygon = shapely.Polygon(vertices)
        shapely.prepare(self._polygon)
        lo, hi = vertices.min(axis=0), vertices.max(axis=0)
        self._bounds = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
        self._diameter = _convex_diameter(vertices)

    @property
    def polygon(self) -> shapely.Polygon:
        return self._polygon

    @property
    def vertices(self) -> NDArray[np.float64]:
        return self._vertices

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        return self._bounds

    @property
    def area(self) -> float:
        return float(self._polygon.area)

    @property
    def centroid(self) -> NDArray[np.float64]:
        return np.asarray(self._polygon.centroid.coords[0], dtype=np.float64)

    @property
    def diameter(self) -> float:
        return self._diameter

    def contains(self, points: ArrayLike) -> NDArray[np.bool_]:
        """Whether each point lies in the closed domain (the boundary counts as inside).

        Parameters
        ----------
        points : array_like of shape (n, 2) or (2,)

        Returns
        -------
        inside : bool array of shape (n,)
        """
        p = check_points(points, "points", "Domain.contains", allow_empty=True)
        return shapely.intersects_xy(self._polygon, p[:, 0], p[:, 1])

    def distance_outside(self, points: ArrayLike) -> NDArray[np.float64]:
        """Euclidean distance from each point to the domain: 0 inside and on the boundary.

        Parameters
        ----------
        points : array_like of shape (n, 2) or (2,)

        Returns
        -------
        distance : array of shape (n,), in the units of the coordinates
        """
        p = check_points(points, "points", "Domain.distance_outside", allow_empty=True)
        return np.asarray(shapely.distance(self._polygon, shapely.points(p)), dtype=np.float64)

    def nearest(self, points: ArrayLike) -> NDArray[np.float64]:
        """Each point moved to its nearest point of the closed domain (points inside stay put).

        Parameters
        ----------
        points : array_like of shape (n, 2) or (2,)

        Returns
        -------
        nearest : array of shape (n, 2), a new array
        """
        p = np.array(check_points(points, "points", "Domain.nearest", allow_empty=True))
        outside = ~self.contains(p)
        if np.any(outside):
            boundary = self._polygon.exterior
            along = shapely.line_locate_point(boundary, shapely.points(p[outside]))
            p[outside] = shapely.get_coordinates(shapely.line_interpolate_point(boundary, along))
        return p

    def __repr__(self) -> str:
        return f"Domain.from_vertices({self._vertices.tolist()!r})"


def _vertex_array(vertices: Any) -> NDArray[np.float64]:
    """``vertices`` as a float (k, 2) array without the closing repeat, or GeometryError."""
    try:
        arr = np.asarray(vertices, dtype=np.float64)
    except (TypeError, ValueError):
        raise GeometryError("vertices", "Domain", _EXPECTED, "a non-numeric array") from None
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise GeometryError("vertices", "Domain", _EXPECTED, f"an array of shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise GeometryError("vertices", "Domain", _EXPECTED, "non-finite coordinates")
    if arr.shape[0] > 1 and np.array_equal(arr[0], arr[-1]):
        arr = arr[:-1]
    return arr


def _normalised_vertices(polygon: Any, parameter: str) -> NDArray[np.float64]:
    """Validate ``polygon`` and return its convex, CCW, de-duplicated vertices (k, 2)."""

    def refuse(got: str) -> GeometryError:
        return GeometryError(parameter, "Domain", _EXPECTED, got)

    if not isinstance(polygon, shapely.Polygon):
        raise refuse(f"a {getattr(polygon, 'geom_type', type(polygon).__name__)}")
    if polygon.is_empty:
        raise refuse("an empty polygon")
    if len(polygon.interiors) > 0:
        n = len(polygon.interiors)
        raise refuse(f"a polygon with {n} hole{'s' if n > 1 else ''}")
    ring = np.asarray(polygon.exterior.coords, dtype=np.float64)[:-1, :2]
    if not np.all(np.isfinite(ring)):
        raise refuse("non-finite coordinates")
    # Drop consecutive repeats (cyclically), remembering each vertex's input number.
    keep = np.flatnonzero(np.any(ring != np.roll(ring, 1, axis=0), axis=1))
    v = ring[keep]
    if np.unique(v, axis=0).shape[0] < 3:
        raise refuse(f"{np.unique(v, axis=0).shape[0]} distinct vertices")
    extent = float(np.ptp(v, axis=0).max())
    centred = (v - v.mean(axis=0)) / extent
    if np.linalg.svd(centred, compute_uv=False)[-1] <= 1e-12 * np.sqrt(len(v)):
        raise refuse("a polygon of zero area (all vertices are collinear)")
    if not shapely.is_valid(polygon):
        raise refuse(f"a self-intersecting polygon ({_reason(polygon)})")
    e_in = v - np.roll(v, 1, axis=0)
    e_out = np.roll(v, -1, axis=0) - v
    turn = e_in[:, 0] * e_out[:, 1] - e_in[:, 1] * e_out[:, 0]
    orientation = np.sign(_signed_area(v))
    len_in, len_out = np.hypot(e_in[:, 0], e_in[:, 1]), np.hypot(e_out[:, 0], e_out[:, 1])
    scale = float(np.abs(v).max())
    tol = _COLLINEAR_RTOL * len_in * len_out + 8 * _EPS * scale * (len_in + len_out)
    reflex = np.flatnonzero(orientation * turn < -tol)
    if reflex.size:
        i = int(reflex[0])
        where = f"vertex {int(keep[i])} at ({v[i, 0]:g}, {v[i, 1]:g}) is a reflex vertex"
        raise refuse(f"a non-convex polygon ({where})")
    v = v[np.abs(turn) > tol]
    if v.shape[0] < 3:
        raise refuse(f"{v.shape[0]} vertices that are not collinear")
    if orientation < 0:
        v = v[::-1]
    start = np.lexsort((v[:, 1], v[:, 0]))[0]
    return np.ascontiguousarray(np.roll(v, -start, axis=0))


def _convex_diameter(v: NDArray[np.float64]) -> float:
    """Largest vertex distance of a convex polygon (k, 2), in O(k) memory.

    Rotating calipers: for each edge, the farthest vertex from its line advances
    monotonically around the polygon, and the diameter is attained between an edge's
    endpoints and its antipodal vertex.
    """
    k = v.shape[0]
    if k <= 512:
        gaps = v[:, None, :] - v[None, :, :]
        return float(np.sqrt((gaps**2).sum(axis=-1).max()))
    pts = v.tolist()

    def area2(a: list[float], b: list[float], c: list[float]) -> float:
        return abs((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))

    best, j = 0.0, 1
    for i in range(k):
        a, b = pts[i], pts[(i + 1) % k]
        while area2(a, b, pts[(j + 1) % k]) > area2(a, b, pts[j]):
            j = (j + 1) % k
        c = pts[j]
        best = max(
            best, (a[0] - c[0]) ** 2 + (a[1] - c[1]) ** 2, (b[0] - c[0]) ** 2 + (b[1] - c[1]) ** 2
        )
    return float(np.sqrt(best))


def _signed_area(v: NDArray[np.float64]) -> float:
    """Shoelace signed area of a ring of vertices (k, 2), positive when counter-clockwise."""
    w = np.roll(v, -1, axis=0)
    return 0.5 * float(np.sum(v[:, 0] * w[:, 1] - w[:, 0] * v[:, 1]))


def _reason(polygon: shapely.Polygon) -> str:
    """GEOS's validity reason, e.g. ``Self-intersection[0.5 0.5]`` -> ``self-intersection at (0.5, 0.5)``."""
    text = shapely.is_valid_reason(polygon)
    name, _, rest = text.partition("[")
    coords = rest.rstrip("]").split()
    if len(coords) >= 2:
        return f"{name.strip().lower()} at ({float(coords[0]):g}, {float(coords[1]):g})"
    return name.strip().lower()
