"""Lloyd's centering-and-partitioning iteration (eq. Lloyd) and a multi-start search for the best coverage."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ecfleet.checks import check_int, check_points, check_positive
from ecfleet.coverage.geodesic import GeodesicMetric
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.coverage.sampling import sample_uniform
from ecfleet.coverage.voronoi import check_density, nearest, weighted_centroids
from ecfleet.errors import ParameterError

# Above this many grid points, best_coverage runs its starts on a lattice-binned copy of the
# problem and polishes only the best few on the full grid.
COARSE_ABOVE = 12_000
_COARSE_TARGET = 3_000
_POLISHED = 3
# Below this many point-site pairs, relabelling every point at every Lloyd step is faster than
# finding the points that may change (400 points and 8 sites: 0.11 ms against 0.16 ms a step;
# even at about 50,000 pairs; 25,600 points and 16 sites: 8.5 ms against 6.7 ms).
_RELABEL_ALL_BELOW = 50_000


@dataclass(frozen=True, eq=False)
class LloydResult:
    """Outcome of Lloyd's iteration.

    Attributes
    ----------
    sites : array of shape (N, 2)
        Final sites x(k).
    cost : float
        ``H(sites; mu)`` (see :func:`ecfleet.coverage.cost.coverage_cost`).
    iterations : int
        Number of updates ``x <- c(V(x))`` applied.
    converged : bool
        Whether the last update moved every site by less than ``tol`` x domain diameter.
    costs : array of shape (iterations + 1,)
        ``H`` of the initial sites and after each update; non-increasing.
    """

    sites: NDArray[np.float64]
    cost: float
    iterations: int
    converged: bool
    costs: NDArray[np.float64]


def lloyd(
    grid: QuadratureGrid,
    density: ArrayLike,
    sites: ArrayLike,
    tol: float = 1e-7,
    max_iter: int = 1000,
) -> LloydResult:
    """Run Lloyd's iteration ``x(k+1) = c(V(x(k)))`` (eq. Lloyd) on a quadrature grid.

    On a non-convex domain the partition and the cost are geodesic (the grid's
    :attr:`~ecfleet.coverage.grid.QuadratureGrid.metric`) and each site moves within its
    own cell (:meth:`~ecfleet.coverage.geodesic.GeodesicMetric.centroids`), so the cost
    still never increases.

    Parameters
    ----------
    grid : QuadratureGrid
    density : array_like of shape (G,)
        ``mu`` at the grid points, >= 0.
    sites : array_like of shape (N, 2)
        Initial sites x(0).
    tol : float
        Stop once no site moves by ``tol`` x the domain's diameter or more (> 0).
    max_iter : int
        Largest number of updates (>= 0).

    Returns
    -------
    LloydResult
    """
    owner = "lloyd"
    mu = check_density(grid, density, owner)
    x = check_points(sites, "sites", owner)
    tol = check_positive(tol, "tol", owner)
    max_iter = check_int(max_iter, "max_iter", owner, minimum=0)
    mass = grid.weights * mu
    return iterate(grid.points, mass, x, tol * diameter(grid), max_iter, metric=grid.metric)


# Over 60 lines: most of it is the docstring; the body is one multi-start loop that must draw its
# starts in a fixed order to stay reproducible whatever the number of workers.
def best_coverage(
    grid: QuadratureGrid,
    density: ArrayLike,
    n_sites: int,
    rng: np.random.Generator,
    starts: int = 24,
    tol: float = 1e-7,
    max_iter: int = 1000,
    *,
    initial: ArrayLike | None = None,
    map_fn: MapFn | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> LloydResult:
    """Multi-start Lloyd: the lowest-cost centroidal configuration found from ``starts`` seeds.

    The seeds are the ``initial`` configurations (if any), then ``ceil(starts / 2)``
    density-weighted k-means++ draws (each new site picked with probability proportional to
    ``mu`` x squared distance to the sites so far), then uniform samples of the domain, up to
    ``starts`` in all. On grids of more than :data:`COARSE_ABOVE` points every start first
    runs on the grid binned into blocks of lattice cells (each block a point mass at its
    mu-centroid), and the best few distinct results are then iterated to convergence on the
    full grid. On a non-convex domain every run is geodesic (see :func:`lloyd`), the
    k-means++ draws weigh by squared geodesic distance, and the binned grid keeps every
    block (massless ones too: paths run through them) at its point nearest the block's mean.

    Parameters
    ----------
    grid : QuadratureGrid
    density : array_like of shape (G,)
        ``mu`` at the grid points, >= 0.
    n_sites : int
        Number of sites N (>= 1).
    rng : numpy.random.Generator
        Source of the seeds.
    starts : int
        Number of seeds (>= 1), ``initial`` included.
    tol, max_iter
        As in :func:`lloyd`, for every run.
    initial : array_like of shape (S, N, 2), optional
        Configurations to start from before the drawn seeds (S <= ``starts``).
    map_fn : callable, optional
        ``map_fn(function, iterable)`` with the semantics of the builtin :func:`map` (results in
        input order), e.g. ``concurrent.futures.Executor.map`` to run the starts in parallel;
        default :func:`map`. The function it gets is picklable.
    progress : callable, optional
        ``progress(done, total)`` after each Lloyd run (starts, then full-grid polishes).

    Returns
    -------
    LloydResult
        The full-grid run with the lowest final cost (the first of equal costs, in seed
        order); its ``costs`` start at its seed.
    """
    owner = "best_coverage"
    mu = check_density(grid, density, owner)
    n_sites = check_int(n_sites, "n_sites", owner)
    if not isinstance(rng, np.random.Generator):
        raise ParameterError("rng", owner, "a numpy.random.Generator", rng)
    starts = check_int(starts, "starts", owner)
    tol = check_positive(tol, "tol", owner)
    max_iter = check_int(max_iter, "max_iter", owner, minimum=0)
    given = _check_initial(initial, n_sites, starts, owner)

    mass = grid.weights * mu
    step_tol = tol * diameter(grid)
    metric = explore = grid.metric
    polished = len(grid) > COARSE_ABOVE
    if metric is None:
        points, coarse_mass = binned(grid, mass) if polished else (grid.points, mass)
    else:
        explore, coarse_mass = metric.binned(mass, _COARSE_TARGET) if polished else (metric, mass)
        points = explore.points
    seeds = given + _seeds(grid, points, coarse_mass, n_sites, starts - len(given), rng, explore)
    total = len(seeds) + (min(_POLISHED, len(seeds)) if polished else 0)
    run_all = map_fn if map_fn is not None else map

    def tracked(jobs: list[_Job], done_before: int) -> list[LloydResult]:
        out = []
        for result in run_all(_run_job, jobs):
            out.append(result)
            if progress is not None:
                progress(done_before + len(out), total)
        return out

    runs = tracked([_Job(points, coarse_mass, s, step_tol, max_iter, explore) for s in seeds], 0)
    if polished:
        best = distinct_best(runs, _POLISHED)
        total = len(seeds) + len(best)  # fewer polishes when starts share a minimum
        runs = tracked(
            [_Job(grid.points, mass, r.sites, step_tol, max_iter, metric) for r in best],
            len(seeds),
        )
    return min(runs, key=lambda r: r.cost)


MapFn = Callable[[Callable[[Any], LloydResult], Iterable[Any]], Iterator[LloydResult]]


@dataclass(frozen=True, eq=False)
class _Job:
    """One Lloyd run of :func:`best_coverage` (picklable, for process pools)."""

    points: NDArray[np.float64]
    mass: NDArray[np.float64]
    sites: NDArray[np.float64]
    step_tol: float
    max_iter: int
    metric: GeodesicMetric | None = None


def _run_job(job: _Job) -> LloydResult:
    return iterate(job.points, job.mass, job.sites, job.step_tol, job.max_iter, metric=job.metric)


def _check_initial(
    initial: ArrayLike | None, n_sites: int, starts: int, owner: str
) -> list[NDArray[np.float64]]:
    """``initial`` as a list of (N, 2) configurations, at most ``starts`` of them."""
    if initial is None:
        return []
    arr = np.asarray(initial, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (n_sites, 2) or arr.shape[0] > starts:
        raise ParameterError(
            "initial",
            owner,
            f"an array of shape (S, {n_sites}, 2) with S <= starts ({starts})",
            f"shape {arr.shape}",
        )
    if not np.all(np.isfinite(arr)):
        raise ParameterError("initial", owner, "finite coordinates", "non-finite values")
    return [a.copy() for a in arr]


def iterate(
    points: NDArray[np.float64],
    mass: NDArray[np.float64],
    x: NDArray[np.float64],
    step_tol: float,
    max_iter: int,
    *,
    metric: GeodesicMetric | None = None,
) -> LloydResult:
    """Lloyd on weighted points ``(points, mass)`` from sites ``x``, without validation.

    With ``metric`` (whose points are ``points``) the partition, the cost and the centroids
    are geodesic (:meth:`~ecfleet.coverage.geodesic.GeodesicMetric.centroids`).

    Parameters
    ----------
    points : array of shape (G, 2)
    mass : array of shape (G,)
        Quadrature weight times density, >= 0.
    x : array of shape (N, 2)
        Initial sites.
    step_tol : float
        Stop once no site moves by this much (in the units of the points).
    max_iter : int
        Largest number of updates.
    metric : GeodesicMetric, optional
        The in-area distance on ``points``; None: Euclidean.

    Returns
    -------
    LloydResult
    """
    if metric is None:
        labels, d2 = nearest(points, x)
    else:
        labels, d2 = metric.nearest(x)
    costs = [float(mass @ d2)]
    converged = False
    few_pairs = points.shape[0] * x.shape[0] < _RELABEL_ALL_BELOW
    for _ in range(max_iter):
        if metric is None:
            c = weighted_centroids(points, mass, labels, x)  # eq. Lloyd: x(k+1) = c(V(x(k)))
        else:
            c = metric.centroids(mass, labels, x, d2)  # in-cell centroids: H never increases
        shift = ((c - x) ** 2).sum(axis=1)
        move = float(np.sqrt(shift.max()))
        x = c
        if metric is not None:
            new_labels, d2 = metric.nearest(x)
        elif few_pairs:
            new_labels, d2 = nearest(points, x)
        else:
            new_labels, d2 = _relabel(points, x, labels, d2, np.flatnonzero(shift > 0.0))
        costs.append(float(mass @ d2))
        # Unchanged labels make x a fixed point: the next centroids would be x itself.
        if move < step_tol or np.array_equal(new_labels, labels):
            converged = True
            break
        labels = new_labels
    return LloydResult(
        sites=x,
        cost=costs[-1],
        iterations=len(costs) - 1,
        converged=converged,
        costs=np.array(costs),
    )


def _relabel(
    points: NDArray[np.float64],
    x: NDArray[np.float64],
    labels: NDArray[np.intp],
    d2: NDArray[np.float64],
    moved: NDArray[np.intp],
) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """:func:`~ecfleet.coverage.voronoi.nearest` after only the sites ``moved`` changed.

    A site whose cell kept its points keeps its centroid exactly (the same sums in the same
    order), so late in Lloyd's iteration few sites move. A point of a moved site's cell is
    labelled afresh; any other point keeps its site unless a moved site is now nearer (or
    as near with a lower index). Labels and distances equal :func:`nearest`'s bit for bit.
    :func:`iterate` relabels every point instead on small problems, where that is faster.
    """
    if moved.size == x.shape[0]:
        return nearest(points, x)
    stale = np.zeros(x.shape[0], dtype=bool)
    stale[moved] = True
    in_moved_cell = stale[labels]
    own, rest = np.flatnonzero(in_moved_cell), np.flatnonzero(~in_moved_cell)
    labels, d2 = labels.copy(), d2.copy()
    if own.size:
        labels[own], d2[own] = nearest(points[own], x)
    if rest.size and moved.size:
        near, dist = nearest(points[rest], x[moved])
        near = moved[near]
        better = (dist < d2[rest]) | ((dist == d2[rest]) & (near < labels[rest]))
        labels[rest[better]], d2[rest[better]] = near[better], dist[better]
    return labels, d2


def diameter(grid: QuadratureGrid) -> float:
    """The grid's domain's diameter, else its points' bounding-box diagonal (1 if none)."""
    if grid.domain is not None:
        return grid.domain.diameter
    span = np.ptp(grid.points, axis=0) if len(grid) else np.zeros(2)
    return float(np.hypot(span[0], span[1])) or 1.0


def binned(
    grid: QuadratureGrid, mass: NDArray[np.float64], target: int = _COARSE_TARGET
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The grid binned into blocks of ``f x f`` lattice cells: block mu-centroids and masses.

    ``f >= 2`` is the least block side that leaves at most about ``target`` blocks; blocks
    without mass are dropped. Returns points (B, 2) and masses (B,).
    """
    f = max(2, math.ceil(math.sqrt(len(grid) / target)))
    block = grid.index // f
    key = block[:, 0] * (grid.shape[1] // f + 1) + block[:, 1]
    m = np.bincount(key, weights=mass).astype(np.float64)
    first = np.bincount(key, weights=mass * grid.points[:, 0])
    second = np.bincount(key, weights=mass * grid.points[:, 1])
    full = m > 0.0
    return np.column_stack([first[full] / m[full], second[full] / m[full]]), m[full]


def _seeds(
    grid: QuadratureGrid,
    points: NDArray[np.float64],
    mass: NDArray[np.float64],
    n_sites: int,
    starts: int,
    rng: np.random.Generator,
    metric: GeodesicMetric | None = None,
) -> list[NDArray[np.float64]]:
    """``ceil(starts / 2)`` k-means++ seeds on (points, mass), the rest uniform on the domain."""
    kpp = (starts + 1) // 2
    seeds = [kmeans_pp(points, mass, n_sites, rng, metric=metric) for _ in range(kpp)]
    for _ in range(starts - kpp):
        if grid.domain is not None:
            seeds.append(sample_uniform(grid.domain, n_sites, rng))
        else:
            pick = rng.choice(len(grid), size=n_sites, p=grid.weights / grid.weights.sum())
            seeds.append(grid.points[pick].copy())
    return seeds


def kmeans_pp(
    points: NDArray[np.float64],
    mass: NDArray[np.float64],
    n_sites: int,
    rng: np.random.Generator,
    kept: NDArray[np.float64] | None = None,
    *,
    metric: GeodesicMetric | None = None,
) -> NDArray[np.float64]:
    """k-means++ seeding weighted by mass: P(next = q) proportional to mass(q) d(q, sites)^2.

    ``d`` is Euclidean, or geodesic with ``metric`` (whose points are ``points``); the seeds
    are points, so they lie in the area.

    Parameters
    ----------
    points : array of shape (G, 2)
    mass : array of shape (G,)
    n_sites : int
        Sites in the result.
    rng : numpy.random.Generator
    kept : array of shape (K, 2), optional
        Sites already placed (K < ``n_sites``): the draws continue from them, and they come
        first in the result. Without them the first site is drawn with P proportional to mass.
    metric : GeodesicMetric, optional
        The in-area distance on ``points``; None: Euclidean.

    Returns
    -------
    sites : array of shape (N, 2)
    """
    weight = mass if mass.sum() > 0.0 else np.ones_like(mass)
    if kept is None:
        kept = points[[int(rng.choice(points.shape[0], p=weight / weight.sum()))]]
    d2 = nearest(points, kept)[1] if metric is None else metric.nearest(kept)[1]
    chosen: list[int] = []
    for _ in range(kept.shape[0], n_sites):  # one draw per site
        p = weight * d2
        total = p.sum()
        nxt = (
            int(rng.choice(points.shape[0], p=p / total))
            if total > 0.0
            else int(rng.integers(points.shape[0]))
        )
        chosen.append(nxt)
        if metric is None:
            d2 = np.minimum(d2, ((points - points[nxt]) ** 2).sum(axis=1))
        else:
            d2 = np.minimum(d2, metric.distances(points[nxt]) ** 2)
    return np.concatenate([kept, points[chosen]])


def distinct_best(runs: list[LloydResult], count: int) -> list[LloydResult]:
    """The ``count`` lowest-cost runs, at most one per local minimum (costs equal to 1e-9 relative)."""
    out: list[LloydResult] = []
    for run in sorted(runs, key=lambda r: r.cost):
        if all(abs(run.cost - kept.cost) > 1e-9 * max(kept.cost, 1e-300) for kept in out):
            out.append(run)
        if len(out) == count:
            break
    return out
