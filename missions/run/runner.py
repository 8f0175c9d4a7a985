"""`ecfleet mission run`: the EC algorithm flown over MAVLink, logged to MCAP."""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Awaitable, Callable, Iterator
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
import shapely
from numpy.typing import NDArray

from ecfleet.coverage.domain import Domain
from ecfleet.errors import RunFailure
from ecfleet.fleet.gcs.link import Fleet, FleetConfig, VehicleEndpoint
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.frames import Geodetic
from ecfleet.fleet.mavlink.transport import LinkFactory
from ecfleet.missions.ec.core import (
    ECCore,
    IterationLogger,
    ReferenceFn,
    run_streams,
)
from ecfleet.missions.ec.model import MissionModel
from ecfleet.missions.ec.motion import SETTLE_TIME, Trajectory
from ecfleet.missions.ec.planner import Plan
from ecfleet.missions.ec.reference import best_known
from ecfleet.missions.files.build import build_model, log_config
from ecfleet.missions.files.config import MissionSpec, truth_field
from ecfleet.missions.files.specs import SENSOR_RATE_HZ
from ecfleet.missions.run.battery import BatteryGuard
from ecfleet.missions.run.ecworker import ECWorker, InFlight, Leg, Thought, WorkerFailed, think
from ecfleet.missions.run.fence import area_fence, fence_margin, hole_fences, upload_area_fence
from ecfleet.missions.run.fleetlog import LoggingObserver
from ecfleet.missions.run.flight import FlightOps
from ecfleet.missions.run.outcome import (
    VehicleAccount,
    abort_reason,
    early_summary,
)
from ecfleet.missions.run.partition import Partition
from ecfleet.missions.run.progress import Progress
from ecfleet.missions.run.resume import Continuation
from ecfleet.records import FleetEvent, IterationRecord, Reading, Setpoint, Track

if TYPE_CHECKING:
    from ecfleet.logs.writer import MissionLog

T = TypeVar("T")
# Runs a blocking computation in this process without stalling the event loop (inline in
# deterministic in-memory runs, or in a thread); without one a mission uses the EC worker process.
Offload = Callable[[Callable[[], T]], Awaitable[T]]


class GeofenceViolation(RunFailure):
    """The planner produced a target outside the domain: a bug. The mission stops safely (exit 3)."""


def _grown(domain: Domain) -> Any:
    """The domain grown by the geofence check's round-off tolerance (1e-6 m), prepared."""
    grown = domain.polygon.buffer(1e-6, join_style="mitre")
    shapely.prepare(grown)
    return grown


def fleet_config(spec: MissionSpec) -> FleetConfig:
    """The fleet link's configuration for a mission (endpoints, mission origin, signing key)."""
    endpoints = tuple(
        VehicleEndpoint(sid, spec.vehicles.host, port)
        for sid, port in zip(spec.vehicle_ids, spec.ports, strict=True)
    )
    return FleetConfig(
        vehicles=endpoints,
        origin=Geodetic(*spec.origin),
        position_rate_hz=spec.link.position_rate_hz,
        realtime_stream=spec.link.realtime_stream,
        signing_key=spec.link.load_key(),
        reading_range=spec.sensor.range,
    )


# Turns the log gets per setpoint period, each at most a quarter of the period.
PUMP_TURNS_PER_PERIOD = 2


async def pump_log(log: MissionLog, clock: ScaledClock, setpoint_rate_hz: float) -> None:
    """Encode the log's queue on this event loop in short turns, forever (cancel to stop).

    A turn ends when the queue is empty or after a quarter of a setpoint period (12.5 ms at
    speed-up 1, 0.6 ms at 20), so the streaming loop is never held up by more than that,
    and the log may take up to half of the loop's time when it has a backlog. A writer
    thread instead would take the interpreter at each of the loop's socket calls (the
    convoy effect).
    """
    period = clock.real_seconds(1.0 / setpoint_rate_hz)
    while True:
        log.pump(period / 4)
        await asyncio.sleep(period / PUMP_TURNS_PER_PERIOD)


@contextlib.contextmanager
def _pumping(log: MissionLog, clock: ScaledClock, setpoint_rate_hz: float) -> Iterator[None]:
    task = asyncio.get_running_loop().create_task(pump_log(log, clock, setpoint_rate_hz))
    try:
        yield
    finally:
        task.cancel()  # the log's close() writes whatever is still queued


async def run_mission(
    spec: MissionSpec,
    *,
    out_dir: Path,
    clock: ScaledClock,
    rng: np.random.Generator,
    progress: Progress,
    estimator_kind: str | None = None,
    connect_timeout: float = 30.0,
    bind: LinkFactory | None = None,
    offload: Offload[Any] | None = None,
    reference: ReferenceFn | None = best_known,
    outcome: dict[str, Any] | None = None,
    resume: Continuation | None = None,
) -> dict[str, Any]:
    """Fly ``spec`` with the EC algorithm and return the final summary (``out_dir`` must exist).

    Pre-flight checks, arm, take off to distinct altitudes, start offboard, fly to the
    start formation, run EC iterations until Phase II converges, then the end action for
    every vehicle the mission armed. Ctrl-C or any error: every armed vehicle is told to
    hold, then the end action; the log is always finished and the summary always built
    (also stored in ``outcome["summary"]`` before an error propagates, for ``--json``).

    Parameters
    ----------
    bind : LinkFactory, optional
        Opens the fleet link's datagram sockets (default: UDP).
    offload : callable, optional
        Runs estimation and planning in this process (e.g. inline, for deterministic
        in-memory runs, or in a thread). Default None: in a child process
        (:mod:`ecfleet.missions.run.ecworker`), off the fleet link's interpreter.
    reference : callable or None
        Best-known coverage for the cost ratio when the mission has a [truth]; None skips it.
    resume : Continuation, optional
        Continue a logged mission (:mod:`ecfleet.missions.run.resume`): its estimator, planner
        and random stream; the new log starts with the old iterations; vehicles already
        airborne are not launched again; ``rng`` is not used.
    """
    from ecfleet.logs.writer import MissionLog

    if resume is None:
        model, planner_rng = build_model(spec, estimator_kind), run_streams(rng).planner
        rng_state, start_ns = planner_rng.bit_generator.state, time.time_ns()
    else:
        model, planner_rng = resume.core.model, resume.rng
        rng_state, start_ns = resume.rng_state, resume.start_time_ns
    # The planner stream's start state makes the log resumable (see missions/run/resume.py).
    run_info = {"kind": "mission", "speedup": clock.speedup, "planner_rng": rng_state}
    config = log_config(spec, estimator_kind, run_info)
    log_path = out_dir / "mission.mcap"
    wall0 = time.perf_counter()
    outcome = {} if outcome is None else outcome
    fsync = bool(spec.log.get("fsync", False))
    # The log is encoded on this event loop between the link's work (pump_log), not in a thread.
    link = fleet_config(spec)
    with (
        MissionLog(log_path, config, start_time_ns=start_ns, fsync=fsync, threaded=False) as log,
        _pumping(log, clock, link.setpoint_rate_hz),
    ):
        if resume is not None:
            resume.relog(log)
        observer = LoggingObserver(log, progress, spec.flight.separation)
        core = ECCore(model) if resume is None else resume.core
        error: BaseException | None = None
        try:
            async with contextlib.AsyncExitStack() as stack:
                # The worker gets its (large) start state before the link opens: no stall later.
                worker = None
                if offload is None:
                    worker = await stack.enter_async_context(ECWorker(core, planner_rng))
                fleet = await stack.enter_async_context(Fleet(link, clock, observer, bind=bind))
                mission = ECMission(
                    spec,
                    model,
                    core,
                    fleet,
                    log,
                    clock,
                    planner_rng,
                    progress,
                    offload,
                    worker,
                    resume,
                )
                mission.observer = observer
                try:
                    await mission.fly(connect_timeout)
                except BaseException as exc:
                    error = exc
                    task = asyncio.current_task()
                    if isinstance(exc, asyncio.CancelledError) and task is not None:
                        task.uncancel()  # let the bounded safe stop run to completion
                    await mission.safe_stop(abort_reason(exc))
                finally:
                    progress.close()
                await mission.bring_back()  # every vehicle is down, or holding, by now
                late = fleet.stats.late_fraction
                summary = await mission.summary(wall0, log_path, late, reference, error)
        except BaseException as exc:  # before any vehicle was contacted (worker or link start)
            if error is not None:
                raise
            error = exc
            summary = early_summary(spec, log_path, exc)
        log.summary(summary)
    outcome["summary"] = summary
    if error is not None:
        raise error
    return summary


class ECMission:
    """State of one EC mission over the fleet link (active vehicles, positions, readings)."""

    def __init__(
        self,
        spec: MissionSpec,
        model: MissionModel,
        core: ECCore,
        fleet: Fleet,
        log: Any,
        clock: ScaledClock,
        rng: np.random.Generator,
        progress: Progress,
        offload: Offload[Any] | None,
        worker: ECWorker | None,
        resume: Continuation | None = None,
    ) -> None:
        self.spec, self.model, self.fleet, self.log = spec, model, fleet, log
        self.clock, self.progress, self.offload = clock, progress, offload
        self.rng, self.resume = rng, resume  # rng: the planner's stream
        self.core, self.worker = core, worker  # the core is in the worker while there is one
        self.logger = IterationLogger(log, model) if resume is None else resume.logger
        self.logger.event = self._milestone
        self.altitude = dict(zip(spec.vehicle_ids, spec.altitudes, strict=True))
        self.ops = FlightOps(fleet, clock, self.altitude, spec.flight.arrival_tolerance, self.event)
        self.account = VehicleAccount(fleet, spec.flight.end_action)
        self.battery = BatteryGuard(
            fleet, log, spec.flight.battery_reserve, self.ops, self.account, self.event
        )
        self.partition = Partition(
            fleet, clock, self.ops, self.account, self.battery, spec, self.event
        )
        self.pending: dict[int, list[Reading]] = {v: [] for v in spec.vehicle_ids}
        self.observer: LoggingObserver | None = None
        self.started_at: float | None = None  # clock time of the first EC step
        self.finished_at: float | None = None  # clock time Phase II converged
        self.readings = 0  # readings fed to the estimator
        # Clock time from which the vehicles hover on the ends of their references, and the
        # spans they hovered in since the last readings were taken in (see _in_flight).
        self.settled_at = float("inf")
        self.hovered: list[tuple[float, float]] = []

    @property
    def active(self) -> list[int]:
        """The vehicles covering the domain now, in partition order (see :class:`Partition`)."""
        return self.partition.active

    @property
    def arrival(self) -> dict[int, float]:
        """Controller time at which each vehicle arrived at its latest target."""
        return self.partition.arrival

    @arrival.setter
    def arrival(self, value: dict[int, float]) -> None:
        self.partition.arrival = value

    # -- helpers -------------------------------------------------------------------------
    def event(
        self,
        level: str,
        kind: str,
        message: str,
        vehicle: int | None = None,
        echo: bool | None = None,
    ) -> None:
        """Log an event; warnings, errors and milestones are also printed unless ``echo`` is False."""
        self.log.event(FleetEvent(self.clock.now(), level, kind, message, vehicle))
        if echo is None:
            echo = level in ("warning", "error") or kind in (
                "phase",
                "phase2_start",
                "complete",
                "vehicle_dropped",
            )
        if echo:
            who = f"vehicle {vehicle}: " if vehicle is not None else ""
            self.progress.message(f"{who}{message}")

    def _milestone(self, time: float, level: str, kind: str, message: str) -> None:
        self.event(level, kind, message)

    def positions(self) -> NDArray[np.float64]:
        """Mission-frame [north, east] of the active vehicles, moved onto the domain, shape (N, 2)."""
        rows = []
        for v in self.active:
            t = self.fleet.telemetry(v)
            assert t is not None  # pre-flight waited for every vehicle's position
            rows.append((t.north, t.east))
        return self.model.domain.nearest(np.asarray(rows, dtype=np.float64).reshape(-1, 2))

    def send_targets(self, targets: NDArray[np.float64]) -> None:
        """Geofence-check every target, then hand it to the streaming loop."""
        inside = self.model.domain.contains(targets)
        if not np.all(inside):
            bad = int(np.flatnonzero(~inside)[0])
            raise GeofenceViolation(
                f"planner target {targets[bad].tolist()} for vehicle {self.active[bad]} "
                "lies outside the domain"
            )
        for v, (n, e) in zip(self.active, targets, strict=True):
            self.fleet.set_target(Setpoint(v, float(n), float(e), -self.altitude[v]))

    # -- phases ----------------------------------------------------------------------------
    async def fly(self, connect_timeout: float) -> None:
        """Pre-flight, launch, start formation, EC iterations, end action."""
        # Each vehicle is asked for the link's telemetry as soon as it is heard: at 200 vehicles
        # PX4's default streams are most of what the pre-flight would otherwise decode.
        configuring = asyncio.ensure_future(self.ops.configure(self.active))
        try:
            await self.fleet.wait_connected(connect_timeout)
        except BaseException:
            configuring.cancel()
            raise
        self.event("info", "preflight", "all vehicles heartbeating with position, home and origin")
        self.log.autopilots({v: self.fleet.state(v).autopilot.name for v in self.active})
        await configuring
        if self.spec.flight.upload_fence:
            margin = fence_margin(self.spec.flight.arrival_tolerance, self.spec.sim)
            homes = [
                self.fleet.frame.from_geodetic(home.geodetic)[:2]
                for home in (self.fleet.state(v).home for v in self.active)
                if home is not None
            ]
            area = self.model.domain.polygon
            vertices = area_fence(area, margin, self.fleet.frame, homes)
            exclusions, vanished = hole_fences(area, margin, self.fleet.frame)
            await upload_area_fence(
                self.fleet, self.active, vertices, self.event, exclusions, vanished
            )
        self.account.launched.update(self.active)
        # A resumed mission finds vehicles still flying (or holding after the offboard-loss
        # failsafe): those only go back into offboard.
        flying = [v for v in self.active if self.resume is not None and self.in_air(v)]
        failed = await self.ops.launch([v for v in self.active if v not in flying])
        failed += await self.ops.reengage(flying)
        self.account.flown.update(v for v in self.active if v not in failed)
        self.partition.drop(failed, f"could not be launched{self.fleet.signing_hint()}")
        await self.fly_formation()
        await self.ec_loop()
        await self.end()

    def in_air(self, vehicle: int) -> bool:
        """Armed and not on the ground, by the latest telemetry."""
        t = self.fleet.telemetry(vehicle)
        return t is not None and t.armed and t.landed_state != "ON_GROUND"

    async def fly_formation(self) -> None:
        """Fly every vehicle to its start point: its spawn position, moved into the domain if needed.

        A resumed mission's start is the last logged targets (where the dead controller sent
        the vehicles); a vehicle without one starts where it is.
        """
        start = self.positions()
        if self.resume is not None:
            last = self.resume.targets
            start = np.array(
                [last.get(v, tuple(p)) for v, p in zip(self.active, start, strict=True)],
                dtype=np.float64,
            ).reshape(-1, 2)
        self.send_targets(start)
        self.arrival = await self.ops.wait_arrival(
            self.active, start, self.spec.flight.step_timeout
        )
        self.event("info", "formation", f"{len(self.active)} vehicles at the start formation")

    def velocities(self) -> NDArray[np.float64]:
        """Mission-frame [v_north, v_east] of the active vehicles, shape (N, 2), m/s."""
        rows = []
        for v in self.active:
            t = self.fleet.telemetry(v)
            assert t is not None
            rows.append((t.v_north, t.v_east))
        return np.asarray(rows, dtype=np.float64).reshape(-1, 2)

    def send_tracks(self, trajectory: Trajectory, vehicles: list[int]) -> None:
        """Geofence-check every sample of the fleet's reference and every leg between two
        samples, then stream each vehicle's track."""
        domain = self.model.domain
        inside = domain.distance_outside(trajectory.positions.reshape(-1, 2))
        # The references are held inside the domain (its half-planes, or its in-area paths
        # around the holes): beyond round-off, a bug.
        if np.any(inside > 1e-6):
            k = int(np.argmax(inside))
            bad = trajectory.positions.reshape(-1, 2)[k]
            raise GeofenceViolation(
                f"reference {bad.tolist()} for vehicle {vehicles[k % len(vehicles)]} "
                "lies outside the domain"
            )
        if not domain.is_convex:  # on a convex domain two inside samples bound an inside leg
            self._check_legs(domain, trajectory, vehicles)
        times = tuple(float(t) for t in trajectory.times)
        for i, v in enumerate(vehicles):
            if v not in self.active:
                continue
            down = -self.altitude[v]
            p, vel = trajectory.positions[:, i], trajectory.velocities[:, i]
            points = tuple(
                (float(n), float(e), down, float(vn), float(ve), 0.0)
                for (n, e), (vn, ve) in zip(p.tolist(), vel.tolist(), strict=True)
            )
            self.fleet.set_track(Track(v, times, points))
        self._end_hover()
        self.settled_at = trajectory.rest_time() + SETTLE_TIME

    @staticmethod
    def _check_legs(domain: Domain, trajectory: Trajectory, vehicles: list[int]) -> None:
        """GeofenceViolation if a leg between two samples of the reference leaves ``domain``.

        Only a leg longer than its ends' distance to the walls can cross one: those few are
        checked against the domain grown by the samples' round-off tolerance (1e-6 m).
        """
        a = trajectory.positions[:-1].reshape(-1, 2)
        b = trajectory.positions[1:].reshape(-1, 2)
        walls = domain.polygon.boundary
        points = shapely.points(trajectory.positions.reshape(-1, 2))
        near = np.asarray(shapely.distance(walls, points), dtype=np.float64)
        count = trajectory.positions.shape[1]  # the samples of one time, one per vehicle
        room = np.minimum(near[:-count], near[count:])
        close = np.flatnonzero(np.hypot(*(b - a).T) >= room)
        if not close.size:
            return
        legs = shapely.linestrings(np.stack([a[close], b[close]], axis=1))
        crossing = ~shapely.covers(_grown(domain), legs)
        if np.any(crossing):
            k = int(close[np.argmax(crossing)])
            raise GeofenceViolation(
                f"reference leg {a[k].tolist()} -> {b[k].tolist()} for vehicle "
                f"{vehicles[k % len(vehicles)]} leaves the domain"
            )

    async def ec_loop(self) -> None:
        """EC iterations (paper, Algorithm EC) until Phase II converges or max_iterations."""
        self.started_at = self.clock.now()
        if self.model.planner.asynchronous:
            await self.ec_rounds()
            return
        x = self.positions()
        # A resumed mission continues the count (k iterations already flown).
        for i in range(self.spec.planner.max_iterations - self.model.planner.k):
            batch = await self.collect(at_start=i == 0)
            points = np.array([(r.north, r.east) for r in batch], dtype=np.float64).reshape(-1, 2)
            values = np.array([r.value for r in batch], dtype=np.float64)
            vehicles = list(self.active)
            # Estimation, planning, the leg to the targets and the partition to log run off the
            # event loop so setpoints and heartbeats keep flowing.
            timeout = self.spec.flight.step_timeout
            plan, record, cells, posterior, leg = await self.think(
                x, vehicles, points, values, leg=(self.clock.now(), timeout)
            )
            self.record(plan, record, batch, cells, posterior)
            if plan.complete:
                self.finished_at = self.clock.now()
                return
            assert leg is not None
            # The fleet hovered where the leg starts while it was planned: it starts now. Streamed
            # at the times it was planned for, a slow step's leg was already over, and each
            # vehicle was sent straight to its target, off its reference and its separation.
            late = self.clock.now() - float(leg.times[0])
            if late > 0.0:
                leg = Trajectory(leg.times + late, leg.positions, leg.velocities)
            # The vehicles fly the leg's references (kept apart as in simulate) and arrive
            # where they come to rest: on their targets, or held short by a neighbour.
            self.send_tracks(leg, vehicles)
            duration = float(leg.times[-1] - leg.times[0])
            self.arrival = await self.ops.wait_arrival(
                vehicles, leg.positions[-1], max(timeout, duration + 1.0)
            )
            await self.partition.review()
            new_x = self.positions()
            both = [i for i, v in enumerate(self.active) if v in vehicles]  # rejoined: appended
            self.core.travelled(x[[vehicles.index(self.active[i]) for i in both]], new_x[both])
            x = new_x
        self.event(
            "warning",
            "max_iterations",
            f"stopped after {self.spec.planner.max_iterations} iterations",
        )

    async def ec_rounds(self) -> None:
        """Asynchronous EC (the ``info`` planner): a planning round every ``plan_period``.

        Each round feeds the readings taken since the last one (the first: one per vehicle at
        the start formation, see :meth:`collect`), plans with the fleet in
        flight (telemetry positions and velocities, the goals flown to) and streams the
        fleet's new reference trajectories, without waiting for any vehicle to arrive. The
        partition's bookkeeping (batteries, restarts, lost vehicles) runs between rounds; a
        vehicle that rejoins starts its goal where it is.
        """
        period = self.spec.planner.plan_period
        goals = dict(zip(self.active, self.positions().tolist(), strict=True))
        x_before, v_before = self.positions(), list(self.active)
        next_round = self.clock.now()
        for i in range(self.spec.planner.max_iterations - self.model.planner.k):
            await self.clock.sleep_until(next_round)
            if i == 0:  # one reading per vehicle at the start formation; the rounds start then
                batch = await self.collect(at_start=True)
                next_round = self.clock.now()
            else:
                batch = self.drain()
            points = np.array([(r.north, r.east) for r in batch], dtype=np.float64).reshape(-1, 2)
            values = np.array([r.value for r in batch], dtype=np.float64)
            vehicles = list(self.active)
            x, v = self.positions(), self.velocities()
            g = np.array(
                [goals.get(sid, p) for sid, p in zip(vehicles, x.tolist(), strict=True)],
                dtype=np.float64,
            ).reshape(-1, 2)
            flight = (v, g, self.clock.now())
            plan, record, cells, posterior, trajectory = await self.think(
                x, vehicles, points, values, flight
            )
            self.record(plan, record, batch, cells, posterior)
            self.core.travelled(
                x_before[[v_before.index(sid) for sid in vehicles if sid in v_before]],
                x[[i for i, sid in enumerate(vehicles) if sid in v_before]],
            )
            x_before, v_before = x, vehicles
            if plan.complete:
                self.finished_at = self.clock.now()
                return
            assert trajectory is not None
            self.send_tracks(trajectory, vehicles)
            goals = dict(zip(vehicles, plan.targets.tolist(), strict=True))
            await self.partition.review()
            next_round = max(next_round + period, self.clock.now())
        self.event(
            "warning",
            "max_iterations",
            f"stopped after {self.spec.planner.max_iterations} iterations",
        )

    def drain(self) -> list[Reading]:
        """Every reading of the active vehicles since the last call (continuous sampling)."""
        for r in self.fleet.drain_readings():
            if r.vehicle in self.pending:
                self.pending[r.vehicle].append(r)
        batch = [r for v in self.active for r in self.pending[v]]
        for v in self.pending:
            self.pending[v] = []
        return self._in_flight(batch)

    def _in_flight(self, batch: list[Reading]) -> list[Reading]:
        """The readings of ``batch`` (continuous sampling) not taken while hovering for a leg.

        A vehicle that has settled on the end of its reference (:data:`SETTLE_TIME` after the
        references came to rest, or from the start formation) and waits for its next one reads
        the same point over and over: as ``ecfleet simulate``, which flies a leg only that long
        past its end, those readings stay out of the estimate (they are logged, as every one).
        Fed to it, they made a slow planning step slower: on a loaded machine at speed-up 10 a
        paper mission's iterations grew from 26 s to 175 s of vehicle time on 27,620 readings
        (1,488 idle), until every battery ran out.
        """
        self._end_hover()  # still hovering: the readings from now count from the next leg
        hovered, self.hovered = self.hovered, []
        if not hovered:
            return batch
        return [r for r in batch if not any(a < r.received <= b for a, b in hovered)]

    def _end_hover(self) -> None:
        """Close the span the fleet has hovered in since it settled, if it has (to now)."""
        now = self.clock.now()
        if now > self.settled_at:
            self.hovered.append((self.settled_at, now))
            self.settled_at = now

    async def collect(self, *, at_start: bool = False) -> list[Reading]:
        """This iteration's readings, each tagged with the telemetry position it was taken at.

        ``arrival``: per vehicle, the first reading received after it arrived (the paper's
        measurement at the reached point). ``continuous``: every reading since the last call.
        ``at_start`` (the first EC iteration, either sampling): one reading per vehicle at the
        start formation, as ``ecfleet simulate`` starts; the readings taken on the ground, in
        the climb and on the way to the formation are not the mission's.
        """
        continuous = self.spec.flight.sampling == "continuous" and not at_start
        rate = self.spec.truth.sensor_rate_hz if self.spec.truth else SENSOR_RATE_HZ
        deadline = self.clock.now() + 3.0 / rate + 2.0
        chosen: dict[int, Reading] = {}
        while True:
            for r in self.fleet.drain_readings():
                if r.vehicle in self.pending:
                    self.pending[r.vehicle].append(r)
            expired = self.clock.now() >= deadline
            if continuous:
                batch = [r for v in self.active for r in self.pending[v]]
                if batch or expired:
                    batch = self._in_flight(batch)
                    break
            else:
                for v in self.active:
                    after = [r for r in self.pending[v] if r.received >= self.arrival.get(v, 0.0)]
                    if v not in chosen and after:
                        chosen[v] = after[0]
                waiting = [v for v in self.active if v not in chosen and not self.fleet.is_lost(v)]
                if not waiting or expired:
                    batch = [chosen[v] for v in self.active if v in chosen]
                    break
            await self.clock.sleep(self.ops.poll_interval)
        for v in self.pending:
            self.pending[v] = []
        if at_start:  # the fleet hovers at the start formation until its first leg
            self.settled_at = min(self.settled_at, self.clock.now())
        return batch

    async def bring_back(self) -> None:
        """Take the core back from the worker (if any), for the summary.

        If the worker cannot hand it back, the failure is logged and the summary is that of
        the state the mission started from.
        """
        worker, self.worker = self.worker, None
        if worker is None:
            return
        try:
            core, self.rng = await worker.fetch()
        except WorkerFailed as exc:
            self.event("error", "ec_worker", str(exc))
            return
        core.distance = self.core.distance  # flown distance is added up here, from telemetry
        self.core = core

    async def think(
        self,
        x: NDArray[np.float64],
        vehicles: list[int],
        points: NDArray[np.float64],
        values: NDArray[np.float64],
        flight: InFlight | None = None,
        leg: Leg | None = None,
    ) -> Thought:
        """One EC iteration (see :func:`ecworker.think`) off the event loop: in the worker or offloaded."""
        self.readings += points.shape[0]
        if self.worker is not None:
            return await self.worker.iterate(x, vehicles, points, values, flight, leg)
        assert self.offload is not None
        thought: Thought = await self.offload(
            partial(think, self.core, self.rng, x, vehicles, points, values, flight, leg)
        )
        return thought

    def record(
        self,
        plan: Plan,
        record: IterationRecord,
        batch: list[Reading],
        cells: list[Any],
        posterior: tuple[NDArray[np.float64], NDArray[np.float64]] | None,
    ) -> None:
        """Log and print one iteration."""
        measurements = [(r.vehicle, np.array((r.north, r.east)), r.value) for r in batch]
        self.logger.record(
            self.clock.now(),
            record,
            measurements,
            reassigned=plan.reassigned,
            cells=cells,
            posterior=posterior,
        )
        self.progress.iteration(
            k=plan.k,
            phase=plan.phase,
            a=plan.a,
            max_variance=plan.max_variance,
            estimated_cost=plan.estimated_cost,
            healthy=len([v for v in self.active if not self.fleet.is_lost(v)]),
            total=len(self.spec.vehicle_ids),
            readings=record.measurements,
            battery=self.battery.lowest(self.active),
            mission_time=(
                self.clock.now() - self.started_at if self.started_at is not None else None
            ),
            prior=record.prior,
        )

    # -- the end ---------------------------------------------------------------------------
    async def end(self) -> None:
        """The end action for every vehicle the mission armed and can still reach."""
        action = self.spec.flight.end_action
        reachable = [v for v in self.account.airborne() if not self.fleet.is_lost(v)]
        homing = [v for v in reachable if v in self.account.sent_home]
        await self.ops.finish([v for v in reachable if v not in homing], action)
        await self.ops.wait_down(homing)
        self.log_final_state()

    async def safe_stop(self, reason: str) -> None:
        """After an error or interrupt: hold, then the end action, for every armed vehicle; never raises."""
        flying = self.account.airborne()
        action = self.spec.flight.end_action
        then = f"; holding, then {action}: vehicles {flying}" if flying else ""
        # The command line prints the error itself; say more only when vehicles must come down.
        self.event("error", "abort", f"mission stopped: {reason}{then}", echo=bool(flying))
        await self.ops.safe_stop(flying, action)
        self.log_final_state()

    def log_final_state(self) -> None:
        """Log every vehicle's latest telemetry, so the log ends with the state the mission ended in."""
        for v in self.spec.vehicle_ids:
            t = self.fleet.telemetry(v)
            if t is not None:
                self.log.telemetry(t)

    async def summary(
        self,
        wall0: float,
        log_path: Path,
        late_fraction: float,
        reference: ReferenceFn | None,
        error: BaseException | None,
    ) -> dict[str, Any]:
        """The final summary: the EC summary of ``ecfleet simulate`` plus fleet figures and vehicle states.

        The scoring (the best-known cost: a multi-start Lloyd on a fine grid the first time a
        scenario is seen) runs in a thread, so the link keeps streaming and heartbeating.
        """
        known = [v for v in self.active if self.fleet.telemetry(v) is not None]
        x = self.positions() if known == self.active and known else np.zeros((0, 2))
        # Without one iteration there is no estimate and no coverage to score: none is given.
        flown = self.core.last is not None
        truth = truth_field(self.spec.truth) if flown and self.spec.truth is not None else None
        finished = self.finished_at is not None and self.started_at is not None
        monitor = self.observer.separation if self.observer is not None else None
        scored = await asyncio.to_thread(self.core.summary, x, truth, reference if flown else None)
        out = scored.with_flight(
            mission_time=(self.finished_at - self.started_at)  # type: ignore[operator]
            if finished
            else None,
            readings=self.readings,
            min_separation=monitor.closest if monitor is not None else None,
        ).as_dict()
        final = self.account.final_states()
        out |= {
            "wall_s": time.perf_counter() - wall0,
            "vehicles_lost": sorted(self.account.dropped),
            "vehicles": final,
            "vehicles_not_down": self.account.not_down(final),
            "late_setpoint_fraction": late_fraction,
            # Packets refused by the trust boundary or the signature checks, per reason.
            "packets_dropped": {k: n for k, n in self.fleet.stats.dropped.items() if n},
            "battery": self.battery.final(),
            "log_path": str(log_path),
            "error": None if error is None else abort_reason(error),
        }
        return out
