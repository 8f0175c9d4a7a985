"""In-process EC runs: the mission flown by simulated vehicles under its kinematic limits, no MAVLink.

The vehicles are those of ``ecfleet sim`` (:class:`~ecfleet.missions.run.kinematic_fleet.KinematicFleet`)
tracking the reference trajectories the ground station would stream
(:mod:`~ecfleet.missions.ec.motion`), so ``simulate`` reports the mission time, the distance flown
and the readings taken as ``mission run`` would. The asynchronous ``info`` planner is replanned
every ``plan_period`` seconds while the fleet flies; the synchronous planners (``paper``,
``maxvar``) wait for every vehicle to reach its target, then read and plan.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from ecfleet.coverage.sampling import sample_uniform
from ecfleet.errors import ConfigError
from ecfleet.fleet.sim.physics import Limits
from ecfleet.missions.ec.core import (
    ECCore,
    ECSummary,
    IterationLogger,
    LogSink,
    ReferenceFn,
    run_streams,
)
from ecfleet.missions.ec.model import MissionModel
from ecfleet.missions.ec.motion import SETTLE_TIME
from ecfleet.missions.ec.planner import Plan
from ecfleet.missions.ec.reference import best_known
from ecfleet.missions.files.build import build_model
from ecfleet.missions.files.config import MissionSpec, TruthSpec, truth_field
from ecfleet.missions.run.kinematic_fleet import KinematicFleet, Readings
from ecfleet.records import IterationRecord

# ``trace(time, positions)``: mission seconds and the fleet's positions (N, 2), every planning round.
TraceFn = Callable[[float, NDArray[np.float64]], None]


def initial_positions(
    spec: MissionSpec, model: MissionModel, rng: np.random.Generator
) -> NDArray[np.float64]:
    """The start formation (N, 2): ``vehicles.starts``, or uniform random points for ``starts = "random"``."""
    if spec.vehicles.random_starts:
        return sample_uniform(model.domain, spec.vehicles.count, rng)
    return np.asarray(spec.vehicles.starts, dtype=np.float64)


def require_truth(spec: MissionSpec) -> TruthSpec:
    """The [truth] table a simulation measures; one-line ConfigError (exit 2) without one."""
    if spec.truth is None:
        raise ConfigError(
            spec.source, "truth", "is missing; a simulation needs a [truth] field to measure"
        )
    return spec.truth


def simulated_fleet(
    spec: MissionSpec, starts: NDArray[np.float64], sensor: np.random.Generator
) -> KinematicFleet:
    """The mission's simulated vehicles at ``starts`` (N, 2): its [sim] limits, altitudes and [truth] sensor."""
    truth, s = require_truth(spec), spec.sim
    return KinematicFleet(
        starts,
        np.asarray(spec.altitudes, dtype=np.float64),
        Limits(s.max_speed, s.max_accel, s.max_climb, s.max_descent, s.takeoff_altitude),
        truth_field(truth),
        truth.noise_std,
        truth.sensor_rate_hz,
        sensor,
        spec.flight.separation,
    )


def run_simulation(
    spec: MissionSpec,
    rng: np.random.Generator,
    *,
    estimator_kind: str | None = None,
    log: LogSink | None = None,
    reference: ReferenceFn | None = best_known,
    trace: TraceFn | None = None,
) -> ECSummary:
    """Fly the EC algorithm (paper, Algorithm EC) with simulated vehicles against ``spec.truth``.

    Stops when Phase II converges or after ``planner.max_iterations``; the log's times are
    mission seconds from the first EC step.

    Parameters
    ----------
    spec : MissionSpec
        Must have a [truth] table.
    rng : numpy.random.Generator
        The only randomness, split by :func:`~ecfleet.missions.ec.core.run_streams`: a seed
        reproduces a run bit for bit, and gives the planner the same stream as
        ``ecfleet mission run`` with that seed.
    estimator_kind : str, optional
        Overrides the spec's estimator.
    log : MissionLog, optional
        Receives every iteration (see :class:`~ecfleet.missions.ec.core.IterationLogger`).
    reference : callable or None
        Best-known coverage for the cost ratio; None skips it (the ratio is then None).
    trace : callable, optional
        ``trace(time, positions)`` at every planning round: mission seconds and where the
        vehicles are, (N, 2) (the benchmarks' coverage-against-time curves).
    """
    truth = require_truth(spec)
    model = build_model(spec, estimator_kind)
    streams = run_streams(rng)
    x0 = initial_positions(spec, model, streams.starts)
    fleet = simulated_fleet(spec, x0, streams.sensor)
    run = _Run(spec, model, fleet, streams.planner, log, trace)
    if model.planner.asynchronous:
        run.asynchronous()
    else:
        run.synchronous()
    core = run.core
    core.distance = float(fleet.distance.sum())
    return core.summary(fleet.positions, truth_field(truth), reference).with_flight(
        mission_time=run.finished_at,
        readings=fleet.readings_taken,
        min_separation=fleet.monitor.closest,
    )


class _Run:
    """One simulated mission: the EC core driven by the kinematic fleet."""

    def __init__(
        self,
        spec: MissionSpec,
        model: MissionModel,
        fleet: KinematicFleet,
        rng: np.random.Generator,
        log: LogSink | None,
        trace: TraceFn | None = None,
    ) -> None:
        self.spec, self.model, self.fleet, self.rng = spec, model, fleet, rng
        self.trace = trace
        self.core = ECCore(model)
        self.logger = IterationLogger(log, model) if log is not None else None
        self.vehicles = spec.vehicle_ids
        self.continuous = spec.flight.sampling == "continuous"
        self.finished_at: float | None = None
        self._reported = 0  # separation approaches logged so far

    def _log(self, plan: Plan, record: IterationRecord, readings: Readings) -> None:
        """Log one iteration with its readings and the separation warnings since the last one."""
        if plan.complete:
            self.finished_at = self.fleet.time
        if self.logger is None:
            return
        for approach in self.fleet.approaches[self._reported :]:
            a, b = (self.vehicles[i] for i in approach.vehicles)
            self.logger.event(
                approach.time,
                "warning",
                "separation",
                f"vehicles {a} and {b} {approach.distance:.2f} m apart, closer than "
                f"mission.separation = {self.spec.flight.separation:g} m",
            )
        self._reported = len(self.fleet.approaches)
        self.logger.record(
            self.fleet.time,
            record,
            zip(
                (self.vehicles[i] for i in readings.vehicles),
                readings.points,
                readings.values,
                strict=True,
            ),
            reassigned=plan.reassigned,
        )

    def asynchronous(self) -> None:
        """``info``: replan every ``plan_period`` while the fleet flies its references."""
        period = self.spec.planner.plan_period
        fleet = self.fleet
        goals = fleet.positions
        readings = fleet.read()
        for _ in range(self.spec.planner.max_iterations):
            if self.trace is not None:
                self.trace(fleet.time, fleet.positions)
            plan, record, trajectory = self.core.fly(
                fleet.positions,
                fleet.velocities,
                goals,
                self.vehicles,
                readings.points,
                readings.values,
                self.rng,
                fleet.time,
            )
            self._log(plan, record, readings)
            if plan.complete:
                return
            goals = plan.targets
            readings = fleet.fly(trajectory, fleet.time + period, sensing=True)

    def synchronous(self) -> None:
        """``paper``, ``maxvar``: every vehicle reaches its target, reads, then the next iteration."""
        timeout = self.spec.flight.step_timeout
        readings = self.fleet.read()
        for _ in range(self.spec.planner.max_iterations):
            x = self.fleet.positions
            if self.trace is not None:
                self.trace(self.fleet.time, x)
            plan, record = self.core.iterate(
                x, self.vehicles, readings.points, readings.values, self.rng
            )
            self._log(plan, record, readings)
            if plan.complete:
                return
            trajectory = self.core.leg(x, plan.targets, self.fleet.time, timeout)
            # A second after its reference stops, a vehicle has settled on it.
            flown = self.fleet.fly(
                trajectory, trajectory.times[-1] + SETTLE_TIME, sensing=self.continuous
            )
            readings = flown if self.continuous else self.fleet.read()
