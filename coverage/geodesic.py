"""Geodesic (shortest in-area path) distances from sites to the points of a lattice on a non-convex domain.

On a domain with reflex corners or holes the coverage cost measures each point's distance to
its nearest vehicle along the shortest path that stays in the area, not through a hole:

    H(P) = sum_g w_g phi_g min_j d_g(q_g, p_j)^2

(``w_g`` the quadrature weight of grid point ``q_g``, ``phi_g`` the density there, ``p_j`` the
sites). :class:`GeodesicMetric` gives ``d_g`` from any site to every lattice point:

* ``d(p, q) = |q - p|`` where the segment ``p q`` lies in the closed area (``q`` is *visible*
  from ``p``): exact;
* elsewhere ``d(p, q) = min_w |w - p| + L(w, q)`` over the visible points ``w`` that have a
  hidden lattice neighbour (the edge of ``p``'s visibility region), ``L`` the shortest path on
  the lattice graph: each point joined to its 16 lattice neighbours (offsets (1, 0), (1, 1),
  (2, 1) and their symmetries) by a straight edge as long as the segment, kept only where the
  segment stays in the area (:meth:`Domain.covers_segments`), solved by multi-source Dijkstra
  (:func:`scipy.sparse.csgraph.dijkstra`, ``min_only``).

Error against the true geodesic: none on visible points. Beyond a corner, the lattice part of
the path overestimates a straight run by at most ``1 / cos(alpha / 2) - 1`` for ``alpha`` the
widest angle between neighbouring lattice directions: 2.7 % with 16 neighbours (26.6 degrees),
8.2 % with 8 (45 degrees); the path from the last visible point to a hidden one is at most that
much longer than the straight line. ``d`` is never shorter than the Euclidean distance, and
never shorter than the true geodesic (every edge is a segment in the area).
Measured around a 40 m square hole in a 100 m square against the exact shortest paths (a
visibility graph of the corners), 300 points, lattice step 2 m and 1 m: largest excess 2.1 %
and 2.0 % with 16 neighbours (mean 0.6 %, 0.5 %), 5.9 % and 5.8 % with 8 (mean 1.6 %, 1.5 %);
16 neighbours cost about 1.5 x the Dijkstra time of 8, so they are the default.

Points are rows ``[north, east]`` in the mission frame, lengths in its units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import shapely
from numpy.typing import NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from ecfleet.coverage.domain import Domain

__all__ = ["GeodesicMetric", "LATTICE_OFFSETS"]

# Lattice neighbours (half of them: each edge is stored both ways): 16 in all.
LATTICE_OFFSETS = np.array(
    [[1, 0], [0, 1], [1, 1], [1, -1], [1, 2], [2, 1], [1, -2], [2, -1]], dtype=np.int64
)
# Largest (edges x pairs) block of the visibility test (512 KiB of float64 per array: in cache).
_BLOCK = 1 << 16
# Lattice points joined to a site that sees none of them (a site in a sliver of the area).
_BLIND_SEEDS = 4


@dataclass(frozen=True, eq=False)
class GeodesicMetric:
    """Shortest in-area distances from sites to the points of a lattice on a domain (see the module).

    Build it with :meth:`build` (or :attr:`QuadratureGrid.metric`), once per point set.

    Attributes
    ----------
    domain : Domain
    points : array of shape (G, 2)
        The lattice points, in the closed area.
    index : int array of shape (G, 2)
        Lattice ``(row, col)`` of each point (distinct).
    step : float
        Lattice spacing.
    graph : scipy.sparse.csr_matrix of shape (G, G)
        Symmetric lattice edges, each weighted by its length.
    clearance : array of shape (G,)
        Distance from each point to the area's boundary (outline and holes).
    """

    domain: Domain
    points: NDArray[np.float64]
    index: NDArray[np.int64]
    step: float
    graph: csr_matrix
    clearance: NDArray[np.float64]
    _edges: NDArray[np.float64] = field(repr=False)
    _tree: cKDTree = field(repr=False)
    _coarse: dict[int, tuple[GeodesicMetric, NDArray[np.intp]]] = field(
        default_factory=dict, repr=False
    )

    @classmethod
    def build(
        cls,
        domain: Domain,
        points: NDArray[np.float64],
        index: NDArray[np.int64],
        step: float,
        offsets: NDArray[np.int64] = LATTICE_OFFSETS,
    ) -> GeodesicMetric:
        """The metric on ``points`` (G, 2) at lattice ``index`` (G, 2) of spacing ``step``.

        ``offsets`` (k, 2) are the lattice neighbours joined (each edge once; default 16
        neighbours, ``LATTICE_OFFSETS[:4]`` gives 8).
        """
        p = np.ascontiguousarray(points, dtype=np.float64)
        idx = np.asarray(index, dtype=np.int64)
        g = p.shape[0]
        clearance = np.asarray(
            shapely.distance(domain.polygon.boundary, shapely.points(p)), dtype=np.float64
        )
        rows, cols = (idx.max(axis=0) + 1).tolist() if g else (0, 0)
        lookup = np.full((rows + 2, cols + 4), -1, dtype=np.int64)  # padded: no bounds checks
        lookup[idx[:, 0], idx[:, 1]] = np.arange(g)
        first, second = [], []
        for dr, dc in np.asarray(offsets).tolist():
            other = lookup[idx[:, 0] + dr, idx[:, 1] + dc]
            a = np.flatnonzero(other >= 0)
            first.append(a)
            second.append(other[a])
        a, b = np.concatenate(first), np.concatenate(second)
        length = np.hypot(p[a, 0] - p[b, 0], p[a, 1] - p[b, 1])
        check = np.flatnonzero(length > np.maximum(clearance[a], clearance[b]))
        keep = np.ones(a.size, dtype=bool)
        keep[check] = domain.covers_segments(p[a[check]], p[b[check]])
        a, b, length = a[keep], b[keep], length[keep]
        a, b, length = _connected(p, a, b, length)
        graph = csr_matrix(
            (np.concatenate([length, length]), (np.concatenate([a, b]), np.concatenate([b, a]))),
            shape=(g, g),
        )
        for arr in (p, idx, clearance):
            arr.setflags(write=False)
        return cls(
            domain,
            p,
            idx,
            float(step),
            graph,
            clearance,
            np.ascontiguousarray(domain.edges),
            cKDTree(p),
        )

    def __len__(self) -> int:
        return int(self.points.shape[0])

    # ------------------------------------------------------------------ visibility
    def visible(
        self, site: NDArray[np.float64], among: NDArray[np.intp] | None = None
    ) -> NDArray[np.bool_]:
        """Whether the segment from ``site`` (2,) (in the area) to each point stays in the area.

        Parameters
        ----------
        site : array of shape (2,)
            Inside the closed area.
        among : int array of shape (m,), optional
            Only these points (default: all).

        Returns
        -------
        visible : bool array of shape (G,) or (m,)
        """
        idx = np.arange(len(self)) if among is None else np.asarray(among, dtype=np.intp)
        s = np.asarray(site, dtype=np.float64).reshape(1, 2)
        return self._sees(np.zeros(idx.size, dtype=np.intp), s, idx)

    def _sees(
        self, which: NDArray[np.intp], sites: NDArray[np.float64], among: NDArray[np.intp]
    ) -> NDArray[np.bool_]:
        """Whether ``sites[which[k]]`` sees point ``among[k]``, for every pair k (P,).

        A point within its own clearance (or the site's) of the site is visible (the disc of
        that radius lies in the area). Another is hidden when it lies strictly behind a
        boundary edge that faces the site, inside the cone the edge subtends: the segment then
        crosses the edge. Pairs within round-off of a cone's side (a segment through a
        vertex), and every pair of a site on the boundary, are settled by
        :meth:`Domain.covers_segments`.
        """
        site_clear = np.asarray(
            shapely.distance(self.domain.polygon.boundary, shapely.points(sites)), dtype=np.float64
        )
        s, q = sites[which], self.points[among]
        gap = np.hypot(q[:, 0] - s[:, 0], q[:, 1] - s[:, 1])
        vis = gap <= np.maximum(self.clearance[among], site_clear[which])
        rest = np.flatnonzero(~vis)
        if rest.size == 0:
            return vis
        edge = site_clear[which[rest]] <= 1e-9 * self.domain.diameter  # on the boundary
        exact = [rest[edge]]
        rest = rest[~edge]
        rest = rest[np.argsort(which[rest], kind="stable")]
        starts = np.searchsorted(which[rest], np.arange(sites.shape[0] + 1))
        a, b = self._edges[:, 0], self._edges[:, 1]
        e = b - a
        length = np.hypot(e[:, 0], e[:, 1])
        scale = 1e-12 * length * (self.domain.diameter + 1.0)
        for i in np.flatnonzero(np.diff(starts)).tolist():  # site by site: its facing edges
            k = rest[starts[i] : starts[i + 1]]
            site = sites[i]
            sa, sb = a - site, b - site
            # The area is on each edge's left: the edge faces the site if the site is too.
            front = np.flatnonzero(e[:, 1] * sa[:, 0] - e[:, 0] * sa[:, 1] > scale)
            if front.size == 0:  # nothing faces it: it sees everything
                vis[k] = True
                continue
            hidden, unsure = _behind(q[k] - site, sa[front], sb[front], e[front], length[front])
            vis[k] = ~hidden
            exact.append(k[unsure & ~hidden])
        check = np.concatenate(exact)
        if check.size:
            vis[check] = self.domain.covers_segments(s[check], q[check])
        return vis

    def _visibility(self, sites: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Which points each site (N, 2) sees, (N, G)."""
        n, g = sites.shape[0], len(self)
        which = np.repeat(np.arange(n, dtype=np.intp), g)
        among = np.tile(np.arange(g, dtype=np.intp), n)
        return self._sees(which, sites, among).reshape(n, g)

    # ------------------------------------------------------------------ distances
    def _inside(self, sites: NDArray[np.float64]) -> NDArray[np.float64]:
        """Sites moved to their nearest point of the closed area (those inside stay put)."""
        return self.domain.nearest(sites)

    def _seeds(
        self, sites: NDArray[np.float64], vis: NDArray[np.bool_]
    ) -> list[tuple[NDArray[np.intp], NDArray[np.float64]]]:
        """For each site (N, 2) with visibility ``vis`` (N, G): the points its hidden points are
        reached through (visible, with a hidden lattice neighbour) and their exact distances."""
        hidden_next = np.asarray(self.graph @ (~vis).T.astype(np.float64)).T > 0.0  # (N, G)
        out = []
        for site, v, h in zip(sites, vis, hidden_next, strict=True):
            if not np.any(v):  # a site in a sliver that sees no point: its nearest few
                near = self._tree.query(site, k=min(_BLIND_SEEDS, len(self)))[1]
                seeds = np.atleast_1d(np.asarray(near, dtype=np.intp))
            else:
                seeds = np.flatnonzero(v & h)
            gap = np.hypot(self.points[seeds, 0] - site[0], self.points[seeds, 1] - site[1])
            out.append((seeds, gap))
        return out

    def _lattice(
        self, seeds: list[tuple[NDArray[np.intp], NDArray[np.float64]]]
    ) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
        """Multi-source Dijkstra from virtual site nodes joined to their seeds.

        Returns the distance (G,) and the source's position in ``seeds`` (G,), -1 unreached.
        """
        g, m = len(self), len(seeds)
        counts = np.array([s[0].size for s in seeds], dtype=np.int64)
        if counts.sum() == 0:
            return np.full(g, np.inf), np.full(g, -1, dtype=np.intp)
        base = self.graph
        indptr = np.concatenate([base.indptr, base.indptr[-1] + np.cumsum(counts)])
        indices = np.concatenate([base.indices, *(s[0] for s in seeds)])
        data = np.concatenate([base.data, *(s[1] for s in seeds)])
        graph = csr_matrix((data, indices, indptr), shape=(g + m, g + m))
        dist, _, source = dijkstra(
            graph,
            directed=True,
            indices=np.arange(g, g + m),
            min_only=True,
            return_predecessors=True,
        )
        label = np.where(source[:g] >= 0, source[:g] - g, -1).astype(np.intp)
        return np.asarray(dist[:g], dtype=np.float64), label

    def distances(self, site: NDArray[np.float64]) -> NDArray[np.float64]:
        """``d(site, q)`` (G,) for every point ``q`` (see the module)."""
        s = self._inside(np.asarray(site, dtype=np.float64).reshape(1, 2))
        vis = self._visibility(s)
        d, _ = self._lattice(self._seeds(s, vis))
        gap = np.hypot(self.points[:, 0] - s[0, 0], self.points[:, 1] - s[0, 1])
        return np.where(vis[0], gap, d)

    def nearest(self, sites: NDArray[np.float64]) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
        """Nearest site of every point and the squared distance to it, geodesically.

        Parameters
        ----------
        sites : array of shape (N, 2)
            Any points; one outside the area is measured from its nearest point of the area.

        Returns
        -------
        labels : int array of shape (G,)
            Index of the nearest site; of identical sites the first.
        d2 : array of shape (G,)
            ``d(q_g, sites[labels[g]])^2``.
        """
        x = self._inside(np.asarray(sites, dtype=np.float64).reshape(-1, 2))
        first = np.sort(np.unique(x, axis=0, return_index=True)[1])
        distinct = x[first]
        vis = self._visibility(distinct)
        best, label = self._lattice(self._seeds(distinct, vis))
        for k, (s, v) in enumerate(zip(distinct, vis, strict=True)):
            gap = np.hypot(self.points[:, 0] - s[0], self.points[:, 1] - s[1])
            better = v & ((gap < best) | ((gap == best) & (k < label)))
            best[better] = gap[better]
            label[better] = k
        return first[label].astype(np.intp), best**2

    def two_nearest(
        self, sites: NDArray[np.float64]
    ) -> tuple[NDArray[np.intp], NDArray[np.float64], NDArray[np.float64]]:
        """Nearest site of every point, and the squared distances to the nearest and second nearest.

        Returns labels (G,), ``d1`` (G,), ``d2`` (G,) (``inf`` for a single site).
        """
        g = len(self)
        label = np.zeros(g, dtype=np.intp)
        d1, d2 = np.full(g, np.inf), np.full(g, np.inf)
        for k, s in enumerate(np.asarray(sites, dtype=np.float64).reshape(-1, 2)):
            d = self.distances(s) ** 2
            closer = d < d1
            d2 = np.where(closer, d1, np.minimum(d2, d))
            d1 = np.where(closer, d, d1)
            label[closer] = k
        return label, d1, d2

    # ------------------------------------------------------------------ Lloyd's centroids
    def centroids(
        self,
        mass: NDArray[np.float64],
        labels: NDArray[np.intp],
        sites: NDArray[np.float64],
        d2: NDArray[np.float64] | None = None,
    ) -> NDArray[np.float64]:
        """Lloyd's update of each site in its own cell, never raising the cell's geodesic cost.

        Cell ``i`` (the points labelled ``i``) moves its site to the mass centroid ``c`` of its
        points when ``c`` lies in the area and in the cell (its nearest point is labelled ``i``)
        and sees every point of the cell that carries mass: then the cell's geodesic cost at
        ``c`` is its Euclidean cost, which ``c`` minimises, and so no more than at the site.
        Otherwise (a cell wrapped round a hole or a reflex corner) the candidate is the cell's
        point nearest ``c``, taken only if it lowers the cell's cost. A cell without mass, or
        whose candidate does not lower its cost, keeps its site. Each update therefore lowers
        ``H`` or leaves it, and every new site lies in the area and in its own cell.

        Parameters
        ----------
        mass : array of shape (G,)
            Quadrature weight times density, >= 0.
        labels : int array of shape (G,)
            The partition of ``sites`` (:meth:`nearest`).
        sites : array of shape (N, 2)
        d2 : array of shape (G,), optional
            The squared distances of that partition (computed if needed and not given).

        Returns
        -------
        c : array of shape (N, 2)
        """
        n = sites.shape[0]
        m = np.bincount(labels, weights=mass, minlength=n)
        first = np.bincount(labels, weights=mass * self.points[:, 0], minlength=n)
        second = np.bincount(labels, weights=mass * self.points[:, 1], minlength=n)
        out = np.array(sites, dtype=np.float64, copy=True)
        full = np.flatnonzero(m > 0.0)
        if full.size == 0:
            return out
        centre = np.column_stack([first[full] / m[full], second[full] / m[full]])
        heavy = np.flatnonzero(mass > 0.0)
        order = heavy[np.argsort(labels[heavy], kind="stable")]
        bounds = np.searchsorted(labels[order], np.r_[full, full + 1].reshape(2, -1))
        inside = self.domain.contains(centre)
        near_label = labels[self._tree.query(centre)[1]]
        cells = [order[bounds[0, j] : bounds[1, j]] for j in range(full.size)]
        sizes = np.array([c.size for c in cells], dtype=np.intp)
        which = np.repeat(np.arange(full.size, dtype=np.intp), sizes)
        seen = self._sees(which, self._inside(centre), np.concatenate(cells))
        seen_all = np.bincount(which, weights=~seen, minlength=full.size) == 0
        for j, i in enumerate(full.tolist()):
            if inside[j] and near_label[j] == i and seen_all[j]:
                out[i] = centre[j]
                continue
            cell = cells[j]
            if d2 is None:
                d2 = self.nearest(sites)[1]
            c = centre[j]
            gap = (self.points[cell, 0] - c[0]) ** 2 + (self.points[cell, 1] - c[1]) ** 2
            candidate = self.points[cell[int(np.argmin(gap))]]
            if np.array_equal(candidate, sites[i]):
                continue  # already there
            cost = float(mass[cell] @ (self.distances(candidate)[cell] ** 2))
            if cost < float(mass[cell] @ d2[cell]):
                out[i] = candidate
        return out

    # ------------------------------------------------------------------ coarse copies
    def binned(
        self, mass: NDArray[np.float64], target: int
    ) -> tuple[GeodesicMetric, NDArray[np.float64]]:
        """The lattice binned into blocks of ``f x f`` points, and each block's mass.

        ``f >= 2`` is the least block side leaving at most about ``target`` blocks. A block is
        represented by its point nearest the blocks' mean point (in the area, whatever the
        block's shape), and the blocks form a lattice of spacing ``f step`` with its own metric
        (built once per ``f``). Blocks without mass are kept: paths run through them.

        Returns the coarse metric and the masses (B,).
        """
        f = max(2, math.ceil(math.sqrt(len(self) / max(target, 1))))
        if f not in self._coarse:
            block = self.index // f
            key = block[:, 0] * (int(block[:, 1].max()) + 1) + block[:, 1]
            uniq, inverse = np.unique(key, return_inverse=True)
            count = np.bincount(inverse).astype(np.float64)
            mean = np.column_stack(
                [
                    np.bincount(inverse, weights=self.points[:, 0]) / count,
                    np.bincount(inverse, weights=self.points[:, 1]) / count,
                ]
            )
            gap = ((self.points - mean[inverse]) ** 2).sum(axis=1)
            order = np.lexsort((gap, inverse))
            rep = order[np.searchsorted(inverse[order], np.arange(uniq.size))]
            coarse = GeodesicMetric.build(self.domain, self.points[rep], block[rep], f * self.step)
            self._coarse[f] = (coarse, inverse.astype(np.intp))
        coarse, inverse = self._coarse[f]
        return coarse, np.bincount(inverse, weights=mass, minlength=len(coarse)).astype(np.float64)


def _behind(
    q: NDArray[np.float64],
    sa: NDArray[np.float64],
    sb: NDArray[np.float64],
    e: NDArray[np.float64],
    length: NDArray[np.float64],
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Which points ``q`` (P, 2) are strictly behind one of the edges ``a -> b``, seen from 0.

    ``sa``, ``sb`` (E, 2) are the edges' ends and ``e`` (E, 2) their vectors, ``length`` (E,)
    their lengths, every edge facing the origin. Returns ``hidden`` (P,) and ``unsure`` (P,):
    behind an edge within round-off of its cone's side (to be checked exactly).
    """
    hidden = np.zeros(q.shape[0], dtype=bool)
    unsure = np.zeros(q.shape[0], dtype=bool)
    qn = np.hypot(q[:, 0], q[:, 1])
    ra = 1e-9 * np.hypot(sa[:, 0], sa[:, 1])  # round-off of a cone's side, x |q|
    rb = 1e-9 * np.hypot(sb[:, 0], sb[:, 1])
    block = max(1, _BLOCK // e.shape[0])
    for lo in range(0, q.shape[0], block):  # points in blocks: (edges x points) in memory
        p, n = q[lo : lo + block], qn[None, lo : lo + block]
        # Beyond the edge's line (the side away from the site), and inside its cone.
        beyond = e[:, 0, None] * (p[None, :, 1] - sa[:, 1, None]) - e[:, 1, None] * (
            p[None, :, 0] - sa[:, 0, None]
        )
        left = sa[:, 0, None] * p[None, :, 1] - sa[:, 1, None] * p[None, :, 0]
        right = p[None, :, 0] * sb[:, 1, None] - p[None, :, 1] * sb[:, 0, None]
        far = beyond < -1e-12 * length[:, None] * n
        tol_a, tol_b = ra[:, None] * n, rb[:, None] * n
        hidden[lo : lo + block] = np.any(far & (left > tol_a) & (right > tol_b), axis=0)
        unsure[lo : lo + block] = np.any(far & (left >= -tol_a) & (right >= -tol_b), axis=0)
    return hidden, unsure


def _connected(
    points: NDArray[np.float64],
    a: NDArray[np.int64],
    b: NDArray[np.int64],
    length: NDArray[np.float64],
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """The edges plus one per stray component of the lattice graph, so every point is reachable.

    A passage narrower than the lattice (a sliver between a hole and the outline) can cut the
    lattice graph where the area is connected; each smaller component is joined to the largest
    by its closest pair of points, at their Euclidean distance (an underestimate there).
    """
    g = points.shape[0]
    if g < 2:
        return a, b, length
    graph = csr_matrix((length, (a, b)), shape=(g, g))
    count, comp = connected_components(graph, directed=False)
    if count == 1:
        return a, b, length
    main = int(np.argmax(np.bincount(comp)))
    members = np.flatnonzero(comp == main)
    tree = cKDTree(points[members])
    extra_a, extra_b, extra_len = [], [], []
    for c in range(count):
        if c == main:
            continue
        own = np.flatnonzero(comp == c)
        found = tree.query(points[own])
        dist, near = np.atleast_1d(found[0]), np.atleast_1d(found[1])
        k = int(np.argmin(dist))
        extra_a.append(own[k])
        extra_b.append(members[int(near[k])])
        extra_len.append(float(dist[k]))
    return (
        np.concatenate([a, np.array(extra_a, dtype=np.int64)]),
        np.concatenate([b, np.array(extra_b, dtype=np.int64)]),
        np.concatenate([length, np.array(extra_len)]),
    )
