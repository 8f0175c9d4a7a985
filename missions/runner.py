"""`ecfleet mission run`: the EC algorithm flown over MAVLink, logged to MCAP."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray

from ecfleet.coverage.polygons import voronoi_cells
from ecfleet.fleet.gcs.link import Fleet, FleetConfig, VehicleEndpoint
from ecfleet.fleet.gcs.records import FleetEvent, Reading, Setpoint
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.frames import Geodetic
from ecfleet.missions.config import MissionSpec, truth_field
from ecfleet.missions.fleetlog import LoggingObserver
from ecfleet.missions.flight import FlightOps
from ecfleet.missions.planner import Plan
from ecfleet.missions.progress import Progress
from ecfleet.missions.reference import best_known
from ecfleet.missions.setup import MissionModel, build_model


class MissionAborted(Exception):
    """The mission stopped early for a reason the operator must know (too few vehicles left, ...)."""

    exit_code = 1


class GeofenceViolation(Exception):
    """The planner produced a target outside the domain: a bug. The mission stops safely."""

    exit_code = 3


def fleet_config(spec: MissionSpec) -> FleetConfig:
    """The fleet link's configuration for a mission (endpoints, mission origin)."""
    endpoints = tuple(
        VehicleEndpoint(sid, spec.vehicles.host, port)
        for sid, port in zip(spec.vehicle_ids, spec.ports, strict=True)
    )
    return FleetConfig(vehicles=endpoints, origin=Geodetic(*spec.origin))


async def run_mission(
    spec: MissionSpec,
    *,
    out_dir: Path,
    clock: ScaledClock,
    rng: np.random.Generator,
    progress: Progress,
    estimator_kind: str | None = None,
    connect_timeout: float = 30.0,
) -> dict[str, Any]:
    """Fly ``spec`` with the EC algorithm and return the final summary (``out_dir`` must exist).

    Pre-flight checks, arm, take off to distinct altitudes, start offboard, fly to the
    start formation, run EC iterations until Phase II converges, then the end action.
    Ctrl-C or any error: every vehicle is told to hold, then the end action (land or
    return); the log is always finished. Everything goes to ``out_dir/mission.mcap``.
    """
    from ecfleet.logs.writer import MissionLog

    model = build_model(spec, estimator_kind)
    config = spec.to_dict()
    config["estimator"]["kind"] = estimator_kind or spec.estimator.kind
    config["run"] = {"kind": "mission", "speedup": clock.speedup}
    log_path = out_dir / "mission.mcap"
    wall0 = time.perf_counter()
    with MissionLog(log_path, config, start_time_ns=time.time_ns()) as log:
        observer = LoggingObserver(log, progress)
        async with Fleet(fleet_config(spec), clock, observer) as fleet:
            mission = ECMission(spec, model, fleet, log, clock, rng, progress)
            try:
                await fleet.wait_connected(connect_timeout)
                mission.event(
                    "info", "preflight", "all vehicles heartbeating with position, home and origin"
                )
                await mission.ops.launch(mission.active)
                await mission.fly_formation()
                await mission.ec_loop()
                await mission.ops.finish(mission.live(), spec.flight.end_action)
                mission.log_final_state()
            except BaseException as exc:
                task = asyncio.current_task()
                if isinstance(exc, asyncio.CancelledError) and task is not None:
                    task.uncancel()  # let the bounded safe stop run to completion
                reason = (
                    "interrupted"
                    if isinstance(exc, (asyncio.CancelledError, KeyboardInterrupt))
                    else str(exc)
                )
                flying = mission.flying()
                then = (
                    f"; holding, then {spec.flight.end_action}: vehicles {flying}" if flying else ""
                )
                # The command line prints the error itself; say more only when vehicles must come down.
                mission.event(
                    "error", "abort", f"mission stopped: {reason}{then}", echo=bool(flying)
                )
                await mission.ops.safe_stop(flying, spec.flight.end_action)
                mission.log_final_state()
                raise
            finally:
                progress.close()
            summary = mission.summary(wall0, log_path, fleet.stats.late_fraction)
        log.summary(summary)
    return summary


class ECMission:
    """State of one EC mission over the fleet link (active vehicles, positions, readings)."""

    def __init__(
        self,
        spec: MissionSpec,
        model: MissionModel,
        fleet: Fleet,
        log: Any,
        clock: ScaledClock,
        rng: np.random.Generator,
        progress: Progress,
    ) -> None:
        self.spec, self.model, self.fleet, self.log = spec, model, fleet, log
        self.clock, self.rng, self.progress = clock, rng, progress
        self.active: list[int] = list(spec.vehicle_ids)
        self.altitude = {
            v: spec.flight.altitude + i * spec.flight.altitude_step
            for i, v in enumerate(spec.vehicle_ids)
        }
        self.ops = FlightOps(fleet, clock, self.altitude, spec.flight.arrival_tolerance, self.event)
        self.pending: dict[int, list[Reading]] = {v: [] for v in self.active}
        self.lost: list[int] = []
        self.distance = 0.0
        self.last_plan: Plan | None = None
        self.arrival: dict[int, float] = {}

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
            echo = level in ("warning", "error") or kind in ("phase", "complete", "vehicle_dropped")
        if echo:
            self.progress.message(message)

    def live(self) -> list[int]:
        return [v for v in self.active if not self.fleet.is_lost(v)]

    def flying(self) -> list[int]:
        """Live vehicles that are armed or off the ground: the ones a safe stop must bring down."""
        out = []
        for v in self.live():
            t = self.fleet.telemetry(v)
            if t is not None and (t.armed or t.landed_state not in ("ON_GROUND", "UNDEFINED")):
                out.append(v)
        return out

    def log_final_state(self) -> None:
        """Log every vehicle's latest telemetry, so the log ends with the state the mission ended in."""
        for v in self.spec.vehicle_ids:
            t = self.fleet.telemetry(v)
            if t is not None:
                self.log.telemetry(t)

    def positions(self) -> NDArray[np.float64]:
        """Mission-frame [north, east] of the active vehicles, shape (N, 2)."""
        rows = []
        for v in self.active:
            t = self.fleet.telemetry(v)
            assert t is not None
            rows.append((t.north, t.east))
        return np.asarray(rows, dtype=np.float64)

    def _to_domain(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Points moved onto the domain where telemetry puts them slightly outside."""
        out = points.copy()
        poly = self.model.domain.polygon
        for i, p in enumerate(points):
            if not self.model.domain.contains(p[None, :])[0]:
                q = shapely.ops.nearest_points(poly, shapely.Point(p))[0]
                out[i] = (q.x, q.y)
        return out

    def send_targets(self, targets: NDArray[np.float64]) -> None:
        """Geofence-check every target, then hand it to the streaming loop."""
        inside = self.model.domain.contains(targets)
        if not np.all(inside):
            bad = int(np.flatnonzero(~inside)[0])
            raise GeofenceViolation(
                f"planner target {targets[bad].tolist()} for vehicle {self.active[bad]} lies outside the domain"
            )
        for v, (n, e) in zip(self.active, targets, strict=True):
            self.fleet.set_target(Setpoint(v, float(n), float(e), -self.altitude[v]))

    # -- phases ----------------------------------------------------------------------------
    async def fly_formation(self) -> None:
        """Fly every vehicle to its start point: its spawn position, moved into the domain if needed."""
        start = self._to_domain(self.positions())
        self.send_targets(start)
        self.arrival = await self.ops.wait_arrival(
            self.active, start, self.spec.flight.step_timeout
        )
        self.event("info", "formation", f"{len(self.active)} vehicles at the start formation")

    async def ec_loop(self) -> None:
        """EC iterations (paper, Algorithm EC) until Phase II converges or max_iterations."""
        x = self._to_domain(self.positions())
        for _ in range(self.spec.planner.max_iterations):
            points, values, vids = await self.collect()
            now = self.clock.now()
            for vid, p, y in zip(vids, points, values, strict=True):
                self.log.measurement(now, self.model.planner.k + 1, vid, p, float(y))
            # Estimation and planning run off the event loop so setpoints and heartbeats keep flowing.
            plan, cells = await asyncio.to_thread(self._think, x, points, values)
            self.record(plan, x, cells)
            if plan.complete:
                self.event("info", "complete", f"phase II converged at iteration {plan.k}")
                return
            self.send_targets(plan.targets)
            self.arrival = await self.ops.wait_arrival(
                self.active, plan.targets, self.spec.flight.step_timeout
            )
            before = list(self.active)
            self.drop_lost(await self.ops.reengage(self.active))
            new_x = self._to_domain(self.positions())
            keep = [i for i, v in enumerate(before) if v in self.active]
            self.distance += float(np.linalg.norm(new_x - x[keep], axis=1).sum())
            x = new_x
        self.event(
            "warning",
            "max_iterations",
            f"stopped after {self.spec.planner.max_iterations} iterations",
        )

    def drop_lost(self, uncontrollable: Sequence[int] = ()) -> None:
        """Remove lost (or uncontrollable) vehicles from the partition; abort below the minimum."""
        lost_now = [v for v in self.active if self.fleet.is_lost(v) or v in uncontrollable]
        for v in lost_now:
            self.active.remove(v)
            self.lost.append(v)
            why = "lost" if self.fleet.is_lost(v) else "out of offboard control"
            self.event(
                "warning",
                "vehicle_dropped",
                f"vehicle {v} {why}; {len(self.active)} vehicles cover the domain",
                vehicle=v,
            )
        if len(self.active) < self.spec.flight.min_vehicles:
            raise MissionAborted(
                f"only {len(self.active)} vehicles left, below mission.min_vehicles = {self.spec.flight.min_vehicles}"
            )

    async def collect(self) -> tuple[NDArray[np.float64], NDArray[np.float64], list[int]]:
        """This iteration's measurements: (points (b, 2), values (b,), vehicle ids).

        ``arrival``: per vehicle, the first reading received after it arrived (the paper's
        measurement at the reached point). ``continuous``: every reading since the last call.
        Each reading's point is the telemetry position it was tagged with.
        """
        continuous = self.spec.flight.sampling == "continuous"
        rate = self.spec.truth.sensor_rate_hz if self.spec.truth else 5.0
        deadline = self.clock.now() + 3.0 / rate + 2.0
        chosen: dict[int, Reading] = {}
        while True:
            for r in self.fleet.drain_readings():
                if r.vehicle in self.pending:
                    self.pending[r.vehicle].append(r)
            if continuous:
                batch = [r for v in self.active for r in self.pending[v]]
                if batch or self.clock.now() >= deadline:
                    for v in self.pending:
                        self.pending[v] = []
                    break
            else:
                for v in self.active:
                    if v not in chosen:
                        after = [
                            r for r in self.pending[v] if r.received >= self.arrival.get(v, 0.0)
                        ]
                        if after:
                            chosen[v] = after[0]
                waiting = [v for v in self.live() if v not in chosen]
                if not waiting or self.clock.now() >= deadline:
                    for v in self.pending:
                        self.pending[v] = []
                    batch = [chosen[v] for v in self.active if v in chosen]
                    break
            await self.clock.sleep(self.ops.poll_interval)
        points = np.array([(r.north, r.east) for r in batch], dtype=np.float64).reshape(-1, 2)
        values = np.array([r.value for r in batch], dtype=np.float64)
        return points, values, [r.vehicle for r in batch]

    def _think(
        self, x: NDArray[np.float64], points: NDArray[np.float64], values: NDArray[np.float64]
    ) -> tuple[Plan, list[Any]]:
        """Estimate update (eqs. Esmu, Varmu), the planner's decision and the partition to log."""
        self.model.estimator.update(points, values)
        plan = self.model.planner.plan(x, self.rng)
        return plan, voronoi_cells(self.model.domain, x)

    def record(self, plan: Plan, x: NDArray[np.float64], cells: list[Any]) -> None:
        """Log and print one iteration."""
        now = self.clock.now()
        est = self.model.estimator
        if self.last_plan is not None and plan.phase != self.last_plan.phase:
            self.event(
                "info", "phase", f"phase II started at iteration {plan.k} (a = {plan.a:.3f})"
            )
        self.last_plan = plan
        self.log.iteration(
            now,
            k=plan.k,
            phase=plan.phase,
            a=plan.a,
            max_variance=plan.max_variance,
            mean_variance=plan.mean_variance,
            min_variance=plan.min_variance,
            estimated_cost=plan.estimated_cost,
            vehicles=list(self.active),
            positions=x,
            targets=plan.targets,
            measurements=est.n_measurements_,
        )
        interval = int(self.spec.log.get("estimate_interval", 1))
        if plan.k == 1 or plan.k % interval == 0 or plan.complete:
            self.log.estimate(now, plan.k, self.model.grid, est.mean_, est.variance_)
        self.log.partition(now, plan.k, list(self.active), cells)
        self.progress.iteration(
            k=plan.k,
            phase=plan.phase,
            a=plan.a,
            max_variance=plan.max_variance,
            estimated_cost=plan.estimated_cost,
            healthy=len(self.live()),
            total=len(self.spec.vehicle_ids),
            readings=est.n_measurements_,
        )

    def summary(self, wall0: float, log_path: Path, late_fraction: float) -> dict[str, Any]:
        """The final summary: ``ecfleet simulate --json`` keys plus fleet figures."""
        est, plan = self.model.estimator, self.last_plan
        x = self._to_domain(self.positions()) if self.active else np.zeros((0, 2))
        out: dict[str, Any] = {
            "iterations_to_phase2": self.model.planner.switched_at,
            "iterations_total": plan.k if plan else 0,
            "measurements": est.n_measurements_,
            "coverage_cost_ratio": None,
            "rmse": None,
            "max_variance": float(est.max_variance_),
            "distance_travelled": self.distance,
            "final_cost": None,
            "best_known_cost": None,
            "final_positions": x.tolist(),
            "completed": bool(plan and plan.complete),
        }
        if self.spec.truth is not None and len(x):
            field_fn = truth_field(self.spec.truth)
            ref = best_known(self.model.domain, field_fn, len(x))
            truth = field_fn(self.model.grid.points)
            err2 = self.model.grid.integrate((est.mean_ - truth) ** 2) / self.model.domain.area
            out |= {
                "final_cost": ref.cost_of(x),
                "best_known_cost": ref.cost,
                "coverage_cost_ratio": ref.cost_of(x) / ref.cost,
                "rmse": float(np.sqrt(err2)),
            }
        out |= {
            "wall_s": time.perf_counter() - wall0,
            "vehicles_lost": sorted(self.lost),
            "late_setpoint_fraction": late_fraction,
            "log_path": str(log_path),
        }
        return out
