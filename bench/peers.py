"""The product's peers in the bench: true-field Lloyd, GP-UCB coverage and a lawnmower survey.

Each peer is a pure function ``peer(spec, rng) -> PeerResult`` run in the product's world
(see ``/work/shared/reference/peers.md``): the seed is split as
:func:`~ecfleet.missions.run.simulate.run_simulation` splits it (planner, sensor and start
streams), so a peer starts from the product's start positions
(:func:`~ecfleet.missions.run.simulate.initial_positions`), flies the product's simulated
vehicles under the mission's [sim] limits and separation with the product's reference motion
(:mod:`peer_flight`), reads the true field with the product's sensor, estimates it with the
product's GP (:func:`mission_estimator`, the one seam to swap for a learning estimator) and is
scored like the product: H of the final formation on the true field over the best-known H*
(:func:`~ecfleet.missions.ec.reference.best_known`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np
from numpy.typing import NDArray
from peer_flight import Flight
from survey import SPACING_PER_LENGTH_SCALE, boustrophedon, split_tracks, track_spacing

from ecfleet.coverage.assignment import match_sites
from ecfleet.coverage.domain import Domain
from ecfleet.coverage.grid import QuadratureGrid, pull_inside
from ecfleet.coverage.lloyd import lloyd
from ecfleet.coverage.voronoi import centroids, nearest
from ecfleet.errors import ConfigError
from ecfleet.estimation.base import FieldEstimator
from ecfleet.missions.ec.core import run_streams
from ecfleet.missions.ec.model import MissionModel
from ecfleet.missions.ec.phase2 import coverage_map, fine_grid, global_start
from ecfleet.missions.ec.planner import GLOBAL_SIGNIFICANCE
from ecfleet.missions.ec.reference import Reference, best_known
from ecfleet.missions.files.build import build_model, fleet_motion, motion_limits
from ecfleet.missions.files.config import MissionSpec, truth_field
from ecfleet.missions.run.kinematic_fleet import Readings
from ecfleet.missions.run.simulate import initial_positions, simulated_fleet

__all__ = [
    "BETA_DECAY",
    "BETA_FLOOR",
    "BETA_START",
    "MAP_STARTS",
    "PEERS",
    "SPACING_SWEEP",
    "EstimatorFn",
    "PeerResult",
    "gp_ucb",
    "lawnmower",
    "lawnmower_routes",
    "mission_estimator",
    "peer",
    "true_field_lloyd",
    "ucb_beta",
]

# GP-UCB's exploration weight beta_t = BETA_START * BETA_DECAY**t, 0 once below BETA_FLOOR
# (peers.md's untuned schedule: 61 iterations of UCB, then plain Lloyd on the mean).
BETA_START = 8.0
BETA_DECAY = 0.92
BETA_FLOOR = 0.05

# Multi-start Lloyd runs on the lawnmower's map, 4x the product's global start (48): on the paper
# field, seed 1000, 192 starts gave 1.0016 at N = 16 and 1.0108 at N = 32 where 48 gave 1.0040
# and 1.0126, so the peer is not held back by its search.
MAP_STARTS = 192

# ``estimator(spec, model)``: the GP a peer estimates the field with.
EstimatorFn = Callable[[MissionSpec, MissionModel], FieldEstimator]


@dataclass(frozen=True, eq=False)
class PeerResult:
    """Outcome of one peer run, in the units of :class:`~ecfleet.missions.ec.core.ECSummary`.

    Attributes
    ----------
    method : str
    coverage_cost_ratio : float
        H / H* of the final formation on the true field.
    mission_time_s : float
        Mission seconds from the start to the final formation.
    distance_travelled : float
        Sum over vehicles of the distance flown, m.
    readings : int
        Sensor readings taken.
    iterations : int
        Planning rounds (GP-UCB), Lloyd updates (true-field Lloyd), 1 (the lawnmower's map).
    iterations_to_lloyd : int or None
        GP-UCB: the first iteration of plain Lloyd on the mean (beta_t = 0); None otherwise.
    completed : bool
        Converged within ``planner.max_iterations`` (GP-UCB, true-field Lloyd); flown (lawnmower).
    final_positions : array of shape (N, 2)
    trace_times : array of shape (T,)
        Mission seconds of the recorded formations (every 0.5 s of flight).
    trace_positions : array of shape (T, N, 2)
        The formations.
    log : Readings
        Every reading taken.
    first_still : tuple of (int, float, float) or None
        GP-UCB: the first iteration at which every step was below ``planner.phase2_tolerance``
        whatever beta_t, its mission time (s) and the formation's H / H* then: where a
        controller stopping on still vehicles alone would have ended.
    """

    method: str
    coverage_cost_ratio: float
    mission_time_s: float
    distance_travelled: float
    readings: int
    iterations: int
    iterations_to_lloyd: int | None
    completed: bool
    final_positions: NDArray[np.float64]
    trace_times: NDArray[np.float64]
    trace_positions: NDArray[np.float64]
    log: Readings
    first_still: tuple[int, float, float] | None = None

    def as_dict(self) -> dict[str, Any]:
        """The scalar figures as JSON values (no trace, no readings)."""
        keys = (
            "method",
            "coverage_cost_ratio",
            "mission_time_s",
            "distance_travelled",
            "readings",
            "iterations",
            "iterations_to_lloyd",
            "completed",
            "first_still",
        )
        return {k: getattr(self, k) for k in keys} | {
            "final_positions": self.final_positions.tolist()
        }


def mission_estimator(spec: MissionSpec, model: MissionModel) -> FieldEstimator:
    """The product's GP for ``spec``: its estimator kind, kernel, noise and grid (``build_model``'s)."""
    estimator = model.estimator
    estimator.watch(np.zeros((0, 2)))  # the planner's boundary samples: no peer reads them
    return estimator


def ucb_beta(t: int) -> float:
    """GP-UCB's beta_t at iteration t = 0, 1, ...: ``8 * 0.92**t``, 0 once below 0.05."""
    beta = BETA_START * BETA_DECAY**t
    return beta if beta >= BETA_FLOOR else 0.0


@dataclass
class _World:
    """A peer's run: the product's model, its simulated fleet in flight, its streams, H*."""

    spec: MissionSpec
    model: MissionModel
    flight: Flight
    rng: np.random.Generator  # the planner's stream
    reference: Reference

    @classmethod
    def of(cls, spec: MissionSpec, rng: np.random.Generator) -> _World:
        if spec.truth is None:
            raise ConfigError(spec.source, "truth", "is missing; a peer needs a field to measure")
        model = build_model(spec)
        streams = run_streams(rng)  # as run_simulation: the same starts and sensor stream
        fleet = simulated_fleet(
            spec, initial_positions(spec, model, streams.starts), streams.sensor
        )
        paths = None if model.domain.is_convex else fleet_motion(spec, model.domain).paths
        flight = Flight(fleet, motion_limits(spec), spec.flight.step_timeout, paths)
        reference = best_known(model.domain, truth_field(spec.truth), spec.vehicles.count)
        return cls(spec, model, flight, streams.planner, reference)

    def result(
        self,
        method: str,
        positions: NDArray[np.float64],
        iterations: int,
        completed: bool,
        iterations_to_lloyd: int | None = None,
        first_still: tuple[int, float, float] | None = None,
    ) -> PeerResult:
        fleet = self.flight.fleet
        return PeerResult(
            method=method,
            coverage_cost_ratio=self.ratio(positions),
            mission_time_s=fleet.time,
            distance_travelled=float(fleet.distance.sum()),
            readings=fleet.readings_taken,
            iterations=iterations,
            iterations_to_lloyd=iterations_to_lloyd,
            completed=completed,
            final_positions=np.array(positions, dtype=np.float64),
            trace_times=np.array(self.flight.times),
            trace_positions=np.array(self.flight.formations),
            log=self.flight.readings(),
            first_still=first_still,
        )

    def ratio(self, positions: NDArray[np.float64]) -> float:
        """H / H* of ``positions`` (N, 2) on the true field."""
        return self.reference.cost_of(positions) / self.reference.cost


def true_field_lloyd(spec: MissionSpec, rng: np.random.Generator) -> PeerResult:
    """Lloyd on the true density from the product's start positions: the knowledge bound.

    Lloyd's iteration on the best-known cost's fine grid (the scorer's), from the start
    positions until no site moves by ``planner.phase2_tolerance`` (at most
    ``planner.max_iterations`` updates); the fleet then flies straight to the sites (one leg,
    no readings), for the time and distance it would take. The ratio is the sites' own.
    """
    w = _World.of(spec, rng)
    ref, x0 = w.reference, w.flight.fleet.positions
    tol = spec.planner.phase2_tolerance / w.model.domain.diameter
    result = lloyd(ref.grid, ref.density, x0, tol=tol, max_iter=spec.planner.max_iterations)
    sites = pull_inside(w.model.domain, result.sites.copy())
    w.flight.to_rest(sites, sensing=False)
    return w.result("true-lloyd", sites, result.iterations, result.converged)


def gp_ucb(
    spec: MissionSpec, rng: np.random.Generator, *, estimator: EstimatorFn = mission_estimator
) -> PeerResult:
    """GP-UCB coverage (after Benevento et al., ICRA 2020): Lloyd steps toward optimistic centroids.

    Synchronous iterations t = 0, 1, ...: the GP posterior on every reading so far; each
    vehicle one Lloyd step toward the centroid of its Voronoi cell under
    ``max(m, 0) + beta_t s`` (:func:`ucb_beta`; ``s`` the posterior standard deviation),
    plain Lloyd on ``max(m, 0)`` once beta_t is 0, the step capped at ``planner.step_mean
    + 3 planner.step_std`` (the product's cap); the fleet flies the steps to rest, reading
    all along. Centroids are on the product's Phase II quadrature (twice finer than the
    estimation grid, the mean evaluated there, the variance of the nearest grid point). Ends
    when, with beta_t = 0, every vehicle's step is below ``planner.phase2_tolerance``, or after
    ``planner.max_iterations`` iterations.
    """
    w = _World.of(spec, rng)
    gp = estimator(spec, w.model)
    fine = fine_grid(w.model.domain, w.model.grid)
    on_grid = nearest(fine.points, w.model.grid.points)[0]
    p = spec.planner
    cap = p.step_mean + 3.0 * p.step_std
    readings = w.flight.read()
    lloyd_from: int | None = None
    still: tuple[int, float, float] | None = None
    for t in range(p.max_iterations):
        gp.update(readings.points, readings.values)
        beta = ucb_beta(t)
        x = w.flight.fleet.positions
        density = _ucb_density(gp, fine, on_grid, beta)
        c = centroids(fine, density, x)
        delta = c - x
        dist = np.linalg.norm(delta, axis=1)
        targets = x + delta * np.minimum(1.0, cap / np.maximum(dist, 1e-300))[:, None]
        moved = float(dist.max())
        if still is None and moved < p.phase2_tolerance:
            still = (t + 1, w.flight.fleet.time, w.ratio(x))
        if beta == 0.0:
            lloyd_from = t + 1 if lloyd_from is None else lloyd_from
            if moved < p.phase2_tolerance:
                return w.result("gp-ucb", x, t + 1, True, lloyd_from, still)
        readings = w.flight.to_rest(pull_inside(w.model.domain, targets), sensing=True)
    x = w.flight.fleet.positions
    return w.result("gp-ucb", x, p.max_iterations, False, lloyd_from, still)


def _ucb_density(
    gp: FieldEstimator, fine: QuadratureGrid, on_grid: NDArray[np.intp], beta: float
) -> NDArray[np.float64]:
    """``max(m, 0) + beta s`` on ``fine`` (F,): the mean there, s of the nearest grid point."""
    density = np.maximum(gp.predict_mean(fine.points), 0.0)
    if beta > 0.0:
        density += beta * np.sqrt(gp.variance_)[on_grid]
    return density


def lawnmower(
    spec: MissionSpec,
    rng: np.random.Generator,
    *,
    estimator: EstimatorFn = mission_estimator,
    spacing: float = SPACING_PER_LENGTH_SCALE,
) -> PeerResult:
    """A lawnmower survey, then multi-start Lloyd on its map and one final leg.

    Boustrophedon tracks ``spacing`` (default 1.25) kernel length scales apart (:mod:`survey`), cut into one
    contiguous piece of equal track length per vehicle, pieces assigned to vehicles by least
    summed squared distance from their starts to the pieces' first points
    (:func:`~ecfleet.coverage.assignment.match_sites`); each vehicle flies from its start to its
    piece and along it, stopping at every track end, reading all along. Once the last vehicle
    has finished: the GP posterior on every reading, the best of :data:`MAP_STARTS`
    multi-start Lloyd runs on its Phase II density (the product's: the mean on its
    significant regions, :func:`~ecfleet.missions.ec.phase2.coverage_map`, on the Phase II
    quadrature), the
    vehicles matched to its sites (:func:`~ecfleet.missions.ec.phase2.global_start`) and
    flown there to rest. Mission time: the last vehicle's end of survey plus that leg.
    """
    w = _World.of(spec, rng)
    domain = w.model.domain
    routes = lawnmower_routes(
        domain, w.flight.fleet.positions, spec.estimator.kernel_width, spacing
    )
    w.flight.route(routes, sensing=True)
    gp = estimator(spec, w.model)
    survey = w.flight.readings()
    gp.update(survey.points, survey.values)
    # The map's density as the product's Phase II takes it: the mean on its significant regions.
    cmap = coverage_map(gp, w.model.grid, fine_grid(domain, w.model.grid), GLOBAL_SIGNIFICANCE)
    x = w.flight.fleet.positions
    tol = spec.planner.phase2_tolerance
    sites, _ = global_start(cmap, domain, x, MAP_STARTS, tol, w.rng)
    w.flight.to_rest(sites, sensing=False)
    return w.result("lawnmower", w.flight.fleet.positions, 1, True)


def lawnmower_routes(
    domain: Domain,
    starts: NDArray[np.float64],
    kernel_width: float,
    spacing: float = SPACING_PER_LENGTH_SCALE,
) -> list[NDArray[np.float64]]:
    """Each vehicle's survey waypoints: its piece of the tracks (:mod:`survey`), in flying order.

    Parameters
    ----------
    domain : Domain
    starts : array of shape (N, 2)
        Where the vehicles are.
    kernel_width : float
        The mission's ``w``, m^2.
    spacing : float
        Tracks ``spacing sqrt(w / 2)`` apart (default 1.25).

    Returns
    -------
    list of N arrays of shape (K_i, 2)
        Row i: vehicle i's piece, the pieces matched to the vehicles by least summed squared
        distance from each start to its piece's first point.
    """
    tracks = boustrophedon(domain, track_spacing(kernel_width, spacing))
    pieces = split_tracks(tracks, starts.shape[0])
    perm = match_sites(starts, np.array([piece[0] for piece in pieces]))
    return [pieces[j] for j in perm]


PEERS: dict[str, Callable[[MissionSpec, np.random.Generator], PeerResult]] = {
    "true-lloyd": true_field_lloyd,
    "gp-ucb": gp_ucb,
    "lawnmower": lawnmower,
}

# Track spacings (kernel length scales) of the lawnmower surveys that bracket the operator's
# 1.25: denser ones map more finely and fly longer, sparser ones the reverse. Flown beside it,
# they give the lawnmower's time at the product's H/H* (``bench/time_to_coverage.py``).
SPACING_SWEEP = (0.75, 1.0, 1.5, 1.75)
_SPACED = "lawnmower@"


def peer(name: str) -> Callable[[MissionSpec, np.random.Generator], PeerResult]:
    """The peer called ``name``: one of :data:`PEERS`, or ``lawnmower@S`` (tracks S length scales apart).

    Raises
    ------
    ConfigError
        For an unknown name or a spacing that is not a positive number.
    """
    if name in PEERS:
        return PEERS[name]
    if name.startswith(_SPACED):
        try:
            spacing = float(name[len(_SPACED) :])
        except ValueError:
            spacing = 0.0
        if spacing > 0.0 and np.isfinite(spacing):
            return partial(lawnmower, spacing=spacing)
    raise ConfigError(
        "<bench>", "method", f"{name!r} is not a peer; use one of {', '.join(PEERS)} or lawnmower@S"
    )
