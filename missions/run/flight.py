"""Fleet-wide flight operations for a mission: launch, arrival waits, end actions, safe stop."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from ecfleet.fleet.gcs.autopilot import is_position_control
from ecfleet.fleet.gcs.link import Fleet
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.errors import FleetError, LinkTimeout
from ecfleet.records import Setpoint, Telemetry

EventSink = Callable[..., None]

# A vehicle has arrived when it is at rest within the tolerance: no farther from its target,
# and slower than the tolerance per REST_TIME. Position alone counts a vehicle that passes
# through its target at speed (one that leads its reference in the braking, or overshoots):
# at 10 Hz telemetry a pass at 3 m/s lands a sample inside a 5 cm tolerance one time in three,
# and the reading taken after it is then a metre beyond the target.
REST_TIME = 1.0  # s


class FlightOps:
    """Arm, take off, start offboard and land many vehicles at once, every wait bounded.

    Parameters
    ----------
    fleet : Fleet
    clock : ScaledClock
    altitude : dict[int, float]
        Flight altitude of each vehicle, metres above the origin (distinct per vehicle, so
        crossing paths cannot collide).
    tolerance : float
        Arrival tolerance, metres (3-D distance to the target): a vehicle has arrived when it
        is within it and at rest (slower than ``tolerance / REST_TIME``).
    event : callable
        ``event(level, kind, message, vehicle=None)`` sink for the mission log.
    """

    def __init__(
        self,
        fleet: Fleet,
        clock: ScaledClock,
        altitude: dict[int, float],
        tolerance: float,
        event: EventSink,
    ) -> None:
        self.fleet, self.clock, self.altitude = fleet, clock, altitude
        self.tolerance, self.event = tolerance, event
        # Poll often in sim time but never more than ~100 times per real second.
        self.poll_interval = max(0.05, 0.01 * clock.speedup)

    async def configure(self, vehicles: list[int]) -> None:
        """Ask every vehicle for the telemetry the link reads, all at once (see ``fleet/gcs/rates.py``).

        A stream a vehicle refuses is a warning, not a failure: it keeps streaming at its own rate.
        """
        refused = await asyncio.gather(*(self.fleet.configure_telemetry(v) for v in vehicles))
        for v, problems in zip(vehicles, refused, strict=True):
            if problems:
                self.event(
                    "warning", "telemetry_rates", f"stream rates refused: {'; '.join(problems)}", v
                )
        rate = self.fleet.config.position_rate_hz
        ok = sum(not p for p in refused)
        self.event(
            "info",
            "telemetry_rates",
            f"{ok} of {len(vehicles)} vehicles stream position at {rate:g} Hz, unread streams off",
        )

    async def launch(self, vehicles: list[int]) -> list[int]:
        """Arm, take off to each vehicle's altitude and start offboard, all vehicles at once.

        Returns
        -------
        list of int
            The vehicles that failed (each failure is logged as an error naming its cause).
        """
        failed: list[int] = []

        async def one(v: int) -> None:
            try:
                await self._launch_one(v)
            except FleetError as exc:
                self.event("error", "takeoff", f"launch failed: {exc}", v)
                failed.append(v)

        await asyncio.gather(*(one(v) for v in vehicles))
        ok = len(vehicles) - len(failed)
        self.event("info", "takeoff", f"{ok} vehicles airborne in offboard")
        return sorted(failed)

    async def _launch_one(self, v: int) -> None:
        alt = self.altitude[v]
        await self.fleet.arm(v)
        await self.fleet.takeoff(v, alt)
        await self._wait(
            lambda: self._up(v) >= alt - self.tolerance,
            30.0 + 3.0 * alt,
            f"vehicle {v} to reach {alt:g} m",
            v,
        )
        t = self.fleet.telemetry(v)
        assert t is not None
        await self.fleet.start_offboard(Setpoint(v, t.north, t.east, -alt))

    def _up(self, v: int) -> float:
        t = self.fleet.telemetry(v)
        return -t.down if t is not None else float("-inf")

    async def _wait(
        self, predicate: Callable[[], bool], timeout: float, what: str, vehicle: int | None
    ) -> None:
        deadline = self.clock.now() + timeout
        while not predicate():
            if self.clock.now() >= deadline:
                raise LinkTimeout(what, timeout, vehicle)
            await self.clock.sleep(self.poll_interval)

    async def wait_arrival(
        self, vehicles: list[int], targets: NDArray[np.float64], timeout: float
    ) -> dict[int, float]:
        """Wait until every live vehicle is at rest within tolerance of its target, or ``timeout``.

        Returns
        -------
        dict
            Controller time at which each vehicle arrived (or the timeout, for those that did not).
        """
        start = self.clock.now()
        arrived: dict[int, float] = {}
        goal = {
            v: (float(n), float(e), -self.altitude[v])
            for v, (n, e) in zip(vehicles, targets, strict=True)
        }
        while True:
            now = self.clock.now()
            for v in vehicles:
                if v in arrived or self.fleet.is_lost(v):
                    continue
                t = self.fleet.telemetry(v)
                if t is None:
                    continue
                # A vehicle that fell out of OFFBOARD holds where it is: stop waiting for it.
                if not is_position_control(t.mode) or self._settled(t, goal[v]):
                    arrived[v] = now
            waiting = [v for v in vehicles if v not in arrived and not self.fleet.is_lost(v)]
            if not waiting:
                return arrived
            if now - start >= timeout:
                for v in waiting:
                    arrived[v] = now
                    self.event(
                        "warning",
                        "step_timeout",
                        f"did not reach its target within {timeout:g} s",
                        v,
                    )
                return arrived
            await self.clock.sleep(self.poll_interval)

    def _settled(self, t: Telemetry, goal: tuple[float, float, float]) -> bool:
        """At rest within the tolerance of ``goal`` (see :data:`REST_TIME`), by telemetry ``t``."""
        off = math.dist((t.north, t.east, t.down), goal)
        speed = math.hypot(t.v_north, t.v_east, t.v_down)
        return off <= self.tolerance and speed * REST_TIME <= self.tolerance

    async def reengage(self, vehicles: list[int]) -> list[int]:
        """Put vehicles that fell out of OFFBOARD (e.g. an offboard-loss failsafe) back in it.

        Each is announced as a warning; returns the vehicles that could not be re-engaged.
        """
        out = [
            v
            for v in vehicles
            if not self.fleet.is_lost(v)
            and (t := self.fleet.telemetry(v)) is not None
            and not is_position_control(t.mode)
        ]
        failed: list[int] = []

        async def one(v: int) -> None:
            t = self.fleet.telemetry(v)
            assert t is not None
            if not t.armed:  # disarmed (e.g. restarted): offboard would leave it on the ground
                self.event("error", "offboard_reengage", f"is disarmed in {t.mode}", v)
                failed.append(v)
                return
            self.event(
                "warning",
                "offboard_reengage",
                f"is in {t.mode}, not OFFBOARD; re-engaging offboard",
                v,
            )
            try:
                await self.fleet.start_offboard(Setpoint(v, t.north, t.east, -self.altitude[v]))
            except FleetError as exc:
                self.event(
                    "error",
                    "offboard_reengage",
                    f"could not re-enter OFFBOARD: {exc}",
                    v,
                )
                failed.append(v)

        await asyncio.gather(*(one(v) for v in out))
        return failed

    async def finish(self, vehicles: list[int], action: str) -> None:
        """The end action for every vehicle: ``land`` (and wait for disarm), ``rtl`` or ``hold``.

        Never raises for one vehicle: each failure is logged and the others carry on.
        """

        async def one(v: int) -> None:
            try:
                await self._finish_one(v, action)
            except FleetError as exc:
                self.event("error", "end_action", f"{action} failed: {exc}", v)

        await asyncio.gather(*(one(v) for v in vehicles))
        self.event("info", "end", f"end action '{action}' done for {len(vehicles)} vehicles")

    async def command_home(self, v: int) -> None:
        """Send ``v`` home (RTL); a failure is logged, not raised (the end waits for it anyway)."""
        try:
            await self.fleet.rtl(v)
        except FleetError as exc:
            self.event("error", "vehicle_home", f"RTL failed: {exc}", v)

    async def wait_down(self, vehicles: list[int]) -> None:
        """Wait until each of ``vehicles`` (already landing or returning) is down and disarmed, or lost."""

        async def one(v: int) -> None:
            try:
                await self._wait_landed(v, "rtl")
            except FleetError as exc:
                self.event("error", "end_action", str(exc), v)

        await asyncio.gather(*(one(v) for v in vehicles))

    async def _finish_one(self, v: int, action: str) -> None:
        if action == "hold":
            await self.fleet.hold(v)
            return
        await (self.fleet.land(v) if action == "land" else self.fleet.rtl(v))
        await self._wait_landed(v, action)

    async def _wait_landed(self, v: int, action: str) -> None:
        timeout = 120.0 + 3.0 * self.altitude[v]

        def landed_or_lost() -> bool:
            t = self.fleet.telemetry(v)
            return (t is not None and t.landed) or self.fleet.is_lost(v)

        # A vehicle that goes silent meanwhile cannot be waited for: its own failsafe takes over.
        await self._wait(
            landed_or_lost,
            timeout,
            f"vehicle {v} to land and disarm",
            v,
        )
        if self.fleet.is_lost(v):
            self.event("warning", "end_action", f"lost during '{action}'", v)

    async def safe_stop(self, vehicles: list[int], action: str) -> None:
        """Hold every vehicle, then the end action; never raises (each failure is logged)."""

        async def one(v: int) -> None:
            try:
                await self.fleet.hold(v)
            except FleetError as exc:
                self.event("error", "safe_stop", f"hold failed: {exc}", v)
            if action != "hold":
                try:
                    await self._finish_one(v, action)
                except FleetError as exc:
                    self.event("error", "safe_stop", f"{action} failed: {exc}", v)

        await asyncio.gather(*(one(v) for v in vehicles))
