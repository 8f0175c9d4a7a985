"""The coverage cost H(x; mu) of a set of sites, by quadrature."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ecfleet.checks import check_points
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.coverage.voronoi import check_density, partition


def coverage_cost(grid: QuadratureGrid, density: ArrayLike, sites: ArrayLike) -> float:
    """``H(x; mu) = sum_i int_{V_i(x)} |q - x_i|^2 mu(q) dq``.

    The paper's coverage function measured from the sites rather than the centroids and
    without a factor 1/2; the two agree at a centroidal Voronoi configuration, and this form
    is the one Lloyd's iteration (eq. Lloyd) never increases.

    On a non-convex domain (reflex corners, holes) the distance is geodesic, the shortest
    path inside the area: ``H(x) = sum_g w_g mu_g min_i d_g(q_g, x_i)^2`` over the grid
    points ``q_g`` with weights ``w_g`` (:mod:`~ecfleet.coverage.geodesic` gives ``d_g`` and
    its lattice error), the cells ``V_i`` being geodesic Voronoi cells. On a convex domain
    ``d_g`` is the Euclidean distance and the result is unchanged.

    Parameters
    ----------
    grid : QuadratureGrid
    density : array_like of shape (G,)
        ``mu`` at the grid points, >= 0.
    sites : array_like of shape (N, 2)

    Returns
    -------
    H : float
        In units of density x length^4 (density x area x squared distance).
    """
    mu = check_density(grid, density, "coverage_cost")
    x = check_points(sites, "sites", "coverage_cost")
    return cost_of_partition(grid, mu, partition(grid, x)[1])


def cost_of_partition(
    grid: QuadratureGrid, density: NDArray[np.float64], d2: NDArray[np.float64]
) -> float:
    """H from each grid point's squared distance to its nearest site, ``d2`` (G,) (see :func:`partition`).

    Each point belongs to its nearest site, so the integrand is min_i |q - x_i|^2 mu(q);
    ``density`` (G,) is assumed checked. For callers that already hold the partition.
    """
    return float((grid.weights * density) @ d2)


def field_integral(grid: QuadratureGrid, density: ArrayLike) -> float:
    """``int_X mu(q) dq``, the total mass of the density (units: density x area)."""
    return grid.integrate(check_density(grid, density, "field_integral"))
