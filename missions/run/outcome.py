"""How a mission ended: abort reasons, and the account of every vehicle the mission armed."""

from __future__ import annotations

import asyncio
from typing import Any

from ecfleet.fleet.gcs.link import Fleet


class MissionAborted(Exception):
    """The mission stopped early for a reason the operator must know (too few vehicles left, ...)."""

    exit_code = 1


class VehiclesNotDown(Exception):
    """The mission ended with vehicles it armed not confirmed on the ground and disarmed."""

    exit_code = 4

    def __init__(self, vehicles: list[int], action: str) -> None:
        self.vehicles = vehicles
        super().__init__(
            f"vehicles {vehicles} not confirmed landed and disarmed after '{action}' "
            "(see the summary's 'vehicles'); check them now"
        )


def abort_reason(exc: BaseException) -> str:
    """One line naming why the mission stopped; the leaves of an exception group joined by '; '."""
    if isinstance(exc, (asyncio.CancelledError, KeyboardInterrupt)):
        return "interrupted"
    if isinstance(exc, BaseExceptionGroup):
        return "; ".join(dict.fromkeys(abort_reason(e) for e in exc.exceptions))
    return str(exc) or type(exc).__name__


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
        self.launched: set[int] = set()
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
        """Per system id: ``state`` (landed, in_air, unknown), armed, landed state, mode, link, dropped."""
        out: dict[str, dict[str, Any]] = {}
        for v in self.fleet.vehicle_ids:
            t = self.fleet.telemetry(v)
            if t is None:
                state = "unknown"
            else:
                state = "landed" if self.down(v) else "in_air"
            out[str(v)] = {
                "state": state,
                "armed": None if t is None else t.armed,
                "landed_state": None if t is None else t.landed_state,
                "mode": None if t is None else t.mode,
                "link": "lost" if self.fleet.is_lost(v) else "ok",
                "launched": v in self.launched,
                "dropped": v in self.dropped,
            }
        return out

    def not_down(self, final: dict[str, dict[str, Any]]) -> list[int]:
        """Launched vehicles not confirmed landed and disarmed ([] for the ``hold`` end action)."""
        if self.end_action == "hold":
            return []
        return sorted(v for v in self.launched if final[str(v)]["state"] != "landed")
