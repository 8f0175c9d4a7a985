"""Exact Voronoi cells of a set of sites, clipped to the domain, as shapely polygons.

Each cell is the convex domain clipped by bisector half-planes (Sutherland-Hodgman, all cells
at once, one neighbour per cell per step): first those of the site's Delaunay neighbours (a
speed-up only: Qhull may refuse or drop sites), then of every site that still cuts it, until
none does. A site cuts a convex cell if and only if one of the cell's vertices is strictly on
its side of the bisector, and only sites within twice the cell's radius (largest vertex
distance from the site) can (the "security radius" of clipping-based Voronoi construction),
so the check is exact and short. The cells come from arithmetic on vertices alone: no site set
(cocircular, collinear, lattice, near-duplicate, outside the domain) can make it fail, as
GEOS's Voronoi builder followed by an overlay did on cocircular lattice sites. Sites too far
out to own any of the domain are dropped first, and the rest are clipped in coordinates
scaled by a power of two, so squared distances stay finite however far out a site is.

On a non-convex domain (reflex corners, holes) the cells are geodesic (the nearest site along
the shortest in-area path, :mod:`~ecfleet.coverage.geodesic`): each is the union of the lattice
cells of a quadrature grid whose points the site owns, clipped to the area.
"""

from __future__ import annotations

import itertools

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage
from scipy.spatial import Delaunay, QhullError, cKDTree

from ecfleet.checks import check_points
from ecfleet.coverage.domain import Domain
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.coverage.voronoi import partition
from ecfleet.errors import ParameterError

# Vertex slots (rings x vertices) handled at once: a domain with many vertices is clipped in
# batches of cells so the padded rings stay within 2**20 slots (16 MiB of coordinate pairs).
_SLOTS = 1 << 20
# Sites that still cut a cell clipped by per pass (nearest first), and candidate neighbours per
# site where Qhull gives none.
_NEAREST = 6
# The check asks for sites within (1 + this) x twice a cell's radius: asking for more is safe.
_RADIUS_MARGIN = 1e-9
_EMPTY = shapely.Polygon()  # immutable, so one for every empty cell
# Growth of the lattice boxes a geodesic cell is the union of, relative to the lattice step.
_PAD = 1e-9
# Lattice cells along the longer side of the grid a non-convex domain's cells are drawn on
# when no grid is given.
PARTITION_CELLS = 100


def voronoi_cells(
    domain: Domain, sites: ArrayLike, grid: QuadratureGrid | None = None
) -> list[shapely.Polygon]:
    """The cells ``V_i(x) = {q in X : d(q, x_i) <= d(q, x_j) for all j}``, in site order.

    ``d`` is the Euclidean distance on a convex domain (exact cells), the geodesic one
    (shortest in-area path) on a non-convex domain, where each cell is the union of the
    lattice cells of ``grid`` whose points the site owns (:func:`~ecfleet.coverage.voronoi.partition`),
    clipped to the area.

    Parameters
    ----------
    domain : Domain
    sites : array_like of shape (N, 2)
        Any finite points, in the units of the domain: cocircular, collinear, lattice and
        near-duplicate sites and sites outside the domain are fine. Of several identical
        sites the first gets the cell and the later ones an empty polygon.
    grid : QuadratureGrid, optional
        Non-convex domain only: the grid on ``domain`` the cells are drawn on (e.g. the
        mission's estimation grid); default :data:`PARTITION_CELLS` lattice cells along the
        longer side of the bounding box.

    Returns
    -------
    cells : list of N shapely.Polygon
        Convex domain: valid convex cells that tile the domain: their union is the domain and
        their interiors are disjoint, up to round-off of the vertices. A site outside the
        domain may get an empty cell. Non-convex domain: valid polygons (holes where the
        cell surrounds one) that tile the area up to the lattice (overlapping by 1e-9 of a
        lattice step). Each is connected: a piece the lattice metric cuts off a cell joins
        the neighbour that borders it most.
    """
    owner = "voronoi_cells"
    if not isinstance(domain, Domain):
        raise ParameterError("domain", owner, "a Domain", domain)
    x = check_points(sites, "sites", owner)
    if not domain.is_convex:
        return _geodesic_cells(domain, x, grid, owner)
    # Partition the distinct sites: input index of each one's first copy, ascending.
    first = np.sort(np.unique(x, axis=0, return_index=True)[1])
    cells = [_EMPTY] * x.shape[0]
    for i, cell in zip(first.tolist(), clipped_cells(domain.vertices, x[first]), strict=True):
        cells[i] = cell
    return cells


def _geodesic_cells(
    domain: Domain, sites: NDArray[np.float64], grid: QuadratureGrid | None, owner: str
) -> list[shapely.Polygon]:
    """The geodesic cells of ``sites`` on a non-convex ``domain``, drawn on ``grid``'s lattice."""
    if grid is None:
        b = domain.bounds
        grid = QuadratureGrid.from_domain(domain, max(b[2] - b[0], b[3] - b[1]) / PARTITION_CELLS)
    elif grid.domain is not domain:
        raise ParameterError("grid", owner, "a QuadratureGrid built on this domain", grid)
    labels = _connected_labels(grid, partition(grid, sites)[0])
    # Grown by a hair, so that boxes meeting at a corner (diagonal lattice neighbours) merge.
    boxes = grid.cell_boxes(pad=_PAD * grid.step)
    order = np.argsort(labels, kind="stable")
    bounds = np.searchsorted(labels[order], np.arange(sites.shape[0] + 1))
    cells = [_EMPTY] * sites.shape[0]
    detached: list[shapely.Polygon] = []
    for i in range(sites.shape[0]):
        own = order[bounds[i] : bounds[i + 1]]
        if own.size == 0:
            continue
        parts = _polygon_parts(shapely.intersection(shapely.union_all(boxes[own]), domain.polygon))
        if parts:
            cells[i] = parts[0]
            detached.extend(parts[1:])
    # A lattice cell a hole's slanted edge cuts can keep a sliver that meets the rest of its
    # owner's cell only at a point inside the hole: it joins the cell it shares most edge with.
    reach = 2.0 * _PAD * grid.step
    for part in detached:
        shared = [
            shapely.length(shapely.intersection(part.boundary, c.buffer(reach))) for c in cells
        ]
        best = int(np.argmax(shared))
        if shared[best] > 0.0:
            cells[best] = _largest_polygon(shapely.union(cells[best], part))
    return cells


def _connected_labels(grid: QuadratureGrid, labels: NDArray[np.int64]) -> NDArray[np.int64]:
    """``labels`` with each site's detached lattice pieces handed to the neighbour they touch most.

    A geodesic Voronoi cell is connected, but the lattice metric's direction-dependent error
    can cut a thin piece off along a bisector far from the two sites (about 1 % of random
    five-site sets on an L with two holes). Each site keeps its largest 8-connected piece; every
    other piece goes to the label that borders it on most lattice cells, repeated until no
    piece is left (a piece with no labelled neighbour, cut off by the area itself, stays).

    Parameters
    ----------
    grid : QuadratureGrid
    labels : array of shape (G,)
        Owning site of each grid point.

    Returns
    -------
    labels : array of shape (G,)
    """
    image = grid.to_lattice(labels, fill=-1.0).astype(np.int64)
    eight = np.ones((3, 3), dtype=bool)
    for _ in range(labels.size):
        moved = False
        for site in np.unique(image[image >= 0]).tolist():
            pieces, count = ndimage.label(image == site, structure=eight)
            if count < 2:
                continue
            keep = 1 + int(np.argmax(np.bincount(pieces.ravel())[1:]))
            for piece in range(1, count + 1):
                if piece == keep:
                    continue
                mask = pieces == piece
                ring = ndimage.binary_dilation(mask, structure=eight) & ~mask
                around = image[ring]
                around = around[(around >= 0) & (around != site)]
                if around.size:
                    image[mask] = np.bincount(around).argmax()
                    moved = True
        if not moved:
            break
    return image[grid.index[:, 0], grid.index[:, 1]]


def _largest_polygon(geometry: shapely.Geometry) -> shapely.Polygon:
    """``geometry`` if a polygon, else its largest polygon part (empty if none), made valid."""
    parts = _polygon_parts(geometry)
    return parts[0] if parts else _EMPTY


def _polygon_parts(geometry: shapely.Geometry) -> list[shapely.Polygon]:
    """The valid polygon parts of positive area of ``geometry``, largest first."""
    parts: list[shapely.Polygon] = []
    for g in shapely.get_parts(geometry):
        if not isinstance(g, shapely.Polygon) or g.area <= 0.0:
            continue
        if g.is_valid:
            parts.append(g)
        else:
            parts.extend(_polygon_parts(shapely.make_valid(g)))
    return sorted(parts, key=lambda p: p.area, reverse=True)


def clipped_cells(
    vertices: NDArray[np.float64], sites: NDArray[np.float64]
) -> list[shapely.Polygon]:
    """Voronoi cells of distinct sites in a convex polygon, without validation.

    Parameters
    ----------
    vertices : array of shape (k, 2)
        The convex polygon's vertices, counter-clockwise, without the closing repeat.
    sites : array of shape (M, 2)
        Distinct sites.

    Returns
    -------
    cells : list of M shapely.Polygon
        Valid, possibly empty.
    """
    cells = [_EMPTY] * sites.shape[0]
    near = np.flatnonzero(_may_own(vertices, sites))
    # Clip in coordinates scaled by a power of two (exact) to below 1: squared distances of
    # sites however far out stay finite.
    top = float(np.abs(np.concatenate([vertices, sites[near]])).max())
    scale = 2.0 ** -int(np.frexp(top)[1]) if top > 0.0 else 1.0
    v, x = vertices * scale, sites[near] * scale
    m = x.shape[0]
    tree = cKDTree(x)
    first, second = _candidates(x, tree)
    batch = max(1, _SLOTS // (v.shape[0] + 2))
    for lo in range(0, m, batch):  # batches of cells, so a finely sampled polygon fits in memory
        own = np.arange(lo, min(lo + batch, m))
        pick = (first >= lo) & (first < own[-1] + 1)
        rings, count = _clip_batch(v, x, own, tree, first[pick] - lo, second[pick])
        for i, cell in zip(near[own].tolist(), _polygons(rings / scale, count), strict=True):
            cells[i] = cell
    return cells


def _may_own(vertices: NDArray[np.float64], sites: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Sites (M,) that may own part of the polygon: none farther out than the nearest by 2 D.

    With D the polygon's diameter and v a vertex, every point q of the polygon has
    ``|q - v| <= D``; a site x_j with ``|x_j - v| > |x_i - v| + 2 D`` is then farther from
    every q than x_i is, and its cell is empty (4 x the bounding box's larger side bounds
    2 D). Distances by ``hypot`` do not overflow.
    """
    span = float(np.ptp(vertices, axis=0).max())
    reach = np.hypot(sites[:, 0] - vertices[0, 0], sites[:, 1] - vertices[0, 1])
    return reach <= (reach.min() + 4.0 * span) * (1.0 + 1e-9)  # generous: keeping more is exact


def _candidates(
    sites: NDArray[np.float64], tree: cKDTree
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Likely Voronoi neighbours: pairs ``(i, j)`` grouped by i, nearest j first.

    The edges of Qhull's Delaunay triangulation (every pair of sites whose cells share an
    edge is one), or each site's nearest few sites where Qhull refuses (collinear sites,
    fewer than 3) or leaves a site out (near-duplicates). Only a speed-up: the cells are
    checked for sites that still cut them whatever the candidates.
    """
    m = sites.shape[0]
    if m == 1:
        return np.empty(0, dtype=np.intp), np.empty(0, dtype=np.intp)
    try:
        triangulation = Delaunay(sites)
    except QhullError:
        triangulation = None
    if triangulation is None or len(triangulation.coplanar):
        near = min(m, _NEAREST + 1)
        nbr = tree.query(sites, k=near)[1].reshape(m, near)[:, 1:]  # column 0: the site itself
        return np.repeat(np.arange(m), near - 1), nbr.ravel().astype(np.intp)
    start, adjacent = triangulation.vertex_neighbor_vertices
    first, second = np.repeat(np.arange(m), np.diff(start)), adjacent.astype(np.intp)
    # Nearest first: a near bisector cuts most, so the rings (and the work) shrink soonest.
    order = np.lexsort((((sites[second] - sites[first]) ** 2).sum(axis=1), first))
    return first[order], second[order]


def _clip_batch(
    vertices: NDArray[np.float64],
    sites: NDArray[np.float64],
    own: NDArray[np.intp],
    tree: cKDTree,
    rows: NDArray[np.intp],
    cols: NDArray[np.intp],
) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """Cells of the sites ``own`` (B,) as closed padded rings (B, C, 2) and vertex counts (B,).

    The rings start as the polygon, are clipped by the bisectors of the candidate pairs
    (``rows`` into ``own``, grouped; ``cols`` into ``sites``), then by every site that still
    cuts them. ``rings[i, :count[i]]`` are cell i's counter-clockwise vertices (clipping keeps
    the orientation and convexity up to round-off) and ``rings[i, count[i]]`` repeats the first.
    """
    b, m, k = own.size, sites.shape[0], vertices.shape[0]
    rings = np.zeros((b, k + 1, 2))
    rings[:, :k], rings[:, k] = vertices, vertices[0]
    count = np.full(b, k, dtype=np.intp)
    applied = np.empty(0, dtype=np.intp)  # row * m + col of every bisector clipped by
    live = np.arange(b)  # rings to check: all at first, then those clipped since
    while rows.size or live.size:  # each pass clips by bisectors not yet applied, so it ends
        if rows.size:
            rings, count = _clip_pairs(rings, count, rows, sites[own[rows]], sites[cols])
            applied = np.union1d(applied, rows * m + cols)
            live = np.unique(np.r_[live, rows])
        rows, cols = _cutting(rings, count, sites, own, live, tree, applied)
        live = live[:0]
    return rings, count


def _clip_pairs(
    rings: NDArray[np.float64],
    count: NDArray[np.intp],
    rows: NDArray[np.intp],
    site: NDArray[np.float64],
    other: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """Clip ring ``rows[p]`` by the bisector of ``site[p]`` and ``other[p]``, for every pair p.

    ``rows`` is grouped by ring; a ring's pairs are applied in turn, one per step.
    """
    rank = _rank(rows)
    order = np.argsort(rank, kind="stable")  # step r clips by every ring's r-th pair
    rows, site, other = rows[order], site[order], other[order]
    bounds = np.searchsorted(rank[order], np.arange(int(rank.max()) + 2))
    for lo, hi in zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True):
        rings, count = _clip(rings, count, rows[lo:hi], site[lo:hi], other[lo:hi])
    return rings, count


def _clip(
    rings: NDArray[np.float64],
    count: NDArray[np.intp],
    rows: NDArray[np.intp],
    site: NDArray[np.float64],
    other: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """Clip the closed rings ``rings[rows]`` (Sutherland-Hodgman) to ``|q - site| <= |q - other|``.

    The half-plane is ``(q - (site + other) / 2) . (other - site) <= 0``, the bisector
    computed once per pair. A vertex whose value is <= 0 is kept, and an edge whose ends
    have values of strictly opposite signs gains the point where it crosses the bisector; a
    convex ring gains at most one vertex.

    Returns
    -------
    rings : array of shape (B, C', 2)
        The closed rings, as many slots as the longest needs.
    count : int array of shape (B,)
        Vertices of each ring (a new array).
    """
    p, n = rings[rows], count[rows]
    side = _side(p, site, other)  # (R, C)
    start, end = side[:, :-1], side[:, 1:]  # edge e runs from vertex e to vertex e + 1
    valid = np.arange(start.shape[1]) < n[:, None]
    keep = valid & (start <= 0.0)
    cross = valid & (np.sign(start) * np.sign(end) < 0.0)
    t = np.where(cross, start, 0.0) / np.where(cross, start - end, 1.0)  # padding stays finite
    # Each edge emits its start (if kept), then its crossing (if any): interleave and compact.
    candidates = np.empty((rows.size, start.shape[1], 2, 2))
    candidates[:, :, 0] = p[:, :-1]
    candidates[:, :, 1] = p[:, :-1] + t[:, :, None] * (p[:, 1:] - p[:, :-1])
    emitted = np.stack([keep, cross], axis=2).reshape(rows.size, -1)
    count = count.copy()
    count[rows] = emitted.sum(axis=1)
    width = int(count.max()) + 1
    if width > rings.shape[1]:
        rings = np.concatenate([rings, np.zeros((rings.shape[0], 1, 2))], axis=1)
    order = np.argsort(~emitted, axis=1, kind="stable")[:, : rings.shape[1], None]
    out = np.take_along_axis(candidates.reshape(rows.size, -1, 2), order, axis=1)
    out[np.arange(rows.size), count[rows]] = out[:, 0]  # close each ring
    rings[rows] = out
    return rings[:, :width], count


def _cutting(
    rings: NDArray[np.float64],
    count: NDArray[np.intp],
    sites: NDArray[np.float64],
    own: NDArray[np.intp],
    live: NDArray[np.intp],
    tree: cKDTree,
    applied: NDArray[np.intp],
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Pairs (ring of ``live``, site) whose bisector, not yet applied, cuts the ring.

    A bisector cuts a convex ring if and only if one of its vertices is strictly on the far
    side, and only sites within twice the ring's radius R (largest vertex distance from its
    site) can: for ``|x_j - x_i| > 2 R`` and ``|q - x_i| <= R``, ``|q - x_j| >= |x_j - x_i|
    - |q - x_i| > R``. Pairs already applied are skipped (round-off can leave a vertex a hair
    beyond). Grouped by ring, nearest site first, at most :data:`_NEAREST` per ring: the
    others wait for the next check, as the nearest may leave them nothing to cut.
    """
    m, width = sites.shape[0], rings.shape[1]
    reach = 2.0 * np.sqrt(_radius2(rings[live], count[live], sites[own[live]]))
    found = tree.query_ball_point(sites[own[live]], r=reach * (1.0 + _RADIUS_MARGIN))
    lengths = np.fromiter(map(len, found), dtype=np.intp, count=live.size)
    rows = np.repeat(live, lengths)
    cols = np.fromiter(itertools.chain.from_iterable(found), dtype=np.intp, count=rows.size)
    todo = (cols != own[rows]) & ~np.isin(rows * m + cols, applied, assume_unique=True)
    rows, cols = rows[todo], cols[todo]
    cuts = np.zeros(rows.size, dtype=bool)
    step = max(1, _SLOTS // width)
    for lo in range(0, rows.size, step):  # pairs in blocks, so the gathered rings fit in memory
        r, c = rows[lo : lo + step], cols[lo : lo + step]
        valid = np.arange(width)[None, :] < count[r, None]
        cuts[lo : lo + step] = np.any(valid & (_side(rings[r], sites[own[r]], sites[c]) > 0.0), 1)
    rows, cols = rows[cuts], cols[cuts]
    order = np.lexsort((((sites[cols] - sites[own[rows]]) ** 2).sum(axis=1), rows))
    rows, cols = rows[order], cols[order]
    first = _rank(rows) < _NEAREST
    return rows[first], cols[first]


def _radius2(
    rings: NDArray[np.float64], count: NDArray[np.intp], site: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Largest squared distance from each site (B, 2) to its ring's vertices; 0 for no vertex."""
    d2 = (rings[:, :, 0] - site[:, 0, None]) ** 2 + (rings[:, :, 1] - site[:, 1, None]) ** 2
    d2[np.arange(rings.shape[1])[None, :] >= count[:, None]] = 0.0
    return d2.max(axis=1)


def _rank(rows: NDArray[np.intp]) -> NDArray[np.intp]:
    """Position of each entry of a grouped, non-empty index array (R,) within its group."""
    start = np.r_[0, np.flatnonzero(np.diff(rows)) + 1]
    return np.arange(rows.size) - np.repeat(start, np.diff(np.r_[start, rows.size]))


def _side(
    points: NDArray[np.float64], site: NDArray[np.float64], other: NDArray[np.float64]
) -> NDArray[np.float64]:
    """``(q - (site + other) / 2) . (other - site)`` for the points (R, C, 2) of each pair (R,).

    Negative on ``site``'s side of the bisector, positive on ``other``'s.
    """
    normal = other - site
    mid = 0.5 * (site + other)
    side = (points[:, :, 0] - mid[:, 0, None]) * normal[:, 0, None]
    side += (points[:, :, 1] - mid[:, 1, None]) * normal[:, 1, None]
    return side


def _polygons(rings: NDArray[np.float64], count: NDArray[np.intp]) -> list[shapely.Polygon]:
    """Closed padded rings (B, C, 2) as valid Polygons, empty where a ring encloses no area.

    Round-off can leave a sliver ring (a cell pinched between near-parallel bisectors) that
    GEOS calls invalid; the true cell is convex, so its vertices' convex hull repairs it.
    """
    b = rings.shape[0]
    valid = np.arange(rings.shape[1] - 1)[None, :] < count[:, None]
    p, q = rings[:, :-1], rings[:, 1:]
    twice_area = np.where(valid, p[:, :, 0] * q[:, :, 1] - q[:, :, 0] * p[:, :, 1], 0.0).sum(1)
    full = (count >= 3) & (twice_area > 0.0)
    cells = np.full(b, _EMPTY, dtype=object)
    if full.any():
        ring = shapely.linearrings(
            p[valid & full[:, None]], indices=np.repeat(np.arange(int(full.sum())), count[full])
        )
        cells[full] = shapely.polygons(ring)
    for i in np.flatnonzero(~shapely.is_valid(cells)):
        hull = shapely.convex_hull(shapely.multipoints(p[i, : count[i]]))
        ok = isinstance(hull, shapely.Polygon) and hull.area > 0.0
        cells[i] = hull if ok else _EMPTY
    return list(cells)
