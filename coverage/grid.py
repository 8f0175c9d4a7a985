"""Quadrature on a domain: a cell-centred lattice with cells clipped exactly to the domain (holes too)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from ecfleet.checks import check_positive, check_values
from ecfleet.coverage.domain import Domain
from ecfleet.coverage.geodesic import GeodesicMetric
from ecfleet.errors import ParameterError

# 2000 x 2000 lattice cells (the fine reference grid is 400 x 400): a guard against a step
# given in the wrong units, which would otherwise exhaust memory.
MAX_CELLS = 4_000_000


@dataclass(frozen=True, eq=False)
class QuadratureGrid:
    """A quadrature rule ``int_X f(q) dq ~ sum_g weights[g] f(points[g])`` on a domain.

    The lattice has square cells of side ``step`` starting at the domain's lower corner;
    every cell that meets the domain in positive area contributes one point, the centroid
    of the cell clipped to the domain, weighted by the clipped area. The rule is exact for
    affine integrands, and ``weights.sum()`` is the domain's area. On a non-convex domain a
    clipped cell can be non-convex (a reflex corner) or in pieces (a passage narrower than a
    cell): its point is then its centroid if that lies in the area, else a point inside the
    clipped cell (GEOS's point on surface), with the whole clipped area as its weight.

    Attributes
    ----------
    points : array of shape (G, 2)
        Quadrature points, inside the domain, ordered row-major by :attr:`index`.
    weights : array of shape (G,)
        Area of each clipped cell, in squared units of the coordinates.
    step : float
        Lattice cell side.
    origin : array of shape (2,)
        Lower corner of the lattice ``(min col0, min col1)`` (``domain.bounds[:2]``).
    shape : tuple of 2 ints
        ``(rows, cols)``: rows index column 0 (north), cols index column 1 (east).
    index : int array of shape (G, 2)
        ``(row, col)`` lattice index of each point.
    domain : Domain or None
        The domain the grid was built on.
    metric : GeodesicMetric or None
        The shortest in-area distance on the grid's points, built on first use, when the
        domain is not convex; None on a convex domain (or without one), where distances are
        Euclidean. Coverage (partition, cost, Lloyd) uses it whenever it is not None.
    """

    points: NDArray[np.float64]
    weights: NDArray[np.float64]
    step: float
    origin: NDArray[np.float64]
    shape: tuple[int, int]
    index: NDArray[np.int64]
    domain: Domain | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        g = self.points.shape[0]
        if self.points.shape != (g, 2) or self.weights.shape != (g,) or self.index.shape != (g, 2):
            raise ParameterError(
                "points",
                "QuadratureGrid",
                "(G, 2) with weights (G,) and index (G, 2)",
                f"shapes {self.points.shape}, {self.weights.shape}, {self.index.shape}",
            )
        for arr in (self.points, self.weights, self.origin, self.index):
            arr.setflags(write=False)

    @classmethod
    def from_domain(cls, domain: Domain, step: float) -> QuadratureGrid:
        """Build the clipped cell-centred lattice of side ``step`` on ``domain``.

        Cells whose four corners lie in the (convex) domain are kept whole, cells beyond
        one of its edges are dropped, and the cells that straddle the boundary are
        intersected with the domain polygon in one vectorised call. On a non-convex domain a
        cell is whole or missed when its centre is farther from the boundary (outline and
        holes) than half its diagonal, inside or outside; the others are intersected.

        Parameters
        ----------
        domain : Domain
        step : float
            Cell side (> 0), in the units of the domain's coordinates.
        """
        owner = "QuadratureGrid.from_domain"
        if not isinstance(domain, Domain):
            raise ParameterError("domain", owner, "a Domain", domain)
        step = check_positive(step, "step", owner)
        min0, min1, max0, max1 = domain.bounds
        # The 1e-9 slack keeps 1/0.05 from becoming 21 cells; the last node is then moved
        # out to the bound so that no sliver of the domain is ever left off the lattice.
        rows = max(1, math.ceil((max0 - min0) / step - 1e-9))
        cols = max(1, math.ceil((max1 - min1) / step - 1e-9))
        if rows * cols > MAX_CELLS:
            raise ParameterError(
                "step",
                owner,
                f"a float > 0 giving at most {MAX_CELLS} cells ({rows} x {cols} here)",
                step,
            )
        n0 = np.asarray(min0 + step * np.arange(rows + 1), dtype=np.float64)
        n1 = np.asarray(min1 + step * np.arange(cols + 1), dtype=np.float64)
        n0[-1], n1[-1] = max(n0[-1], max0), max(n1[-1], max1)

        if domain.is_convex:
            whole, missed = _classify_cells(domain, n0, n1)
        else:
            whole, missed = _classify_by_clearance(domain, n0, n1)
        r, c = np.nonzero(whole)
        whole_points = np.column_stack([0.5 * (n0[r] + n0[r + 1]), 0.5 * (n1[c] + n1[c + 1])])
        whole_weights = (n0[r + 1] - n0[r]) * (n1[c + 1] - n1[c])

        br, bc = np.nonzero(~whole & ~missed)
        clipped = shapely.intersection(
            shapely.box(n0[br], n1[bc], n0[br + 1], n1[bc + 1]), domain.polygon
        )
        area = shapely.area(clipped)
        keep = area > 0.0
        clip_points = _clipped_points(domain, clipped[keep])

        index = np.concatenate([np.column_stack([r, c]), np.column_stack([br[keep], bc[keep]])])
        points = np.concatenate([whole_points, clip_points])
        weights = np.concatenate([whole_weights, area[keep]])
        order = np.lexsort((index[:, 1], index[:, 0]))
        return cls(
            points=np.ascontiguousarray(points[order], dtype=np.float64),
            weights=np.ascontiguousarray(weights[order], dtype=np.float64),
            step=step,
            origin=np.array([min0, min1], dtype=np.float64),
            shape=(rows, cols),
            index=np.ascontiguousarray(index[order], dtype=np.int64),
            domain=domain,
        )

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @cached_property
    def metric(self) -> GeodesicMetric | None:
        if self.domain is None or self.domain.is_convex:
            return None
        return GeodesicMetric.build(self.domain, self.points, self.index, self.step)

    def cell_boxes(self, pad: float = 0.0) -> NDArray[np.object_]:
        """The lattice cell of each point, unclipped, as shapely boxes (G,).

        As :meth:`from_domain` cut them, each grown by ``pad`` on every side.
        """
        rows, cols = self.shape
        n0 = self.origin[0] + self.step * np.arange(rows + 1)
        n1 = self.origin[1] + self.step * np.arange(cols + 1)
        if self.domain is not None:
            n0[-1], n1[-1] = max(n0[-1], self.domain.bounds[2]), max(n1[-1], self.domain.bounds[3])
        r, c = self.index[:, 0], self.index[:, 1]
        boxes = shapely.box(n0[r] - pad, n1[c] - pad, n0[r + 1] + pad, n1[c + 1] + pad)
        return np.asarray(boxes, dtype=object)

    def integrate(self, values: ArrayLike) -> float:
        """``sum_g weights[g] values[g]``, the integral over the domain.

        Parameters
        ----------
        values : array_like of shape (G,)
            Integrand at :attr:`points`.
        """
        v = check_values(values, len(self), "values", "QuadratureGrid.integrate")
        return float(self.weights @ v)

    def to_lattice(self, values: ArrayLike, fill: float = np.nan) -> NDArray[np.float64]:
        """Scatter per-point values onto the (rows, cols) lattice for plotting.

        Parameters
        ----------
        values : array_like of shape (G,)
        fill : float
            Value of lattice cells outside the domain.

        Returns
        -------
        lattice : array of shape (rows, cols)
            ``lattice[row, col]``; row ``i`` is at column-0 (north) coordinate
            ``origin[0] + (i + 0.5) * step`` (see :meth:`lattice_centres`).
        """
        v = check_values(values, len(self), "values", "QuadratureGrid.to_lattice")
        out = np.full(self.shape, fill, dtype=np.float64)
        out[self.index[:, 0], self.index[:, 1]] = v
        return out

    def lattice_centres(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Centres of the whole lattice cells along each axis.

        Returns
        -------
        centres0 : array of shape (rows,)
            Column-0 (north) coordinate of each lattice row.
        centres1 : array of shape (cols,)
            Column-1 (east) coordinate of each lattice column.
        """
        rows, cols = self.shape
        return (
            self.origin[0] + self.step * (np.arange(rows) + 0.5),
            self.origin[1] + self.step * (np.arange(cols) + 0.5),
        )


def _classify_cells(
    domain: Domain, n0: NDArray[np.float64], n1: NDArray[np.float64]
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Which lattice cells lie wholly in the convex domain, and which miss it.

    With ``m_k(q) = n_k . (q - v_k)`` for the outward normal ``n_k`` of edge k, a cell is
    whole if ``m_k <= 0`` at its 4 corners for every edge, and misses the domain if
    ``m_k > 0`` at its 4 corners for some edge (a separating axis). Cells that are neither
    straddle the boundary and are clipped.

    Returns
    -------
    whole, missed : bool arrays of shape (len(n0) - 1, len(n1) - 1)
    """
    v = domain.vertices
    e = np.roll(v, -1, axis=0) - v
    normal = np.column_stack([e[:, 1], -e[:, 0]])  # outward for counter-clockwise vertices
    shape = (n0.size - 1, n1.size - 1)
    whole = np.ones(shape, dtype=bool)
    missed = np.zeros(shape, dtype=bool)
    for k in range(v.shape[0]):  # one pass per polygon edge
        m = normal[k, 0] * (n0[:, None] - v[k, 0]) + normal[k, 1] * (n1[None, :] - v[k, 1])
        highest = np.maximum(np.maximum(m[:-1, :-1], m[1:, :-1]), np.maximum(m[:-1, 1:], m[1:, 1:]))
        lowest = np.minimum(np.minimum(m[:-1, :-1], m[1:, :-1]), np.minimum(m[:-1, 1:], m[1:, 1:]))
        whole &= highest <= 0.0
        missed |= lowest > 0.0
    return whole, missed


def _classify_by_clearance(
    domain: Domain, n0: NDArray[np.float64], n1: NDArray[np.float64]
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Which lattice cells lie wholly in a (non-convex) domain, and which miss it.

    A cell whose centre is farther from the boundary than half the cell's diagonal lies on
    one side of it: whole if the centre is inside, missed otherwise.

    Returns
    -------
    whole, missed : bool arrays of shape (len(n0) - 1, len(n1) - 1)
    """
    c0, c1 = 0.5 * (n0[:-1] + n0[1:]), 0.5 * (n1[:-1] + n1[1:])
    h0, h1 = np.diff(n0), np.diff(n1)
    centres = np.stack(np.meshgrid(c0, c1, indexing="ij"), axis=-1).reshape(-1, 2)
    half = 0.5 * np.hypot(h0[:, None], h1[None, :]).ravel()
    clear = shapely.distance(domain.polygon.boundary, shapely.points(centres)) > half
    inside = domain.contains(centres)
    shape = (n0.size - 1, n1.size - 1)
    return (clear & inside).reshape(shape), (clear & ~inside).reshape(shape)


def _clipped_points(domain: Domain, pieces: NDArray[np.object_]) -> NDArray[np.float64]:
    """The quadrature point of each clipped cell (P,): its centroid, or a point inside it.

    On a convex domain the centroid (pulled in from round-off); on a non-convex one, a
    piece's centroid outside the area (a cell around a reflex corner, a cell cut in two) is
    replaced by GEOS's point on surface of the piece, which lies in it.
    """
    points = shapely.get_coordinates(shapely.centroid(pieces))
    if domain.is_convex:
        return pull_inside(domain, points)
    out = np.flatnonzero(~domain.contains(points))
    if out.size:
        points[out] = shapely.get_coordinates(shapely.point_on_surface(pieces[out]))
    return points


def pull_inside(domain: Domain, points: NDArray[np.float64]) -> NDArray[np.float64]:
    """Pull points outside the domain into it, in place; return ``points``.

    Convex domain: centroids of convex pieces of the domain (a clipped cell, a Voronoi cell)
    are inside in exact arithmetic; floating point may put them ~1e-17 outside. Shrinking
    those towards the domain centroid by a relative 1e-12 fixes that and moves no point that
    is inside. Meant for round-off only: a point further out stays outside.

    Non-convex domain (the centroid may lie in a hole or outside a reflex corner): a point
    outside goes to its nearest point of the closed area (onto the outline or a hole's
    boundary), nudged in by about 1e-9 of the domain's diameter if round-off leaves it out.

    Parameters
    ----------
    domain : Domain
    points : array of shape (n, 2)
        Modified in place.
    """
    out = ~domain.contains(points)
    if np.any(out):
        if domain.is_convex:
            centre = domain.centroid
            points[out] = centre + (points[out] - centre) * (1.0 - 1e-12)
        else:
            points[out] = _into_area(domain, points[out])
    return points


def _into_area(domain: Domain, points: NDArray[np.float64]) -> NDArray[np.float64]:
    """Points (n, 2) outside a domain moved to its nearest point, then in if still out (n, 2)."""
    moved = domain.nearest(points)
    out = np.flatnonzero(~domain.contains(moved))
    radius = 1e-9 * domain.diameter
    angles = np.linspace(0.0, 2.0 * np.pi, 8, endpoint=False)
    ring = np.column_stack([np.cos(angles), np.sin(angles)])
    for _ in range(4):  # 1e-9, 1e-8, ... of the diameter around the boundary point
        if out.size == 0:
            break
        trial = moved[out, None, :] + radius * ring[None, :, :]
        inside = domain.contains(trial.reshape(-1, 2)).reshape(out.size, ring.shape[0])
        hit = inside.any(axis=1)
        moved[out[hit]] = trial[hit, np.argmax(inside[hit], axis=1)]
        out, radius = out[~hit], radius * 10.0
    return moved
