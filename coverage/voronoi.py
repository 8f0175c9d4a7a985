"""Voronoi partition of a quadrature grid by nearest site, cell masses and density centroids.

On a convex domain "nearest" is Euclidean; on a non-convex one (reflex corners, holes) it is
the shortest in-area path, through the grid's :attr:`~ecfleet.coverage.grid.QuadratureGrid.metric`
(:mod:`~ecfleet.coverage.geodesic`): :func:`partition` and :func:`centroids` dispatch on it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from ecfleet.checks import check_int, check_points, check_values
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.errors import ParameterError

# Largest (points x sites) block of squared distances held at once (32 MiB of float64).
_BLOCK = 1 << 22
# From this many sites a k-d tree finds the nearest one faster than distances to every site.
_TREE_SITES = 64


def assign(points: ArrayLike, sites: ArrayLike) -> NDArray[np.intp]:
    """Label each point with its nearest site: the discrete Voronoi partition V(x).

    Parameters
    ----------
    points : array_like of shape (G, 2)
    sites : array_like of shape (N, 2)

    Returns
    -------
    labels : int array of shape (G,)
        ``labels[g] = argmin_i |points[g] - sites[i]|``; ties go to the lowest index, so a
        point on a bisector belongs to the first of the two sites.
    """
    p = check_points(points, "points", "assign", allow_empty=True)
    s = check_points(sites, "sites", "assign")
    return nearest(p, s)[0]


def nearest(
    points: NDArray[np.float64], sites: NDArray[np.float64]
) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """Nearest site and squared distance to it, without validation (the inner loop of Lloyd).

    Parameters
    ----------
    points : array of shape (G, 2)
    sites : array of shape (N, 2)

    Returns
    -------
    labels : int array of shape (G,)
        Index of the nearest site, ties to the lowest index.
    d2 : array of shape (G,)
        ``|points[g] - sites[labels[g]]|^2``.
    """
    if sites.shape[0] >= _TREE_SITES and points.shape[0] > 0:
        return _nearest_tree(points, sites)
    return _nearest_blocks(points, sites)


def _nearest_blocks(
    points: NDArray[np.float64], sites: NDArray[np.float64]
) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """:func:`nearest` by squared distances to every site, in bounded blocks of points."""
    g, n = points.shape[0], sites.shape[0]
    labels = np.empty(g, dtype=np.intp)
    d2 = np.empty(g, dtype=np.float64)
    chunk = max(1, _BLOCK // max(n, 1))
    for lo in range(0, g, chunk):  # blocks of points, so memory stays bounded
        p = points[lo : lo + chunk]
        block = (p[:, 0, None] - sites[None, :, 0]) ** 2
        block += (p[:, 1, None] - sites[None, :, 1]) ** 2
        lab = block.argmin(axis=1)
        labels[lo : lo + chunk] = lab
        d2[lo : lo + chunk] = np.take_along_axis(block, lab[:, None], axis=1)[:, 0]
    return labels, d2


def _squared(points: NDArray[np.float64], sites: NDArray[np.float64]) -> NDArray[np.float64]:
    """``|points[g] - sites[g]|^2`` row by row, rounded exactly as the brute-force blocks are."""
    d = (points[:, 0] - sites[:, 0]) ** 2
    d += (points[:, 1] - sites[:, 1]) ** 2
    return d


def _nearest_tree(
    points: NDArray[np.float64], sites: NDArray[np.float64]
) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """:func:`nearest` through a k-d tree: O(G log N) instead of O(G N) for many sites.

    The tree's two nearest candidates are compared with the brute-force formula, and points
    where they tie are settled by the blocks, so labels, distances and the tie rule (lowest
    index) are those of :func:`nearest` on every input.
    """
    idx = np.asarray(cKDTree(sites).query(points, k=2)[1], dtype=np.intp)
    first, second = idx[:, 0], idx[:, 1]
    d_first, d_second = _squared(points, sites[first]), _squared(points, sites[second])
    labels = np.where(d_second < d_first, second, first)
    d2 = np.minimum(d_first, d_second)
    tied = np.flatnonzero(d_first == d_second)  # maybe more sites at that distance: ask them all
    if tied.size:
        labels[tied], d2[tied] = _nearest_blocks(points[tied], sites)
    return labels, d2


def partition(
    grid: QuadratureGrid, sites: NDArray[np.float64]
) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """The Voronoi partition of the grid's points by ``sites`` (N, 2), without validation.

    Euclidean on a convex domain (:func:`nearest`); geodesic on a non-convex one (the grid's
    :attr:`~ecfleet.coverage.grid.QuadratureGrid.metric`: the nearest site along the shortest
    path inside the area).

    Returns
    -------
    labels : int array of shape (G,)
        Nearest site of each grid point, ties to the lowest index.
    d2 : array of shape (G,)
        Squared (Euclidean or geodesic) distance to it.
    """
    metric = grid.metric
    if metric is None:
        return nearest(grid.points, sites)
    return metric.nearest(sites)


def cell_masses(
    grid: QuadratureGrid, density: ArrayLike, labels: ArrayLike, n_sites: int
) -> NDArray[np.float64]:
    """Mass of each Voronoi cell, ``int_{V_i} mu(q) dq``.

    Parameters
    ----------
    grid : QuadratureGrid
    density : array_like of shape (G,)
        ``mu`` at the grid points, >= 0.
    labels : int array_like of shape (G,)
        Cell of each grid point, in ``[0, n_sites)`` (from :func:`assign`).
    n_sites : int
        Number of cells N.

    Returns
    -------
    masses : array of shape (N,)
    """
    owner = "cell_masses"
    n_sites = check_int(n_sites, "n_sites", owner)
    mu = check_density(grid, density, owner)
    lab = _check_labels(labels, len(grid), n_sites, owner)
    return np.bincount(lab, weights=grid.weights * mu, minlength=n_sites).astype(np.float64)


def centroids(
    grid: QuadratureGrid, density: ArrayLike, sites: ArrayLike, labels: ArrayLike | None = None
) -> NDArray[np.float64]:
    """Centroids of the Voronoi cells of ``sites`` with respect to ``mu``.

    ``c_i = (int_{V_i} mu)^{-1} int_{V_i} q mu(q) dq`` (paper, Section "Mathematical
    preliminaries"), by quadrature on ``grid``. On a non-convex domain the cells are geodesic
    (:func:`partition`) and each centroid is kept in the area and in its own cell
    (:meth:`~ecfleet.coverage.geodesic.GeodesicMetric.centroids`: the mass centroid where it
    sees its whole cell, else a point of the cell that lowers the cell's geodesic cost).

    Parameters
    ----------
    grid : QuadratureGrid
    density : array_like of shape (G,)
        ``mu`` at the grid points, >= 0.
    sites : array_like of shape (N, 2)
        Generators x of the partition.
    labels : int array_like of shape (G,), optional
        The partition, if already known (:func:`partition`).

    Returns
    -------
    c : array of shape (N, 2)
        A cell with zero mass keeps its site as its centroid.
    """
    owner = "centroids"
    mu = check_density(grid, density, owner)
    x = check_points(sites, "sites", owner)
    if labels is None:
        lab = partition(grid, x)[0]
    else:
        lab = _check_labels(labels, len(grid), x.shape[0], owner)
    metric = grid.metric
    if metric is not None:
        return metric.centroids(grid.weights * mu, lab, x)
    return weighted_centroids(grid.points, grid.weights * mu, lab, x)


def weighted_centroids(
    points: NDArray[np.float64],
    mass: NDArray[np.float64],
    labels: NDArray[np.intp],
    sites: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Mass centroid of each labelled group of points, without validation.

    Parameters
    ----------
    points : array of shape (G, 2)
    mass : array of shape (G,)
        Quadrature weight times density, >= 0.
    labels : int array of shape (G,)
    sites : array of shape (N, 2)
        Returned for groups of zero mass.

    Returns
    -------
    c : array of shape (N, 2)
    """
    n = sites.shape[0]
    m = np.bincount(labels, weights=mass, minlength=n)
    first = np.bincount(labels, weights=mass * points[:, 0], minlength=n)
    second = np.bincount(labels, weights=mass * points[:, 1], minlength=n)
    c = sites.copy()
    full = m > 0.0
    c[full, 0] = first[full] / m[full]
    c[full, 1] = second[full] / m[full]
    return c


def check_density(grid: QuadratureGrid, density: ArrayLike, owner: str) -> NDArray[np.float64]:
    """``density`` as a finite (G,) array of values >= 0, or ParameterError."""
    if not isinstance(grid, QuadratureGrid):
        raise ParameterError("grid", owner, "a QuadratureGrid", grid)
    mu = check_values(density, len(grid), "density", owner)
    if mu.size and mu.min() < 0.0:
        raise ParameterError(
            "density", owner, f"an array of shape ({len(grid)},) with values >= 0", float(mu.min())
        )
    return mu


def _check_labels(labels: ArrayLike, g: int, n: int, owner: str) -> NDArray[np.intp]:
    lab = np.asarray(labels)
    if lab.shape != (g,) or not np.issubdtype(lab.dtype, np.integer):
        raise ParameterError(
            "labels", owner, f"an int array of shape ({g},)", f"{lab.dtype} shape {lab.shape}"
        )
    if g and (lab.min() < 0 or lab.max() >= n):
        raise ParameterError(
            "labels", owner, f"labels in [0, {n})", int(lab.min() if lab.min() < 0 else lab.max())
        )
    return lab.astype(np.intp, copy=False)
