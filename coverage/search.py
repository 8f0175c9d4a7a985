"""The best basin of the coverage cost: Lloyd chains refined by swap moves, with a stopping rule."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from ecfleet.checks import check_int, check_positive
from ecfleet.coverage.geodesic import GeodesicMetric
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.coverage.lloyd import (
    LloydResult,
    MapFn,
    binned,
    diameter,
    distinct_best,
    iterate,
    kmeans_pp,
)
from ecfleet.coverage.voronoi import check_density
from ecfleet.errors import ParameterError

# A chain's swap move must lower the cost by this fraction to count as progress: smaller gains
# are one basin's discrete minima (grid points trading cells), not a better basin.
_PROGRESS = 1e-5


@dataclass(frozen=True, eq=False)
class BasinSearch:
    """Outcome of :func:`search_basins`.

    Attributes
    ----------
    result : LloydResult
        The best configuration, iterated to convergence on the full grid.
    chains : int
        Chains run (each a seed, Lloyd, then swap moves until ``patience`` fail in a row).
    hits : int
        Chains that ended within ``agree`` (relative) of the best chain, on the
        exploration grid.
    quiet : int
        Chains run after the last one that lowered the best cost by more than ``agree``.
    confirmed : bool
        Whether ``quiet`` reached ``confirm``: further chains had stopped improving. False
        when the search stopped at ``max_chains`` first.
    costs : array of shape (chains,)
        Each chain's final cost on the exploration grid, in chain order.
    explore_points : int
        Points of the exploration grid.
    """

    result: LloydResult
    chains: int
    hits: int
    quiet: int
    confirmed: bool
    costs: NDArray[np.float64]
    explore_points: int


@dataclass(frozen=True, eq=False)
class _Chain:
    """One chain of :func:`search_basins` (picklable, for process pools)."""

    points: NDArray[np.float64]
    mass: NDArray[np.float64]
    n_sites: int
    rng: np.random.Generator
    patience: int
    candidates: int
    step_tol: float
    incumbent: NDArray[np.float64] | None  # the best sites so far
    kicked: bool  # start from a kick of the incumbent instead of a k-means++ seed
    metric: GeodesicMetric | None = None  # the in-area distance on ``points`` (non-convex)


# Over 60 lines: most of it is the docstring; the body is one loop of rounds of chains that must
# run in a fixed order, whatever the number of workers, to stay reproducible.
def search_basins(
    grid: QuadratureGrid,
    density: ArrayLike,
    n_sites: int,
    rng: np.random.Generator,
    *,
    min_chains: int = 4,
    max_chains: int = 16,
    confirm: int = 3,
    patience: int = 10,
    candidates: int = 8,
    agree: float = 1e-4,
    explore_points: int = 10_000,
    polished: int = 4,
    refine: int = 5,
    tol: float = 1e-7,
    map_fn: MapFn | None = None,
    progress: Callable[[int, int, int], None] | None = None,
) -> BasinSearch:
    """The lowest coverage cost found by chains of Lloyd's iteration and swap moves.

    Each chain starts from a density-weighted k-means++ seed, runs Lloyd (eq. Lloyd) to a
    centroidal configuration and then tries swap moves: a candidate site drawn with
    probability proportional to ``mu`` x squared distance to the nearest site (where the
    cost is), put in place of the site whose removal costs least (the best of ``candidates``
    draws, judged on the cost before Lloyd), then Lloyd again; a move is kept if it lowers
    the cost, and the chain ends after ``patience`` moves in a row that do not (the
    Lloyd-swap local search of Kanungo et al. 2004). Chains run in rounds of ``min_chains``
    on an exploration grid of about ``explore_points`` points (the full grid binned into
    blocks of lattice cells); after the first round every other chain starts instead from
    the best configuration so far with max(2, N / 8) of its sites drawn again (iterated
    local search). The search stops once ``confirm`` chains in a row have not lowered the
    best cost by more than ``agree`` (further chains stopped improving), or after
    ``max_chains``. The ``polished`` best distinct chain results are then iterated to
    convergence on the full grid, and swap moves continue from the lowest there until
    ``refine`` fail in a row. On a non-convex domain every distance is geodesic (the grid's
    :attr:`~ecfleet.coverage.grid.QuadratureGrid.metric`; see
    :func:`~ecfleet.coverage.lloyd.best_coverage` for the binned grid).

    Parameters
    ----------
    grid : QuadratureGrid
    density : array_like of shape (G,)
        ``mu`` at the grid points, >= 0.
    n_sites : int
        Number of sites N (>= 1).
    rng : numpy.random.Generator
        Source of every chain's randomness (one child generator per chain, spawned in order).
    min_chains, max_chains : int
        Chains per round and the fewest in all (>= 1), and the most (>= ``min_chains``).
    confirm : int
        Chains in a row without improvement that stop the search (>= 1).
    patience : int
        Failed swap moves in a row that end a chain (>= 0; 0 is plain multi-start Lloyd).
    candidates : int
        Candidate sites drawn per swap move (>= 1).
    agree : float
        Relative cost decrease that counts as an improvement, and within which a chain
        counts as a hit of the best (> 0).
    explore_points : int
        Target size of the exploration grid (>= 1); the full grid if it is not larger.
    polished : int
        Distinct best chains iterated on the full grid (>= 1).
    refine : int
        Failed swap moves in a row that end the final descent on the full grid from the
        best polished chain (>= 0).
    tol : float
        Lloyd's stopping tolerance on the full grid, x the domain's diameter (> 0); the
        chains use ``100 tol``.
    map_fn : callable, optional
        ``map_fn(function, iterable)`` with the semantics of the builtin :func:`map`, e.g.
        ``concurrent.futures.Executor.map`` to run a round's chains in parallel.
    progress : callable, optional
        ``progress(chains_done, max_chains, quiet)`` after each chain, ``quiet`` the chains
        since the last improvement.

    Returns
    -------
    BasinSearch
    """
    owner = "search_basins"
    mu = check_density(grid, density, owner)
    n_sites = check_int(n_sites, "n_sites", owner)
    if not isinstance(rng, np.random.Generator):
        raise ParameterError("rng", owner, "a numpy.random.Generator", rng)
    min_chains = check_int(min_chains, "min_chains", owner)
    max_chains = check_int(max_chains, "max_chains", owner, minimum=min_chains)
    confirm = check_int(confirm, "confirm", owner)
    patience = check_int(patience, "patience", owner, minimum=0)
    candidates = check_int(candidates, "candidates", owner)
    agree = check_positive(agree, "agree", owner)
    explore_points = check_int(explore_points, "explore_points", owner)
    polished = check_int(polished, "polished", owner)
    refine = check_int(refine, "refine", owner, minimum=0)
    tol = check_positive(tol, "tol", owner)

    mass = grid.weights * mu
    span = diameter(grid)
    coarse = len(grid) > explore_points and mass.sum() > 0.0  # binning drops massless blocks
    metric = explore = grid.metric
    if metric is None:
        points, weights = binned(grid, mass, explore_points) if coarse else (grid.points, mass)
    else:
        explore, weights = metric.binned(mass, explore_points) if coarse else (metric, mass)
        points = explore.points
    run_all = map_fn if map_fn is not None else map
    step_tol = 100 * tol * span
    ends: list[LloydResult] = []
    record = 0  # index of the chain that last lowered the best cost by more than ``agree``
    while len(ends) < max_chains and (len(ends) < min_chains or len(ends) - 1 - record < confirm):
        size = min(min_chains, max_chains - len(ends))
        incumbent = min(ends, key=lambda r: r.cost).sites if ends else None
        jobs = [  # after the first round, every other chain starts from a kick of the best
            _Chain(
                points,
                weights,
                n_sites,
                child,
                patience,
                candidates,
                step_tol,
                incumbent,
                i % 2 == 1,
                explore,
            )
            for i, child in enumerate(rng.spawn(size))
        ]
        for end in run_all(_run_chain, jobs):
            if ends and end.cost < min(r.cost for r in ends) * (1 - agree):
                record = len(ends)
            ends.append(end)
            if progress is not None:
                progress(len(ends), max_chains, len(ends) - 1 - record)
    best_cost = min(r.cost for r in ends)
    hits = sum(r.cost <= best_cost * (1 + agree) for r in ends)
    quiet = len(ends) - 1 - record
    # The exploration grid ranks basins closer than ~1e-4 apart unreliably: polish several,
    # then let swap moves on the full grid settle the best one's neighbourhood.
    finals = [
        iterate(grid.points, mass, r.sites, tol * span, 1000, metric=metric)
        for r in distinct_best(ends, polished)
    ]
    best = min(finals, key=lambda r: r.cost)
    (child,) = rng.spawn(1)
    best = _descend(grid.points, mass, best, refine, candidates, tol * span, child, metric)
    return BasinSearch(
        result=best,
        chains=len(ends),
        hits=hits,
        quiet=quiet,
        confirmed=quiet >= confirm,
        costs=np.array([r.cost for r in ends]),
        explore_points=points.shape[0],
    )


def _run_chain(chain: _Chain) -> LloydResult:
    """Seed (or kick), Lloyd, then swap moves until ``patience`` fail in a row."""
    p, m, rng, metric = chain.points, chain.mass, chain.rng, chain.metric
    if chain.kicked and chain.incumbent is not None:
        seed = _kick(p, m, chain.incumbent, max(2, chain.n_sites // 8), rng, metric)
    else:
        seed = kmeans_pp(p, m, chain.n_sites, rng, metric=metric)
    start = iterate(p, m, seed, chain.step_tol, 1000, metric=metric)
    return _descend(p, m, start, chain.patience, chain.candidates, chain.step_tol, rng, metric)


def _kick(
    points: NDArray[np.float64],
    mass: NDArray[np.float64],
    sites: NDArray[np.float64],
    count: int,
    rng: np.random.Generator,
    metric: GeodesicMetric | None = None,
) -> NDArray[np.float64]:
    """``sites`` (N, 2) with ``count`` of them, chosen at random, drawn again by k-means++.

    The perturbation of iterated local search: the other sites stay (first, in order).
    """
    n = sites.shape[0]
    kept = sites[np.sort(rng.choice(n, size=n - min(count, n - 1), replace=False))]
    return kmeans_pp(points, mass, n, rng, kept, metric=metric)


def _descend(
    points: NDArray[np.float64],
    mass: NDArray[np.float64],
    best: LloydResult,
    patience: int,
    candidates: int,
    step_tol: float,
    rng: np.random.Generator,
    metric: GeodesicMetric | None = None,
) -> LloydResult:
    """Swap moves from the centroidal ``best``, each followed by Lloyd, kept when they lower H."""
    failed = 0
    while failed < patience and best.sites.shape[0] > 1:
        swapped = _swap(points, mass, best.sites, candidates, rng, metric)
        trial = iterate(points, mass, swapped, step_tol, 1000, metric=metric)
        if trial.cost < best.cost * (1.0 - _PROGRESS):
            best, failed = trial, 0
        else:
            failed += 1
    return best


def _swap(
    points: NDArray[np.float64],
    mass: NDArray[np.float64],
    sites: NDArray[np.float64],
    candidates: int,
    rng: np.random.Generator,
    metric: GeodesicMetric | None = None,
) -> NDArray[np.float64]:
    """``sites`` (N, 2) with one site replaced by a candidate drawn where the cost is.

    For a candidate c and each site j, the cost with j removed and c added is
    ``sum_g m_g min(d_g', |q_g - c|^2)``, where ``d_g'`` is the squared distance to the
    nearest site, or to the second nearest for the points of j's cell: one pass over the
    points prices every removal at once. The site of c's own cell is never the one removed:
    that swap only moves a site within its cell, which Lloyd undoes. With ``metric`` the
    distances are geodesic.
    """
    if metric is None:
        dist, near = (np.asarray(a) for a in cKDTree(sites).query(points, k=2))
        label, d1, d2 = near[:, 0], dist[:, 0] ** 2, dist[:, 1] ** 2
    else:
        label, d1, d2 = metric.two_nearest(sites)
    weight = mass * d1
    total = weight.sum()
    if not total > 0.0:  # no cost left anywhere: nothing to gain
        return sites.copy()
    draws = rng.choice(points.shape[0], size=candidates, p=weight / total)
    best_cost, best_site, best_point = np.inf, 0, draws[0]
    for g in draws:  # a handful of candidates, each priced against every removal at once
        if metric is None:
            dc = ((points - points[g]) ** 2).sum(axis=1)
        else:
            dc = metric.distances(points[g]) ** 2
        kept = np.minimum(d1, dc)
        extra = np.bincount(label, weights=mass * (np.minimum(d2, dc) - kept), minlength=len(sites))
        extra[label[g]] = np.inf  # replacing the candidate's own site only moves it
        j = int(np.argmin(extra))
        cost = float(mass @ kept) + float(extra[j])
        if cost < best_cost:
            best_cost, best_site, best_point = cost, j, g
    out = sites.copy()
    out[best_site] = points[best_point]
    return out
