"""The EC core: one iteration of Algorithm EC, its record, the scorer and the summary, for every run path.

Both the in-process simulation (:mod:`ecfleet.missions.run.simulate`) and the MAVLink runner
(:mod:`ecfleet.missions.run.runner`) drive an :class:`ECCore`: they collect the iteration's
measurements their own way (ideal agents or telemetry-tagged readings), hand them to
:meth:`ECCore.iterate`, and send the vehicles to the returned targets. Logging
(:class:`IterationLogger`) and scoring (:func:`score`) are shared the same way, so a
planner or estimator change is made once.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Any, NamedTuple, Protocol

import numpy as np
from numpy.typing import NDArray

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.fields import GaussianBumps
from ecfleet.coverage.polygons import voronoi_cells
from ecfleet.missions.ec.model import MissionModel
from ecfleet.missions.ec.motion import Trajectory, rollout
from ecfleet.missions.ec.planner import Plan
from ecfleet.missions.ec.reference import Reference, best_known
from ecfleet.records import FleetEvent, IterationRecord

# ``reference(domain, field, n_agents)``: the best-known coverage of ``field`` with n agents.
ReferenceFn = Callable[[Domain, GaussianBumps, int], Reference]


class RunStreams(NamedTuple):
    """Independent random streams of one EC run, all children of the run's seed.

    A seed gives the planner the same stream whichever path flies it: the simulated
    sensor and the initial positions of the in-process run draw from streams of their own.
    """

    planner: np.random.Generator
    sensor: np.random.Generator
    starts: np.random.Generator


def run_streams(rng: np.random.Generator) -> RunStreams:
    """Split ``rng`` into the planner, sensor and start-position streams (``rng.spawn(3)``)."""
    planner, sensor, starts = rng.spawn(3)
    return RunStreams(planner, sensor, starts)


class ECCore:
    """One EC iteration (paper, Algorithm EC): measurements in, estimate updated, plan out.

    Parameters
    ----------
    model : MissionModel
        Domain, grid, estimator and planner of the mission.
    """

    def __init__(self, model: MissionModel) -> None:
        self.model = model
        self.last: Plan | None = None
        self.distance = 0.0

    def iterate(
        self,
        positions: NDArray[np.float64],
        vehicles: Sequence[int],
        points: NDArray[np.float64],
        values: NDArray[np.float64],
        rng: np.random.Generator,
        *,
        velocities: NDArray[np.float64] | None = None,
        goals: NDArray[np.float64] | None = None,
    ) -> tuple[Plan, IterationRecord]:
        """Run one iteration.

        Parameters
        ----------
        positions : array of shape (N, 2)
            Where the N vehicles of the partition are, [north, east] (domain units).
        vehicles : sequence of int
            Their system ids, in the order of ``positions``.
        points : array of shape (b, 2)
            Where this iteration's b measurements were taken.
        values : array of shape (b,)
            The measured values.
        rng : numpy.random.Generator
            The planner's stream (Phase I randomness).
        velocities, goals : arrays of shape (N, 2), optional
            The asynchronous planner's view of the fleet in flight: velocities (m/s) and the
            goals the vehicles are flying to (see :meth:`ECPlanner.plan`).

        Returns
        -------
        plan : Plan
            The planner's decision (targets of shape (N, 2)).
        record : IterationRecord
            What the mission log stores for this iteration.
        """
        estimator = self.model.estimator
        estimator.update(points, values)  # eqs. (Esmu), (Varmu) with the new measurements
        plan = self.model.planner.plan(positions, rng, velocities=velocities, goals=goals)
        self.last = plan
        record = IterationRecord(
            k=plan.k,
            phase=plan.phase,
            complete=plan.complete,
            a=plan.a,
            max_variance=plan.max_variance,
            mean_variance=plan.mean_variance,
            min_variance=plan.min_variance,
            estimated_cost=plan.estimated_cost,
            vehicles=tuple(int(v) for v in vehicles),
            positions=np.array(positions, dtype=np.float64),
            targets=np.array(plan.targets, dtype=np.float64),
            measurements=estimator.n_measurements_,
            velocities=None if velocities is None else np.array(velocities, dtype=np.float64),
            goals=None if goals is None else np.array(goals, dtype=np.float64),
            prior=prior_of(estimator),
            refitted=plan.refitted,
        )
        return plan, record

    def fly(
        self,
        positions: NDArray[np.float64],
        velocities: NDArray[np.float64],
        goals: NDArray[np.float64],
        vehicles: Sequence[int],
        points: NDArray[np.float64],
        values: NDArray[np.float64],
        rng: np.random.Generator,
        time: float,
    ) -> tuple[Plan, IterationRecord, Trajectory]:
        """One planning round of an asynchronous planner, and the fleet's new reference trajectories.

        :meth:`iterate` with the fleet in flight (its velocities and the goals it flies to),
        then the reference motion replanned from ``time`` (s) toward the new goals
        (:class:`~ecfleet.missions.ec.motion.FleetMotion`): what ``simulate`` flies and
        ``mission run`` streams.
        """
        plan, record = self.iterate(
            positions, vehicles, points, values, rng, velocities=velocities, goals=goals
        )
        trajectory = self.model.motion.replan(
            list(vehicles), plan.targets, time, positions, velocities
        )
        return plan, replace(record, flight_time=float(time)), trajectory

    def leg(
        self,
        positions: NDArray[np.float64],
        targets: NDArray[np.float64],
        time: float,
        timeout: float,
    ) -> Trajectory:
        """A synchronous planner's flight to its targets: the references from rest at ``positions``.

        Each reference flies toward its target under the mission's speed, acceleration, fence
        and separation (:func:`~ecfleet.missions.ec.motion.rollout`) until every reference is
        at rest, on its target or held by a neighbour, for at most ``timeout`` seconds from
        ``time`` (s): what ``simulate`` flies and ``mission run`` streams.

        Parameters
        ----------
        positions, targets : arrays of shape (N, 2)
        time, timeout : float
            Start time and the longest leg, s.
        """
        motion = self.model.motion
        return rollout(
            positions,
            np.zeros_like(positions),
            targets,
            time,
            timeout,
            motion.dt,
            motion.limits,
            fence=motion.fence,
            paths=motion.paths,
            until_rest=True,
        )

    def travelled(self, before: NDArray[np.float64], after: NDArray[np.float64]) -> None:
        """Add the straight-line distance from ``before`` to ``after`` (both (N, 2)) to the total."""
        self.distance += float(np.linalg.norm(after - before, axis=1).sum())

    def summary(
        self,
        positions: NDArray[np.float64],
        truth: GaussianBumps | None,
        reference: ReferenceFn | None = best_known,
    ) -> ECSummary:
        """The run's outcome with the vehicles at ``positions`` (M, 2), scored against the ``truth`` field if known."""
        est, plan = self.model.estimator, self.last
        scored = score(self.model, truth, positions, reference)
        return ECSummary(
            iterations_to_phase2=self.model.planner.switched_at,
            iterations_total=plan.k if plan is not None else 0,
            measurements=est.n_measurements_,
            coverage_cost_ratio=scored.ratio,
            rmse=scored.rmse,
            max_variance=float(est.max_variance_),
            distance_travelled=self.distance,
            final_cost=scored.final_cost,
            best_known_cost=scored.best_known_cost,
            final_positions=np.array(positions, dtype=np.float64).reshape(-1, 2),
            completed=bool(plan is not None and plan.complete),
            prior=prior_of(est),
        )


def prior_of(estimator: Any) -> dict[str, float]:
    """The GP prior an estimator uses now, by its [estimator] names (a learned one's current fit)."""
    hyper = getattr(estimator, "hyper_", None)
    if hyper is not None:
        return {
            "kernel_variance": hyper.variance,
            "kernel_width": hyper.width,
            "noise_variance": hyper.noise_variance,
            "prior_mean": hyper.mean,
        }
    return {
        "kernel_variance": float(estimator.kernel.variance),
        "kernel_width": float(estimator.kernel.width),
        "noise_variance": float(estimator.noise_variance),
        "prior_mean": 0.0,
    }


class Score(NamedTuple):
    """How good the final state is against the simulated truth; None where it cannot be scored.

    Attributes
    ----------
    final_cost, best_known_cost : float or None
        H(x; mu) of the final positions and of the best-known configuration (fine grid).
    ratio : float or None
        ``final_cost / best_known_cost``.
    rmse : float or None
        Area-weighted RMS error of the estimate against the truth on the estimation grid.
    """

    final_cost: float | None
    best_known_cost: float | None
    ratio: float | None
    rmse: float | None


def score(
    model: MissionModel,
    truth: GaussianBumps | None,
    positions: NDArray[np.float64],
    reference: ReferenceFn | None = best_known,
) -> Score:
    """Score ``positions`` (M, 2) and the estimate against ``truth``.

    The coverage ratio needs the best-known cost (``reference``; None skips it, the
    ratio and costs are then None); the RMSE needs only the truth.
    """
    if truth is None:
        return Score(None, None, None, None)
    field = truth
    on_grid = field(model.grid.points)
    err2 = model.grid.integrate((model.estimator.mean_ - on_grid) ** 2) / model.domain.area
    rmse = float(np.sqrt(err2))
    x = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    if reference is None or x.shape[0] == 0:
        return Score(None, None, None, rmse)
    ref = reference(model.domain, field, x.shape[0])
    final = ref.cost_of(x)
    return Score(final, ref.cost, final / ref.cost, rmse)


@dataclass(frozen=True, eq=False)  # eq=False: holds an array
class ECSummary:
    """Outcome of one EC run, the same for ``ecfleet simulate`` and ``ecfleet mission run``.

    Attributes
    ----------
    iterations_to_phase2 : int or None
        Iteration at which Phase II started (None: never).
    iterations_total : int
        Iterations run.
    measurements : int
        Measurements in the estimator.
    coverage_cost_ratio, final_cost, best_known_cost, rmse : float or None
        See :class:`Score`.
    max_variance : float
        Maximum posterior variance on the grid at the end.
    distance_travelled : float
        Sum over vehicles of the distance flown (domain units).
    final_positions : array of shape (M, 2)
        Where the vehicles of the partition ended, [north, east].
    completed : bool
        Phase II converged.
    mission_time_s : float or None
        Mission seconds from the first EC step to the final formation (None: not reached).
    readings : int
        Sensor readings taken (every reading of continuous sampling, one per vehicle and
        arrival otherwise).
    min_separation_m : float or None
        Closest horizontal approach of two vehicles at the same altitude over the mission, m
        (None: fewer than two vehicles or not measured).
    prior : dict
        The GP prior in use at the end (:func:`prior_of`: learned values as last fitted).
    """

    iterations_to_phase2: int | None
    iterations_total: int
    measurements: int
    coverage_cost_ratio: float | None
    rmse: float | None
    max_variance: float
    distance_travelled: float
    final_cost: float | None
    best_known_cost: float | None
    final_positions: NDArray[np.float64]
    completed: bool
    mission_time_s: float | None = None
    readings: int = 0
    min_separation_m: float | None = None
    prior: dict[str, float] = field(default_factory=dict)

    def with_flight(
        self, *, mission_time: float | None, readings: int, min_separation: float | None
    ) -> ECSummary:
        """This summary with the flight figures (time to the final formation, readings, separation)."""
        sep = None if min_separation is None or not np.isfinite(min_separation) else min_separation
        return replace(
            self, mission_time_s=mission_time, readings=int(readings), min_separation_m=sep
        )

    def as_dict(self) -> dict[str, Any]:
        """The JSON keys of ``--json`` (callers add their own, e.g. ``wall_s``)."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["final_positions"] = self.final_positions.tolist()
        return out


class LogSink(Protocol):
    """The part of :class:`~ecfleet.logs.writer.MissionLog` the iteration logger writes to."""

    def event(self, event: FleetEvent) -> None: ...
    def measurement(
        self, time: float, k: int, vehicle: int, point: NDArray[np.float64], value: float
    ) -> None: ...
    def iteration(self, time: float, record: IterationRecord) -> None: ...
    def estimate(
        self, time: float, k: int, grid: Any, mean: NDArray[np.float64], var: NDArray[np.float64]
    ) -> None: ...
    def partition(self, time: float, k: int, vehicles: list[int], cells: list[Any]) -> None: ...


# ``event(time, level, kind, message)``: where milestone events go (the log, and the console if wanted).
EventFn = Callable[[float, str, str, str], None]


class IterationLogger:
    """Writes one EC iteration to the mission log, the same way for every run path.

    Per iteration: the measurements used, ``/ec/iteration``, the posterior grid (at the
    first and last iteration and every ``estimate_interval``), the Voronoi partition, and
    milestone events (phase II started, converged).

    Parameters
    ----------
    log : LogSink
    model : MissionModel
        Its spec's ``[log] estimate_interval`` sets how often the posterior grid is logged.
    event : callable, optional
        ``event(time, level, kind, message)``; default: straight into the log.
    """

    def __init__(self, log: LogSink, model: MissionModel, event: EventFn | None = None) -> None:
        self.log, self.model = log, model
        self.event: EventFn = event or (
            lambda t, level, kind, msg: log.event(FleetEvent(t, level, kind, msg))
        )
        self._phase = 1

    def record(
        self,
        time: float,
        record: IterationRecord,
        measurements: Iterable[tuple[int, NDArray[np.float64], float]],
        *,
        reassigned: bool = False,
        cells: list[Any] | None = None,
        posterior: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
    ) -> None:
        """Log ``record`` at controller time ``time`` (s) with its ``(vehicle, point, value)`` measurements.

        ``reassigned``: this iteration is the global Phase II start (one event says so).
        ``cells``: the Voronoi cells of ``record.positions`` if the caller computed them off
        its event loop (:func:`partition_of`); computed here otherwise.
        ``posterior``: the (mean, variance) on the grid after this iteration, each of shape
        (G,), when the estimator lives elsewhere (a worker process); read from the model otherwise.
        """
        log, model, k = self.log, self.model, record.k
        for vehicle, point, value in measurements:
            log.measurement(time, k, int(vehicle), point, float(value))
        if record.phase != self._phase:
            self._phase = record.phase
            self.event(
                time, "info", "phase", f"phase II started at iteration {k} (a = {record.a:.3f})"
            )
        if reassigned:
            self.event(
                time,
                "info",
                "phase2_start",
                f"global Phase II start at iteration {k}: vehicles sent to the best Lloyd "
                "configuration of the estimate",
            )
        log.iteration(time, record)
        if estimate_logged(model, record):
            est = model.estimator
            mean, variance = posterior if posterior is not None else (est.mean_, est.variance_)
            log.estimate(time, k, model.grid, mean, variance)
        if cells is None:
            cells = partition_of(model, record)
        log.partition(time, k, list(record.vehicles), cells)
        if record.complete:
            self.event(time, "info", "complete", f"phase II converged at iteration {k}")


def estimate_logged(model: MissionModel, record: IterationRecord) -> bool:
    """True if the posterior grid after ``record``'s iteration is logged.

    It is logged at the first and the last iteration and every ``[log] estimate_interval``.
    """
    k = record.k
    return k == 1 or k % model.estimate_interval == 0 or record.complete


def partition_of(model: MissionModel, record: IterationRecord) -> list[Any]:
    """The Voronoi cells (shapely polygons) of ``record.positions`` in the mission's domain.

    On a non-convex domain the cells are geodesic, drawn on the estimation grid.
    """
    return voronoi_cells(model.domain, record.positions, model.grid)
