"""The coverage domain X: a validated polygon in the mission frame, convex or not, with holes."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from ecfleet.checks import check_points, check_positive
from ecfleet.coverage.errors import GeometryError

_EXPECTED = "a simple polygon with >= 3 vertices"
# A turn (cross product of consecutive edges) below this fraction of the product of the two
# edge lengths (the sine of the turning angle), or within the round-off of the coordinates,
# counts as collinear: such vertices are dropped rather than called reflex. Relative to the
# edges, not to the extent: a fine convex polygon (100,000 vertices on a circle) turns by
# 6e-5 rad per vertex, far below extent**2 * 1e-12.
_COLLINEAR_RTOL = 1e-12
_EPS = float(np.finfo(np.float64).eps)


class Domain:
    """A compact polygon ``X`` (the paper's Section "Mathematical preliminaries"), with holes.

    The paper's domain is convex; a survey area drawn by an operator need not be (a field
    around a farmhouse, a lake as a hole). :attr:`is_convex` tells the two apart, and code
    that relies on convexity (half-plane clipping, straight legs) checks it.

    Points are rows ``[north, east]`` (column 0, column 1) in metres in the mission frame, or
    unitless on the paper's unit square.

    Parameters
    ----------
    polygon : shapely.Polygon
        A valid polygon with positive area: a simple outline, holes (no-fly zones) strictly
        inside it that neither cross each other nor split the area in two. Repeated and
        collinear vertices are dropped.

    Raises
    ------
    GeometryError
        If the polygon is not a polygon, is empty, has non-finite coordinates, fewer than 3
        distinct vertices, zero area, self-intersects, has a hole outside the outline or a
        hole that splits the area in two.

    Attributes
    ----------
    polygon : shapely.Polygon
        The normalised polygon: the outline counter-clockwise in the (column 0, column 1)
        plane (positive signed area with column 0 as the first coordinate) starting at its
        lexicographically smallest vertex, holes clockwise, no repeated or collinear vertices.
    vertices : array of shape (k, 2)
        The outline's vertices without the closing repeat (read-only).
    holes : tuple of arrays of shape (m, 2)
        Each hole's vertices without the closing repeat (read-only); empty without holes.
    is_convex : bool
        Whether the domain is a convex polygon (no holes, no reflex vertex).
    bounds : tuple of 4 floats
        ``(min0, min1, max0, max1)`` over columns 0 and 1.
    area : float
        Area, in squared units of the coordinates (holes excluded).
    centroid : array of shape (2,)
        Area centroid (it may lie outside a non-convex domain).
    diameter : float
        Largest distance between two points of the domain (between two outline vertices).
    """

    def __init__(self, polygon: shapely.Polygon) -> None:
        self._set(*_normalised_rings(polygon, "polygon"))

    @classmethod
    def from_vertices(cls, vertices: ArrayLike, holes: Sequence[ArrayLike] = ()) -> Domain:
        """Build a domain from its outline and holes, each ring in either orientation.

        Parameters
        ----------
        vertices : array_like of shape (k, 2)
            Outline vertices in order, with or without the closing repeat.
        holes : sequence of array_like of shape (m, 2)
            Each hole's vertices in order (no-fly zones inside the outline).
        """
        arr = _vertex_array(vertices, "vertices")
        distinct = np.unique(arr, axis=0).shape[0]
        if distinct < 3:
            raise GeometryError("vertices", "Domain", _EXPECTED, f"{distinct} distinct vertices")
        rings = []
        for i, hole in enumerate(holes):
            h = _vertex_array(hole, f"holes[{i}]")
            if np.unique(h, axis=0).shape[0] < 3:
                raise GeometryError(
                    "holes", "Domain", _EXPECTED, f"hole {i} with fewer than 3 distinct vertices"
                )
            rings.append(h)
        domain = cls.__new__(cls)
        parameter = "holes" if rings else "vertices"
        domain._set(*_normalised_rings(shapely.Polygon(arr, rings), parameter))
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

    def _set(
        self, vertices: NDArray[np.float64], holes: tuple[NDArray[np.float64], ...], convex: bool
    ) -> None:
        for ring in (vertices, *holes):
            ring.setflags(write=False)
        self._vertices = vertices
        self._holes = holes
        self._convex = convex
        self._polygon = shapely.Polygon(vertices, list(holes))
        shapely.prepare(self._polygon)
        lo, hi = vertices.min(axis=0), vertices.max(axis=0)
        self._bounds = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
        if convex:
            self._diameter = _convex_diameter(vertices)
        else:
            hull = shapely.Polygon(vertices).convex_hull
            assert isinstance(hull, shapely.Polygon)
            ring = np.asarray(hull.exterior.coords, dtype=np.float64)[:-1]
            self._diameter = _convex_diameter(ring)

    @property
    def polygon(self) -> shapely.Polygon:
        return self._polygon

    @property
    def vertices(self) -> NDArray[np.float64]:
        return self._vertices

    @property
    def holes(self) -> tuple[NDArray[np.float64], ...]:
        return self._holes

    @property
    def is_convex(self) -> bool:
        return self._convex

    @property
    def edges(self) -> NDArray[np.float64]:
        """Every edge of the outline and the holes, (E, 2, 2) ``[start, end]``, area on its left.

        The outline runs counter-clockwise and each hole clockwise, so the area lies to the
        left of every edge (in the (column 0, column 1) plane).
        """
        rings = (self._vertices, *self._holes)
        return np.concatenate([np.stack([r, np.roll(r, -1, axis=0)], axis=1) for r in rings])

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
            if self._holes:
                lines = shapely.shortest_line(self._polygon, shapely.points(p[outside]))
                p[outside] = shapely.get_coordinates(lines)[0::2]
            else:
                boundary = self._polygon.exterior
                along = shapely.line_locate_point(boundary, shapely.points(p[outside]))
                p[outside] = shapely.get_coordinates(
                    shapely.line_interpolate_point(boundary, along)
                )
        return p

    def covers_segments(self, starts: ArrayLike, ends: ArrayLike) -> NDArray[np.bool_]:
        """Whether each straight segment ``starts[i] -> ends[i]`` lies wholly in the closed domain.

        On a convex domain this is :meth:`contains` of both ends; around a reflex corner or a
        hole a segment between two inside points can still leave the domain.

        Parameters
        ----------
        starts, ends : array_like of shape (n, 2) or (2,)

        Returns
        -------
        inside : bool array of shape (n,)
        """
        a = check_points(starts, "starts", "Domain.covers_segments", allow_empty=True)
        b = check_points(ends, "ends", "Domain.covers_segments", allow_empty=True)
        if a.shape != b.shape:
            raise GeometryError(
                "ends", "Domain.covers_segments", f"{a.shape[0]} points", f"{b.shape[0]} points"
            )
        if self._convex:
            return self.contains(a) & self.contains(b)
        inside = self.contains(a) & self.contains(b)
        moving = inside & np.any(a != b, axis=1)
        if np.any(moving):
            lines = shapely.linestrings(np.stack([a[moving], b[moving]], axis=1))
            inside[moving] = shapely.covers(self._polygon, lines)
        return inside

    def __repr__(self) -> str:
        if self._holes:
            holes = [h.tolist() for h in self._holes]
            return f"Domain.from_vertices({self._vertices.tolist()!r}, holes={holes!r})"
        return f"Domain.from_vertices({self._vertices.tolist()!r})"


def _vertex_array(vertices: Any, name: str) -> NDArray[np.float64]:
    """``vertices`` as a float (k, 2) array without the closing repeat, or GeometryError."""
    parameter = name.partition("[")[0]
    what = "" if parameter == name else f" in {name}"
    try:
        arr = np.asarray(vertices, dtype=np.float64)
    except (TypeError, ValueError):
        raise GeometryError(parameter, "Domain", _EXPECTED, f"a non-numeric array{what}") from None
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise GeometryError(parameter, "Domain", _EXPECTED, f"an array of shape {arr.shape}{what}")
    if not np.all(np.isfinite(arr)):
        raise GeometryError(parameter, "Domain", _EXPECTED, f"non-finite coordinates{what}")
    if arr.shape[0] > 1 and np.array_equal(arr[0], arr[-1]):
        arr = arr[:-1]
    return arr


def _normalised_rings(
    polygon: Any, parameter: str
) -> tuple[NDArray[np.float64], tuple[NDArray[np.float64], ...], bool]:
    """Validate ``polygon``; return its outline (k, 2), holes (m, 2) and whether it is convex.

    The outline comes back counter-clockwise and each hole clockwise, without repeated or
    collinear vertices, each ring starting at its lexicographically smallest vertex.
    """

    def refuse(got: str) -> GeometryError:
        return GeometryError(parameter, "Domain", _EXPECTED, got)

    if not isinstance(polygon, shapely.Polygon):
        raise refuse(f"a {getattr(polygon, 'geom_type', type(polygon).__name__)}")
    if polygon.is_empty:
        raise refuse("an empty polygon")
    outline = _ring(polygon.exterior, refuse, "")
    holes = [_ring(h, refuse, f" (hole {i})") for i, h in enumerate(polygon.interiors)]
    if not shapely.is_valid(polygon):
        raise refuse(_invalid(polygon))
    v, reflex = _simplified(outline, +1.0)
    if v.shape[0] < 3:
        raise refuse(f"{v.shape[0]} vertices that are not collinear")
    rings = tuple(_simplified(h, -1.0)[0] for h in holes)
    return v, rings, reflex is None and not rings


def _ring(ring: Any, refuse: Any, which: str) -> NDArray[np.float64]:
    """A ring's vertices (k, 2) without the closing repeat or consecutive repeats."""
    r = np.asarray(ring.coords, dtype=np.float64)[:-1, :2]
    if not np.all(np.isfinite(r)):
        raise refuse(f"non-finite coordinates{which}")
    keep = np.flatnonzero(np.any(r != np.roll(r, 1, axis=0), axis=1))
    v = r[keep]
    distinct = np.unique(v, axis=0).shape[0]
    if distinct < 3:
        raise refuse(f"{distinct} distinct vertices{which}")
    extent = float(np.ptp(v, axis=0).max())
    centred = (v - v.mean(axis=0)) / extent
    if np.linalg.svd(centred, compute_uv=False)[-1] <= 1e-12 * np.sqrt(len(v)):
        raise refuse(f"a polygon of zero area (all vertices are collinear){which}")
    return np.ascontiguousarray(v)


def _simplified(
    v: NDArray[np.float64], sign: float
) -> tuple[NDArray[np.float64], tuple[int, NDArray[np.float64]] | None]:
    """A ring (k, 2) oriented by ``sign`` (+1 counter-clockwise), collinear vertices dropped.

    Also returns the first reflex vertex (its input number and position) or None.
    """
    e_in = v - np.roll(v, 1, axis=0)
    e_out = np.roll(v, -1, axis=0) - v
    turn = e_in[:, 0] * e_out[:, 1] - e_in[:, 1] * e_out[:, 0]
    orientation = np.sign(_signed_area(v))
    len_in, len_out = np.hypot(e_in[:, 0], e_in[:, 1]), np.hypot(e_out[:, 0], e_out[:, 1])
    scale = float(np.abs(v).max())
    tol = _COLLINEAR_RTOL * len_in * len_out + 8 * _EPS * scale * (len_in + len_out)
    reflex_at = np.flatnonzero(orientation * turn < -tol)
    reflex = None if reflex_at.size == 0 else (int(reflex_at[0]), v[int(reflex_at[0])])
    v = v[np.abs(turn) > tol]
    if orientation * sign < 0:
        v = v[::-1]
    start = np.lexsort((v[:, 1], v[:, 0]))[0]
    return np.ascontiguousarray(np.roll(v, -start, axis=0)), reflex


def _invalid(polygon: shapely.Polygon) -> str:
    """What makes a polygon invalid, in words, from GEOS's validity reason."""
    reason = _reason(polygon)
    if reason.startswith("hole lies outside shell"):
        return f"a hole outside the outline ({reason})"
    if reason.startswith("interior is disconnected"):
        return f"a hole that splits the area in two ({reason})"
    if reason.startswith("nested holes"):
        return f"a hole inside another hole ({reason})"
    if polygon.interiors and shapely.is_valid(shapely.Polygon(polygon.exterior)):
        if all(shapely.is_valid(shapely.Polygon(h)) for h in polygon.interiors):
            return f"a hole crossing the outline or another hole ({reason})"
        return f"a self-intersecting hole ({reason})"
    return f"a self-intersecting polygon ({reason})"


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
