"""Phase II on the estimate: the coverage density, the global start and Lloyd on a fine quadrature.

Phase II is Lloyd's algorithm with mu set to the estimate (paper, eq. phaseII). Three choices
make it robust on fields unlike the paper's:

* **Density.** The coverage cost weighs mass by its squared distance to the nearest vehicle,
  so a little spurious mass far from the fleet moves vehicles a long way: the estimate of an
  empty region is noise of about a standard deviation, and clipped at 0 (or even left signed,
  the Bayes decision for a linear cost, whose optimiser then chases the noise) it pulls a
  plume's fleet apart. Weak real bumps, on the other hand, must keep their weight. So the
  density is the estimate where it is *significant as a region*, and 0 elsewhere: a
  connected region counts if its mass above the level that selected it exceeds
  ``significance`` standard deviations of that mass (the posterior covariance of the
  region's integral, exact for the exact estimator). Regions above two posterior standard
  deviations that pass anchor their flank (the points above one sd within one kernel length
  scale); the rest above one sd is tested as regions of its own. Measuring above the
  selecting level removes the selection's bias: a noise blob holds more than one sd
  everywhere by construction, and over a wide domain of dozens of blobs some would pass a
  test of their whole mass, but what they hold beyond the level is small. Testing the rest
  apart from the anchors keeps out a shelf of noise that touches a plume at the one-sd
  level (one run: a vehicle held 37 m from a plume, 1.23 H*). A weak bump is hundreds of
  square metres of consistent excess and highly significant; its values are kept whole (no
  shrinking).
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
from scipy import ndimage

from ecfleet.coverage.assignment import match_sites
from ecfleet.coverage.domain import Domain
from ecfleet.coverage.grid import QuadratureGrid, pull_inside
from ecfleet.coverage.lloyd import best_coverage, lloyd
from ecfleet.coverage.voronoi import nearest
from ecfleet.estimation.base import FieldEstimator

__all__ = [
    "ANCHOR_LEVEL",
    "FINE_FACTOR",
    "REPLACE_GAIN",
    "CoverageMap",
    "coverage_map",
    "global_start",
    "settle",
]

# Fine quadrature cells per estimation-grid cell side.
FINE_FACTOR = 2
# Posterior standard deviations above which a significant region anchors its flank.
ANCHOR_LEVEL = 2.0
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
    """The Phase II density on ``fine``: the estimate on its significant regions (see the module).

    Parameters
    ----------
    estimator : FieldEstimator
        Posterior on ``grid``.
    grid : QuadratureGrid
        The estimation grid (for the variance).
    fine : QuadratureGrid
        Where the density is evaluated (a lattice: regions are its 8-connected components).
    significance : float
        z >= 0: a region counts when its mass above one sd exceeds z standard deviations of
        its mass; 0 keeps the estimate clipped at 0 everywhere.
    """
    mean = estimator.predict_mean(fine.points)
    if significance <= 0.0:
        return CoverageMap(fine, np.maximum(mean, 0.0))
    coarse = nearest(fine.points, grid.points)[0]
    sd = np.sqrt(estimator.variance_)[coarse]
    return CoverageMap(
        fine, significant_regions(estimator, grid, fine, coarse, mean, sd, significance)
    )


def significant_regions(
    estimator: FieldEstimator,
    grid: QuadratureGrid,
    fine: QuadratureGrid,
    coarse: NDArray[np.intp],
    mean: NDArray[np.float64],
    sd: NDArray[np.float64],
    significance: float,
) -> NDArray[np.float64]:
    """``mean`` (F,) where the estimate is significant (see the module and below), 0 elsewhere.

    ``coarse`` (F,) maps each fine point to its estimation-grid point. The estimate counts
    on two kinds of connected regions, each tested by :func:`significant_components`:

    * **Anchors**: regions above :data:`ANCHOR_LEVEL` sd whose mass above that level is
      significant, and the points above one sd within one kernel length scale of them (a
      bump's flank, correlated with its core).
    * **The rest** above one sd, as connected regions of their own, when their mass above
      one sd is significant (a weak bump that never reaches the anchor level, a broad weak
      background).

    Testing the rest on its own is what keeps a shelf of noise out: the estimate of an
    empty area a few tenths of a standard deviation high, joined to a plume by a thin
    saddle at the one-sd level, would pass as part of the plume's region and hold a vehicle
    tens of metres away; on its own it is insignificant.
    """
    out = np.zeros_like(mean)
    above = mean > sd
    posterior = FinePosterior(estimator, grid, fine, coarse, mean, sd)
    anchors = significant_components(
        posterior, ANCHOR_LEVEL, significance, mean > ANCHOR_LEVEL * sd
    )
    if anchors.any():
        lattice = np.ones(fine.shape, dtype=bool)
        lattice[fine.index[anchors, 0], fine.index[anchors, 1]] = False
        distance = ndimage.distance_transform_edt(lattice)[fine.index[:, 0], fine.index[:, 1]]
        ell = np.sqrt(estimator.kernel.width / 2.0)
        near = above & (distance * fine.step <= ell)
    else:
        near = anchors
    rest = significant_components(posterior, 1.0, significance, above & ~near)
    take = near | rest
    out[take] = mean[take]
    return out


@dataclass(frozen=True, eq=False)
class FinePosterior:
    """The posterior as the significance tests read it: on the fine points, with its estimator.

    Attributes
    ----------
    estimator : FieldEstimator
        For the covariance of integrals (or, without one, the kernel's length scale).
    grid, fine : QuadratureGrid
        The estimation grid and the fine lattice.
    coarse : int array of shape (F,)
        Each fine point's estimation-grid point.
    mean, sd : arrays of shape (F,)
        Posterior mean and standard deviation at the fine points.
    """

    estimator: FieldEstimator
    grid: QuadratureGrid
    fine: QuadratureGrid
    coarse: NDArray[np.intp]
    mean: NDArray[np.float64]
    sd: NDArray[np.float64]


def significant_components(
    posterior: FinePosterior,
    level: float,
    significance: float,
    candidates: NDArray[np.bool_],
) -> NDArray[np.bool_]:
    """The fine points (F,) of the connected ``candidates`` (F,) whose mass above ``level`` sd is significant.

    A component's mass above the level, ``sum w (mean - level sd)``, is compared with
    ``significance`` times the posterior standard deviation of that integral,
    ``sqrt(a^T C a)`` with ``a`` the component's fine weights gathered on the estimation
    grid: the estimator's :meth:`covariance_quadratic` when it has one, else the bound of
    a region correlated over one kernel area (``sum w sd`` times
    ``sqrt(min(1, pi l^2 / area))``). The mass is measured above the level that selected
    the component: a noise blob is selected for exceeding it, so its whole mass is biased
    upward, but what it holds beyond it is not.
    """
    estimator, grid, fine, coarse = (
        posterior.estimator,
        posterior.grid,
        posterior.fine,
        posterior.coarse,
    )
    mean, sd = posterior.mean, posterior.sd
    lattice = np.zeros(fine.shape, dtype=bool)
    lattice[fine.index[:, 0], fine.index[:, 1]] = candidates
    labels, count = ndimage.label(lattice, structure=np.ones((3, 3), dtype=bool))
    region = labels[fine.index[:, 0], fine.index[:, 1]]  # 0: not a candidate
    if count == 0:
        return np.zeros(len(mean), dtype=bool)
    excess = fine.weights * (mean - level * sd)
    mass = np.bincount(region, weights=excess, minlength=count + 1)[1:]
    # a (G, R): each component's fine weights summed onto the estimation grid.
    inside = region > 0
    weights = np.zeros((len(grid), count))
    np.add.at(weights, (coarse[inside], region[inside] - 1), fine.weights[inside])
    quadratic = getattr(estimator, "covariance_quadratic", None)
    try:
        if quadratic is None:
            raise NotImplementedError
        spread = np.sqrt(np.maximum(quadratic(weights), 0.0))
    except NotImplementedError:
        area = np.bincount(region, weights=fine.weights, minlength=count + 1)[1:]
        ell2 = estimator.kernel.width / 2.0
        spread = np.bincount(region, weights=fine.weights * sd, minlength=count + 1)[1:]
        spread = spread * np.sqrt(np.minimum(1.0, np.pi * ell2 / np.maximum(area, 1e-300)))
    keep = np.concatenate([[False], mass > significance * spread])
    return np.asarray(keep[region], dtype=bool)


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
