"""Phase II on the estimate: the coverage density, the global start and Lloyd on a fine quadrature.

Phase II is Lloyd's algorithm with mu set to the estimate (paper, eq. phaseII). Three choices
make it robust on fields unlike the paper's:

* **Density.** The estimate minus ``significance`` posterior standard deviations, clipped at 0
  (a lower confidence bound). Where the field is empty the estimate is noise of about one
  standard deviation, which the bound removes; a weak but real bump keeps nearly all its
  weight, which a hard cut at z standard deviations would erase.
* **Quadrature.** Centroids are integrals of the density; on the estimation grid (a few cells
  per kernel length scale) they are off by a fraction of a cell, which costs a narrow plume
  several percent. The mean is evaluated on a grid :data:`FINE_FACTOR` times finer per side
  (a mean query costs O(readings) per point) and the variance taken from the nearest
  estimation-grid point.
* **Re-placement.** Lloyd keeps a vehicle whose cell holds almost no mass where it is (its
  centroid is undefined): the live estimate can empty a cell after the start. Every Phase II
  round compares the current configuration with a few fresh multi-start Lloyd runs seeded
  from it and moves the fleet to a better one when it is better by more than
  :data:`REPLACE_GAIN`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ecfleet.coverage.assignment import match_sites
from ecfleet.coverage.domain import Domain
from ecfleet.coverage.grid import QuadratureGrid, pull_inside
from ecfleet.coverage.lloyd import best_coverage, lloyd
from ecfleet.coverage.voronoi import nearest
from ecfleet.estimation.base import FieldEstimator

__all__ = ["FINE_FACTOR", "REPLACE_GAIN", "CoverageMap", "coverage_map", "global_start", "settle"]

# Fine quadrature cells per estimation-grid cell side.
FINE_FACTOR = 2
# Relative cost improvement that justifies re-placing the fleet during Phase II.
REPLACE_GAIN = 2e-3


@dataclass(frozen=True, eq=False)
class CoverageMap:
    """The Phase II density on the fine quadrature.

    Attributes
    ----------
    grid : QuadratureGrid
        The fine quadrature.
    density : array of shape (F,)
        max(mean - z sd, 0) at its points.
    """

    grid: QuadratureGrid
    density: NDArray[np.float64]


def fine_grid(domain: Domain, grid: QuadratureGrid) -> QuadratureGrid:
    """The quadrature :data:`FINE_FACTOR` times finer than ``grid`` per side."""
    return QuadratureGrid.from_domain(domain, grid.step / FINE_FACTOR)


def coverage_map(
    estimator: FieldEstimator, grid: QuadratureGrid, fine: QuadratureGrid, significance: float
) -> CoverageMap:
    """The Phase II density on ``fine``: the estimate's lower confidence bound, clipped at 0.

    Parameters
    ----------
    estimator : FieldEstimator
        Posterior on ``grid``.
    grid : QuadratureGrid
        The estimation grid (for the variance).
    fine : QuadratureGrid
        Where the density is evaluated.
    significance : float
        z >= 0, standard deviations subtracted from the mean.
    """
    mean = estimator.predict_mean(fine.points)
    if significance > 0.0:
        sd = np.sqrt(estimator.variance_)[nearest(fine.points, grid.points)[0]]
        mean = mean - significance * sd
    return CoverageMap(fine, np.maximum(mean, 0.0))


def global_start(
    cmap: CoverageMap,
    domain: Domain,
    positions: NDArray[np.float64],
    starts: int,
    tol: float,
    rng: np.random.Generator,
    initial: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], float]:
    """Best multi-start Lloyd configuration of the density, matched to ``positions`` (N, 2).

    ``initial`` (S, N, 2) are starts tried first (e.g. the current configuration), so the
    result is never worse on the density than continuing from them.

    Returns
    -------
    sites : array of shape (N, 2)
        Row i is where vehicle i goes (least summed squared distance, so straight paths at
        equal speed do not cross).
    cost : float
        Its coverage cost on the density.
    """
    best = best_coverage(
        cmap.grid,
        cmap.density,
        positions.shape[0],
        rng,
        starts=starts,
        tol=tol / domain.diameter,
        initial=initial,
    )
    return pull_inside(domain, best.sites[match_sites(positions, best.sites)]), best.cost


def settle(
    cmap: CoverageMap, domain: Domain, goals: NDArray[np.float64], tol: float
) -> tuple[NDArray[np.float64], float]:
    """Lloyd on the density from ``goals`` (N, 2) to its fixed point (moves below ``tol``).

    Returns
    -------
    sites : array of shape (N, 2)
        The centroidal configuration reached, in the order of ``goals``.
    cost : float
        Its coverage cost on the density.
    """
    result = lloyd(cmap.grid, cmap.density, goals, tol=tol / domain.diameter, max_iter=200)
    return pull_inside(domain, result.sites.copy()), result.cost
