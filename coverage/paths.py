"""Shortest paths inside a domain: around its reflex corners and its holes, kept off the walls.

A straight leg between two points of a non-convex domain can cross a hole or cut a reflex
corner of the outline. :class:`PathPlanner` gives the shortest path that stays in the closed
domain instead, as waypoints: the straight segment when :meth:`Domain.covers_segments` says it
is inside (always on a convex domain), else the shortest path of a visibility graph.

The graph is built on the domain eroded by a clearance (shapely's inward buffer with mitred
corners, a subset of the points at least the clearance from every wall): its nodes are the
eroded region's reflex vertices (the outline's reflex corners and the holes' corners, each
moved inward), its edges the node pairs whose segment the region covers, and every pair's
shortest distance and path come from one all-pairs Dijkstra (``scipy.sparse.csgraph``), built
once per clearance and kept. A query joins its start and goal to the nodes they see, picks the
cheapest pair of entry and exit nodes, and shortcuts the result (a vertex only where the path
turns). A start or goal closer to a wall than the clearance joins the region at its nearest
point of it; where the eroded region does not connect them (a gap narrower than twice the
clearance) the clearance is halved, down to none (the domain itself, which is connected).

Points are rows ``[north, east]`` in the units of the domain (metres in the mission frame).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from shapely.geometry.base import BaseGeometry

from ecfleet.checks import check_points
from ecfleet.coverage.domain import Domain
from ecfleet.coverage.errors import GeometryError

__all__ = ["PathPlanner", "path_length"]

# Clearances tried, as fractions of the planner's: halved where a gap is too narrow, then none.
_LEVELS = (1.0, 0.5, 0.25, 0.0)
# Mitred erosion: sharp corners beyond this ratio of the clearance are bevelled (two nodes).
_MITRE_LIMIT = 2.0
# A turn below this sine of its angle is straight (the vertex is dropped from a path).
_STRAIGHT = 1e-9


def path_length(path: ArrayLike) -> float:
    """Length of a polyline (m, 2) of waypoints, in the units of the coordinates."""
    p = np.asarray(path, dtype=np.float64).reshape(-1, 2)
    return float(np.hypot(*np.diff(p, axis=0).T).sum())


@dataclass(frozen=True, eq=False)
class _Graph:
    """The visibility graph of the domain eroded by one clearance.

    Attributes
    ----------
    clearance : float
    region : shapely geometry
        The eroded domain (a Polygon or MultiPolygon, prepared; empty where nothing is left).
    nodes : array of shape (n, 2)
        The region's reflex vertices.
    distance : array of shape (n, n)
        Shortest in-region distance between two nodes (inf between parts that do not connect).
    previous : array of shape (n, n)
        Dijkstra's predecessors: ``previous[i, j]`` is the node before ``j`` on the way from ``i``.
    """

    clearance: float
    region: BaseGeometry
    nodes: NDArray[np.float64]
    distance: NDArray[np.float64]
    previous: NDArray[np.int32]


class PathPlanner:
    """Shortest in-domain paths between pairs of points, kept ``clearance`` off the walls.

    The visibility graphs are built on first use and kept, so one planner answers the legs
    of every vehicle of every iteration. Pure: shapely, numpy and scipy only.

    Parameters
    ----------
    domain : Domain
    clearance : float
        Distance the path keeps from the outline and the holes where the domain allows it
        (>= 0, in the units of the domain).
    """

    def __init__(self, domain: Domain, clearance: float) -> None:
        if not (np.isfinite(clearance) and clearance >= 0.0):
            raise GeometryError(
                "clearance", "PathPlanner", "a finite distance >= 0", f"{clearance!r}"
            )
        self.domain, self.clearance = domain, float(clearance)
        levels = dict.fromkeys(f * self.clearance for f in _LEVELS)
        self._levels = tuple(levels)
        self._hair = 1e-9 * max(domain.diameter, 1.0)
        self._graphs: dict[float, _Graph] = {}

    def __getstate__(self) -> dict[str, object]:
        # The graphs are rebuilt where they are needed (the EC worker): shapely's prepared
        # geometries do not pickle as prepared.
        return {"domain": self.domain, "clearance": self.clearance}

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__init__(state["domain"], state["clearance"])  # type: ignore[misc]

    def inside(self, points: ArrayLike) -> NDArray[np.float64]:
        """Each point moved onto the closed domain, so :meth:`Domain.contains` holds for it.

        :meth:`Domain.nearest`, then a point that round-off leaves a hair outside (the
        projection onto a wall) is moved onto the domain shrunk by a billionth of its extent.

        Parameters
        ----------
        points : array_like of shape (n, 2)

        Returns
        -------
        array of shape (n, 2), a new array
        """
        p = self.domain.nearest(points)
        out = ~self.domain.contains(p)
        if np.any(out):
            core = self._graph(self._hair).region
            lines = shapely.shortest_line(core, shapely.points(p[out]))
            p[out] = shapely.get_coordinates(lines)[0::2]
        return p

    def path(self, start: ArrayLike, goal: ArrayLike) -> NDArray[np.float64]:
        """The shortest in-domain path from ``start`` to ``goal``.

        Parameters
        ----------
        start, goal : array_like of shape (2,)
            A point outside the domain (on its boundary, slightly outside) is moved to its
            nearest point of the domain first (:meth:`Domain.nearest`).

        Returns
        -------
        array of shape (m, 2)
            Waypoints from the (moved) start to the (moved) goal, m >= 2; a vertex only where
            the path turns.
        """
        (route,) = self.paths(start, goal)
        return route

    def paths(self, starts: ArrayLike, goals: ArrayLike) -> list[NDArray[np.float64]]:
        """:meth:`path` for each pair ``starts[i] -> goals[i]`` (arrays of shape (N, 2)).

        The straight pairs are found in one vectorised check; only the others query the graphs.

        Returns
        -------
        list of N arrays of shape (m_i, 2)
        """
        a = self.inside(check_points(starts, "starts", "PathPlanner.paths"))
        b = self.inside(check_points(goals, "goals", "PathPlanner.paths"))
        if a.shape != b.shape:
            raise GeometryError(
                "goals", "PathPlanner.paths", f"{a.shape[0]} points", f"{b.shape[0]} points"
            )
        out = [np.stack([a[i], b[i]]) for i in range(a.shape[0])]
        if self.domain.is_convex:
            return out
        blocked = np.flatnonzero(~self.domain.covers_segments(a, b))
        for level in self._levels:
            if not blocked.size:
                break
            found = self._routes(self._graph(level), a[blocked], b[blocked])
            for i, route in zip(blocked.tolist(), found, strict=True):
                if route is not None:
                    out[i] = route
            blocked = blocked[[r is None for r in found]]
        return out  # whatever is still blocked (round-off at zero clearance) flies straight

    # -- the graphs ------------------------------------------------------------------------
    def _graph(self, clearance: float) -> _Graph:
        graph = self._graphs.get(clearance)
        if graph is None:
            graph = self._graphs[clearance] = _build(self.domain, clearance)
        return graph

    def _routes(
        self, g: _Graph, starts: NDArray[np.float64], goals: NDArray[np.float64]
    ) -> list[NDArray[np.float64] | None]:
        """Routes through ``g`` for each pair (q, 2), None where ``g`` does not connect it."""
        if g.region.is_empty:
            return [None] * starts.shape[0]
        s_in, s_ok = self._entry(g, starts)
        g_in, g_ok = self._entry(g, goals)
        q, n = starts.shape[0], g.nodes.shape[0]
        direct = _covers(g.region, s_in, g_in)
        cost_s = _sight(g, s_in)  # (q, n): distance to each node seen, inf elsewhere
        cost_g = _sight(g, g_in)
        out: list[NDArray[np.float64] | None] = []
        for i in range(q):
            if not (s_ok[i] and g_ok[i]):
                out.append(None)
                continue
            if direct[i]:
                middle = np.empty((0, 2))
            elif n == 0:
                out.append(None)
                continue
            else:
                total = cost_s[i][:, None] + g.distance + cost_g[i][None, :]
                k = int(np.argmin(total))
                if not np.isfinite(total.flat[k]):
                    out.append(None)
                    continue
                enter, leave = divmod(k, n)
                middle = g.nodes[_node_path(g.previous, enter, leave)]
            route = np.vstack([starts[i], s_in[i], middle, g_in[i], goals[i]])
            out.append(self._smoothed(route, g.clearance))
        return out

    def _entry(
        self, g: _Graph, points: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Each point's entry into ``g.region`` (itself if inside, else its nearest point) and
        whether the straight way there stays in the domain."""
        entry = points.copy()
        outside = ~shapely.intersects_xy(g.region, points[:, 0], points[:, 1])
        if np.any(outside):
            lines = shapely.shortest_line(g.region, shapely.points(points[outside]))
            entry[outside] = shapely.get_coordinates(lines)[0::2]
        return entry, self.domain.covers_segments(points, entry)

    def _smoothed(self, route: NDArray[np.float64], clearance: float) -> NDArray[np.float64]:
        """``route`` (m, 2) shortcut where the domain allows, repeats and straight vertices dropped.

        A shortcut from vertex i to vertex j must stay in the domain and as far from its
        walls as the clearance, or as the nearer of its two ends if that is less.
        """
        keep = np.concatenate([[True], np.any(np.diff(route, axis=0) != 0.0, axis=1)])
        r = route[keep]
        if r.shape[0] <= 2:
            return r if r.shape[0] == 2 else np.vstack([r, r])
        boundary = self.domain.polygon.boundary
        room = np.minimum(
            np.asarray(shapely.distance(boundary, shapely.points(r)), dtype=np.float64),
            clearance,
        )
        tol = 1e-9 * max(self.domain.diameter, 1.0)
        out, i = [0], 0
        last = r.shape[0] - 1
        while i < last:
            j = np.arange(last, i + 1, -1)  # the farthest first
            lines = shapely.linestrings(
                np.stack([np.broadcast_to(r[i], (j.size, 2)), r[j]], axis=1)
            )
            ok = shapely.covers(self.domain.polygon, lines)
            ok &= shapely.distance(boundary, lines) >= np.minimum(room[i], room[j]) - tol
            hit = np.flatnonzero(ok)
            i = int(j[hit[0]]) if hit.size else i + 1
            out.append(i)
        return _straightened(r[out])


def _build(domain: Domain, clearance: float) -> _Graph:
    """The visibility graph of ``domain`` eroded by ``clearance``."""
    region: BaseGeometry = domain.polygon
    if clearance > 0.0:
        region = domain.polygon.buffer(-clearance, join_style="mitre", mitre_limit=_MITRE_LIMIT)
    region = shapely.orient_polygons(region) if not region.is_empty else region
    shapely.prepare(region)
    nodes = _reflex_vertices(region)
    n = nodes.shape[0]
    if n == 0:
        empty = np.zeros((0, 0))
        return _Graph(clearance, region, nodes, empty, np.zeros((0, 0), dtype=np.int32))
    i, j = np.triu_indices(n, 1)
    seen = _covers(region, nodes[i], nodes[j])
    i, j = i[seen], j[seen]
    w = np.hypot(*(nodes[i] - nodes[j]).T)
    # A zero weight would read as no edge: nodes that coincide are a hair apart.
    w = np.maximum(w, 1e-300)
    matrix = csr_matrix((w, (i, j)), shape=(n, n))
    distance, previous = dijkstra(matrix, directed=False, return_predecessors=True)
    return _Graph(clearance, region, nodes, distance, previous)


def _reflex_vertices(region: BaseGeometry) -> NDArray[np.float64]:
    """Vertices (n, 2) of the oriented ``region`` where it turns right (reflex corners)."""
    parts = list(region.geoms) if hasattr(region, "geoms") else [region]
    found = []
    for part in parts:
        if not isinstance(part, shapely.Polygon) or part.is_empty:
            continue
        for ring in (part.exterior, *part.interiors):
            v = np.asarray(ring.coords, dtype=np.float64)[:-1]
            e_in = v - np.roll(v, 1, axis=0)
            e_out = np.roll(v, -1, axis=0) - v
            turn = e_in[:, 0] * e_out[:, 1] - e_in[:, 1] * e_out[:, 0]
            scale = np.hypot(*e_in.T) * np.hypot(*e_out.T)
            found.append(v[turn < -_STRAIGHT * scale])
    return np.vstack(found) if found else np.zeros((0, 2))


def _covers(
    region: BaseGeometry, a: NDArray[np.float64], b: NDArray[np.float64]
) -> NDArray[np.bool_]:
    """Whether ``region`` covers each segment ``a[i] -> b[i]`` (arrays (q, 2))."""
    if a.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    lines = shapely.linestrings(np.stack([a, b], axis=1))
    same = np.all(a == b, axis=1)
    out = np.asarray(shapely.covers(region, lines), dtype=bool)
    if np.any(same):
        out[same] = shapely.intersects_xy(region, a[same, 0], a[same, 1])
    return out


def _sight(g: _Graph, points: NDArray[np.float64]) -> NDArray[np.float64]:
    """Distance (q, n) from each point to each node of ``g`` it sees in the region, inf elsewhere."""
    q, n = points.shape[0], g.nodes.shape[0]
    a = np.repeat(points, n, axis=0)
    b = np.tile(g.nodes, (q, 1))
    seen = _covers(g.region, a, b).reshape(q, n)
    d = np.hypot(*(a - b).T).reshape(q, n)
    return np.where(seen, d, np.inf)


def _node_path(previous: NDArray[np.int32], start: int, end: int) -> list[int]:
    """Nodes of the Dijkstra path ``start -> end`` from the predecessor matrix."""
    out = [end]
    while out[-1] != start:
        out.append(int(previous[start, out[-1]]))
    return out[::-1]


def _straightened(route: NDArray[np.float64]) -> NDArray[np.float64]:
    """``route`` (m, 2) without the interior vertices where it goes straight on."""
    if route.shape[0] <= 2:
        return route
    e_in = route[1:-1] - route[:-2]
    e_out = route[2:] - route[1:-1]
    cross = e_in[:, 0] * e_out[:, 1] - e_in[:, 1] * e_out[:, 0]
    dot = np.einsum("ij,ij->i", e_in, e_out)
    scale = np.hypot(*e_in.T) * np.hypot(*e_out.T)
    turns = (np.abs(cross) > _STRAIGHT * scale) | (dot < 0.0)
    return np.ascontiguousarray(route[np.concatenate([[True], turns, [True]])])
