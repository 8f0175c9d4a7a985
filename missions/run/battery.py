"""Batteries in a mission: each vehicle's battery logged, the reserve, and vehicles that leave for home.

A vehicle leaves the partition (the others re-cover its cell at the next iteration) when

- it left OFFBOARD for RTL or LAND without the controller asking: PX4's low-battery failsafe
  (``battery_failsafe``, its battery at CRITICAL or EMERGENCY) or any other failsafe or
  operator (``vehicle_left``); a vehicle that fell back to HOLD is re-engaged instead
  (:meth:`FlightOps.reengage`);
- its battery is at or below ``[mission] battery_reserve``: the controller sends it home
  itself (``battery_reserve``, RTL).

Either way it is marked as sent home, so the end of the mission waits for it to be landed
and disarmed like the vehicles it lands itself.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from functools import partial
from typing import Any

from ecfleet.fleet.gcs.autopilot import is_homing
from ecfleet.fleet.gcs.battery import BatteryBook
from ecfleet.fleet.gcs.link import Fleet
from ecfleet.fleet.mavlink.codec import Message
from ecfleet.missions.run.flight import FlightOps
from ecfleet.missions.run.outcome import VehicleAccount

__all__ = ["LEAVING_MODES", "BatteryGuard"]

LEAVING_MODES = ("RTL", "LAND")
_FAILSAFE_STATES = ("CRITICAL", "EMERGENCY")


def _percent(remaining: float) -> str:
    return f"{100.0 * remaining:.0f} %" if math.isfinite(remaining) else "unknown charge"


class BatteryGuard:
    """Logs every vehicle's battery and decides which vehicles leave the partition for home.

    Parameters
    ----------
    fleet : Fleet
        Its BATTERY_STATUS and SYS_STATUS messages are tapped (:meth:`Fleet.subscribe`).
    log : MissionLog
        Receives each battery record (``/vehicle/<id>/battery``).
    reserve : float
        ``[mission] battery_reserve``: remaining fraction at which a vehicle is sent home;
        0 never.
    ops : FlightOps
        Sends vehicles home.
    account : VehicleAccount
        Vehicles sent home are added to its ``sent_home``.
    event : callable
        ``event(level, kind, message, vehicle)`` sink of the mission log.
    """

    def __init__(
        self,
        fleet: Fleet,
        log: Any,
        reserve: float,
        ops: FlightOps,
        account: VehicleAccount,
        event: Callable[..., None],
    ) -> None:
        self.fleet, self.log, self.reserve = fleet, log, reserve
        self.ops, self.account, self.event = ops, account, event
        self.book = BatteryBook()
        for v in fleet.vehicle_ids:
            for kind in ("BATTERY_STATUS", "SYS_STATUS"):
                fleet.subscribe(v, kind, partial(self._on_message, v))

    def _on_message(self, vehicle: int, msg: Message, now: float) -> None:
        record = self.book.feed(vehicle, msg, now)
        if record is not None:
            self.log.battery(record)

    def lowest(self, vehicles: list[int]) -> tuple[int, float] | None:
        """``(vehicle, remaining)`` of the emptiest battery among ``vehicles``, None if none known."""
        known = [(v, r) for v in vehicles if math.isfinite(r := self.book.remaining(v))]
        return min(known, key=lambda vr: vr[1]) if known else None

    def final(self) -> dict[str, float | None]:
        """Latest remaining fraction per system id (None: never reported), for the summary."""
        out: dict[str, float | None] = {}
        for v in self.fleet.vehicle_ids:
            r = self.book.remaining(v)
            out[str(v)] = r if math.isfinite(r) else None
        return out

    async def review(self, active: list[int]) -> list[tuple[int, str]]:
        """The active vehicles that leave the partition now, each with the reason (one event each).

        Vehicles at the reserve are commanded home (RTL) here; all are marked as sent home.
        """
        leaving: list[tuple[int, str]] = []
        reserve: list[int] = []
        for v in active:
            t = self.fleet.telemetry(v)
            if self.fleet.is_lost(v) or t is None:
                continue
            record = self.book.latest.get(v)
            remaining = self.book.remaining(v)
            charge = _percent(remaining)
            if is_homing(t.mode):
                if record is not None and record.charge_state in _FAILSAFE_STATES:
                    kind, why = "battery_failsafe", f"battery failsafe: {t.mode} at {charge}"
                else:
                    kind, why = "vehicle_left", f"left OFFBOARD for {t.mode} (not commanded)"
                self.event("warning", kind, f"{why}; it flies home on its own", v)
                leaving.append((v, why))
            elif self.reserve > 0 and remaining <= self.reserve:
                why = f"battery at {charge}, at or below mission.battery_reserve"
                self.event(
                    "warning",
                    "battery_reserve",
                    f"{why} ({100.0 * self.reserve:.0f} %); sending it home (RTL)",
                    v,
                )
                reserve.append(v)
                leaving.append((v, why))
        await asyncio.gather(*(self.ops.command_home(v) for v in reserve))
        self.account.sent_home.update(v for v, _ in leaving)
        return leaving
