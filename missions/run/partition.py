"""Which vehicles cover the domain: dropped, re-adopted after a loss or a restart, sent home."""

from __future__ import annotations

import asyncio

from ecfleet.fleet.gcs.autopilot import is_homing
from ecfleet.fleet.gcs.link import Fleet
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.missions.files.config import MissionSpec
from ecfleet.missions.run.battery import BatteryGuard
from ecfleet.missions.run.flight import EventSink, FlightOps
from ecfleet.missions.run.outcome import MissionAborted, VehicleAccount
from ecfleet.missions.run.reconnect import Restarts, Returns

__all__ = ["RECONNECT_PATIENCE", "Partition"]

# Real seconds (and at least as many mission seconds) a mission with too few vehicles left waits
# for lost ones to be heard again (a link outage, a paused or restarted simulator) before it aborts.
RECONNECT_PATIENCE = 30.0


class Partition:
    """The vehicles of a mission's partition, and every change to it between two EC steps.

    Parameters
    ----------
    fleet : Fleet
    clock : ScaledClock
    ops : FlightOps
        Re-engages, launches and sends home.
    account : VehicleAccount
        Every vehicle the mission armed: dropped, sent home, flown.
    battery : BatteryGuard
        Decides which vehicles leave for their battery.
    spec : MissionSpec
        The mission (its vehicles and ``mission.min_vehicles``).
    event : callable
        ``event(level, kind, message, vehicle=None)`` sink for the mission log.

    Attributes
    ----------
    active : list of int
        The vehicles covering the domain now (a rejoined vehicle is appended).
    arrival : dict[int, float]
        Controller time at which each vehicle arrived at its latest target.
    """

    def __init__(
        self,
        fleet: Fleet,
        clock: ScaledClock,
        ops: FlightOps,
        account: VehicleAccount,
        battery: BatteryGuard,
        spec: MissionSpec,
        event: EventSink,
    ) -> None:
        self.fleet, self.clock, self.ops, self.account = fleet, clock, ops, account
        self.battery, self.event = battery, event
        self.minimum = spec.flight.min_vehicles
        self.active: list[int] = list(spec.vehicle_ids)
        self.arrival: dict[int, float] = {}
        self.restarts = Restarts(fleet, ops, event)
        self.returns = Returns(fleet, ops, self.restarts, event)

    async def review(self) -> None:
        """After a step: batteries, restarts, offboard, lost and returning vehicles, the minimum."""
        for v, why in await self.battery.review(self.active):
            self.drop([v], why, check=False)
        await self.rejoin_restarted()
        self.drop(await self.ops.reengage(self.active), "is out of offboard control", check=False)
        lost = [v for v in self.active if self.fleet.is_lost(v)]
        self.drop(lost, "was lost", check=False)
        self.returns.note(lost)
        await self.readopt_returned()
        await self.send_home_recovered()
        await self.ensure_minimum()

    def drop(self, vehicles: list[int], why: str, *, check: bool = True) -> None:
        """Remove ``vehicles`` from the partition (they are still accounted for).

        With ``check``, abort below the minimum (:meth:`check_minimum`).
        """
        for v in vehicles:
            if v not in self.active:
                continue
            self.active.remove(v)
            self.account.dropped.add(v)
            self.event(
                "warning",
                "vehicle_dropped",
                f"{why}; {len(self.active)} vehicles cover the domain",
                vehicle=v,
            )
        if check:
            self.check_minimum()

    def check_minimum(self) -> None:
        """Abort (:class:`MissionAborted`) when fewer than ``mission.min_vehicles`` are active."""
        if len(self.active) < self.minimum:
            lost = f"; vehicles {sorted(self.returns.lost)} lost" if self.returns.lost else ""
            raise MissionAborted(
                f"only {len(self.active)} vehicles left, below mission.min_vehicles = "
                f"{self.minimum}{lost}{self.fleet.signing_hint()}"
            )

    async def ensure_minimum(self) -> None:
        """Below the minimum with vehicles lost: wait (bounded) for them to come back, else abort.

        The wait lasts :data:`RECONNECT_PATIENCE` real seconds (and at least as many mission
        seconds); meanwhile returning and restarted vehicles are re-adopted.
        """
        minimum = self.minimum
        if len(self.active) >= minimum or not self.returns.lost:
            self.check_minimum()
            return
        patience = RECONNECT_PATIENCE * max(1.0, self.clock.speedup)
        self.event(
            "warning",
            "waiting_for_vehicles",
            f"only {len(self.active)} vehicles left, below mission.min_vehicles = {minimum}: "
            f"waiting up to {patience:g} s for lost vehicles {sorted(self.returns.lost)}",
        )
        deadline = self.clock.now() + patience
        while len(self.active) < minimum and self.returns.lost and self.clock.now() < deadline:
            await self.clock.sleep(self.ops.poll_interval)
            await self.rejoin_restarted()
            await self.readopt_returned()
        self.check_minimum()

    async def readopt_returned(self) -> None:
        """Lost vehicles heard again: back into the partition, or out with the reason."""
        rejoined, out = await self.returns.readopt(self.returns.back())
        for v in rejoined:
            if v not in self.active:
                self.active.append(v)
            self.account.flown.add(v)
            self.account.dropped.discard(v)
            self.account.sent_home.discard(v)
            self.arrival[v] = self.clock.now()
        for v, why in out.items():
            t = self.fleet.telemetry(v)
            # Coming home by itself, or on the ground (disarming): a return would take it up.
            homing = t is not None and (is_homing(t.mode) or t.landed_state == "ON_GROUND")
            if self.account.down(v) or homing:  # nothing to send home
                self.account.sent_home.add(v)
            self.event("warning", "vehicle_dropped", f"{why}; it stays out", vehicle=v)

    async def rejoin_restarted(self) -> None:
        """A launched vehicle back from a restart is launched again into the partition, or dropped."""
        back = self.restarts.back(sorted(self.account.launched))
        self.returns.lost.difference_update(back)  # re-adopted here, as a restart
        rejoined, dropped = await self.restarts.relaunch(back)
        for v in rejoined:
            if v not in self.active:
                self.active.append(v)
            self.account.flown.add(v)
            self.account.dropped.discard(v)
            self.account.sent_home.discard(v)
            self.arrival[v] = self.clock.now()
        for v, why in dropped.items():
            if self.account.down(v):  # on the ground and disarmed: nothing to send home
                self.account.sent_home.add(v)
            if v in self.active:
                self.drop([v], why, check=False)  # the caller checks the minimum
            else:
                self.account.dropped.add(v)
                self.event("warning", "vehicle_dropped", f"{why}; it stays out", vehicle=v)

    async def send_home_recovered(self) -> None:
        """A dropped vehicle that can be reached is sent home (RTL) once; it stays out of the partition.

        Vehicles dropped for silence are not, while :class:`Returns` waits to re-adopt them, nor
        those already on the ground and disarmed (an RTL there would take them up again).

        All of them at once: each RTL waits up to the command deadline for its confirmation.
        """
        back = [
            v
            for v in sorted(self.account.dropped - self.account.sent_home - self.returns.lost)
            if not self.fleet.is_lost(v)
        ]
        for v in [v for v in back if self.account.down(v)]:  # landed and disarmed already
            self.account.sent_home.add(v)
            back.remove(v)
        for v in back:
            self.account.sent_home.add(v)
            self.event(
                "warning",
                "vehicle_home",
                "link is back after the vehicle was dropped; sending it home (RTL)",
                vehicle=v,
            )
        await asyncio.gather(*(self.ops.command_home(v) for v in back))
