"""How a mission ended: abort reasons, and the account of every vehicle the mission armed."""

from __future__ import annotations

import asyncio
from dataclasses import fields
from pathlib import Path
from typing import Any

from ecfleet.errors import RunFailure
from ecfleet.fleet.gcs.link import Fleet
from ecfleet.missions.ec.core import ECSummary
from ecfleet.missions.files.config import MissionSpec


class MissionAborted(RunFailure):
    """The mission stopped early for a reason the operator must know (too few vehicles left, ...)."""


class VehiclesNotDown(RunFailure):
    """The mission ended with vehicles it armed not confirmed on the ground and disarmed (exit 4)."""

    def __init__(self, vehicles: list[int], action: str, stopped: str | None = None) -> None:
        self.vehicles = vehicles
        why = f"; the mission stopped: {stopped}" if stopped else ""
        super().__init__(
            f"vehicles {vehicles} not confirmed landed and disarmed after '{action}' "
            f"(see the summary's 'vehicles'); check them now{why}"
        )


def abort_reason(exc: BaseException) -> str:
    """One line naming why the mission stopped; the leaves of an exception group joined by '; '."""
    if isinstance(exc, (asyncio.CancelledError, KeyboardInterrupt)):
        return "interrupted"
    if isinstance(exc, BaseExceptionGroup):
        return "; ".join(dict.fromkeys(abort_reason(e) for e in exc.exceptions))
    return str(exc) or type(exc).__name__


def early_summary(spec: MissionSpec, log_path: Path, error: BaseException) -> dict[str, Any]:
    """The summary of a mission stopped before it could account for anything (nothing flown).

    The keys of a full summary: no iteration, no measurement, nothing scored, every vehicle
    ``unknown`` and not launched.
    """
    out: dict[str, Any] = {f.name: None for f in fields(ECSummary)}
    out |= {
        "iterations_total": 0,
        "measurements": 0,
        "distance_travelled": 0.0,
        "final_positions": [],
        "completed": False,
        "wall_s": None,
        "vehicles_lost": [],
        "vehicles": {
            str(v): {
                "state": "unknown",
                "last_confirmed": None,
                "confirmed_age_s": None,
                "armed": None,
                "landed_state": None,
                "mode": None,
                "link": "unknown",
                "launched": False,
                "dropped": False,
            }
            for v in spec.vehicle_ids
        },
        "vehicles_not_down": [],
        "late_setpoint_fraction": 0.0,
        "packets_dropped": {},
        "battery": dict.fromkeys(map(str, spec.vehicle_ids)),
        "log_path": str(log_path),
        "error": abort_reason(error),
    }
    return out


class VehicleAccount:
    """Every vehicle the mission armed, whatever became of it: in the partition, dropped, sent home.

    Parameters
    ----------
    fleet : Fleet
        Where the latest telemetry and link state come from.
    end_action : {"land", "rtl", "hold"}
        The mission's end action (``hold`` leaves vehicles in the air on purpose).
    """

    def __init__(self, fleet: Fleet, end_action: str) -> None:
        self.fleet, self.end_action = fleet, end_action
        self.launched: set[int] = set()  # the mission tried to launch them (it may have armed them)
        self.flown: set[int] = set()  # launched: armed, airborne and in OFFBOARD at least once
        self.dropped: set[int] = set()
        self.sent_home: set[int] = set()

    def down(self, vehicle: int) -> bool:
        """True if the latest telemetry of ``vehicle`` says it is on the ground and disarmed."""
        t = self.fleet.telemetry(vehicle)
        return t is not None and t.landed

    def airborne(self) -> list[int]:
        """Armed vehicles not confirmed down (including lost ones: they may still hear us)."""
        return sorted(v for v in self.launched if not self.down(v))

    def final_states(self) -> dict[str, dict[str, Any]]:
        """Per system id: ``state`` now, and what was last confirmed and how long ago.

        ``state`` is ``landed`` (on the ground and disarmed when last heard), ``in_air`` (its
        link is up and it is not landed) or ``unknown`` (never heard, or its link is lost and
        it was not landed when last heard: nothing current can be said). ``last_confirmed``
        (``landed`` / ``in_air``), ``armed``, ``landed_state`` and ``mode`` are the latest
        telemetry, ``confirmed_age_s`` how many mission seconds ago its last heartbeat came;
        ``link`` and ``dropped`` as the mission saw them; ``launched``: airborne in OFFBOARD at
        least once (a vehicle whose launch failed is not, though it is accounted for).
        """
        now = self.fleet.clock.now()
        out: dict[str, dict[str, Any]] = {}
        for v in self.fleet.vehicle_ids:
            t = self.fleet.telemetry(v)
            lost = self.fleet.is_lost(v)
            confirmed = None if t is None else ("landed" if t.landed else "in_air")
            current = confirmed == "landed" or (confirmed is not None and not lost)
            state = confirmed if current else "unknown"
            heard = self.fleet.state(v).last_heartbeat
            out[str(v)] = {
                "state": state,
                "last_confirmed": confirmed,
                "confirmed_age_s": None if heard is None else round(now - heard, 3),
                "armed": None if t is None else t.armed,
                "landed_state": None if t is None else t.landed_state,
                "mode": None if t is None else t.mode,
                "link": "lost" if lost else "ok",
                "launched": v in self.flown,
                "dropped": v in self.dropped,
            }
        return out

    def not_down(self, final: dict[str, dict[str, Any]]) -> list[int]:
        """Launched vehicles not confirmed landed and disarmed ([] for the ``hold`` end action)."""
        if self.end_action == "hold":
            return []
        return sorted(v for v in self.launched if final[str(v)]["state"] != "landed")
