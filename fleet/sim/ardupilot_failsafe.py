"""ArduCopter's battery and ground-station failsafes, as pure decisions on plain values.

Battery (``libraries/AP_BattMonitor/AP_BattMonitor.cpp``, ``check_failsafes``): the pack is
LOW once its voltage has stayed below BATT_LOW_VOLT for BATT_LOW_TIMER seconds, CRITICAL
below BATT_CRT_VOLT likewise (a threshold of 0 is off); with BATT_FS_VOLTSRC = 1 the
voltage is the sag-compensated (resting) one. A level only ever gets worse, and each new
level runs its action once: BATT_FS_LOW_ACT / BATT_FS_CRT_ACT
(``Copter::handle_battery_failsafe`` in ``ArduCopter/events.cpp``: on the ground it disarms,
in the air it runs the action).

Ground station (``Copter::failsafe_gcs_check`` / ``failsafe_gcs_on_event``,
``ArduCopter/events.cpp``): once a HEARTBEAT from SYSID_MYGCS was seen, FS_GCS_TIMEOUT
seconds without one trigger FS_GCS_ENABLE's action while armed (on the ground: disarm; in a
pilot-controlled mode with FS_OPTIONS bit 4, the default: carry on), and a new heartbeat
clears it ("GCS Failsafe Cleared").

``FailsafeAction`` values (``ArduCopter/Copter.h``) mapped to what the simulator flies:
SmartRTL is not simulated, so "SmartRTL or X" is X, as ArduCopter falls back when it has
no SmartRTL path.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from ecfleet.fleet.mavlink.codec import mavlink

__all__ = [
    "BATTERY_ACTIONS",
    "GCS_ACTIONS",
    "PILOT_MODES",
    "BatteryFailsafe",
    "gcs_failsafe_due",
]

OK = mavlink.MAV_BATTERY_CHARGE_STATE_OK
LOW = mavlink.MAV_BATTERY_CHARGE_STATE_LOW
CRITICAL = mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL

#: BATT_FS_LOW_ACT / BATT_FS_CRT_ACT -> mode (None: warn only; "DISARM": terminate).
BATTERY_ACTIONS: dict[int, str | None] = {
    0: None,
    1: "LAND",
    2: "RTL",
    3: "RTL",  # SmartRTL or RTL
    4: "LAND",  # SmartRTL or Land
    5: "DISARM",  # Terminate
    6: "RTL",  # Auto DO_LAND_START or RTL (no landing sequence here)
    7: "BRAKE",  # Brake or Land
}
#: FS_GCS_ENABLE -> mode (0 disabled; 2 was "continue the mission" before 4.0: RTL).
GCS_ACTIONS: dict[int, str] = {
    1: "RTL",
    2: "RTL",
    3: "RTL",
    4: "LAND",
    5: "LAND",
    6: "RTL",
    7: "BRAKE",
}
#: Modes in which FS_OPTIONS bit 4 lets the pilot carry on (``Mode::is_autopilot`` false).
PILOT_MODES = frozenset(
    ("STABILIZE", "ACRO", "ALT_HOLD", "LOITER", "POSHOLD", "DRIFT", "SPORT", "BRAKE")
)
_LEVEL_NAME = {LOW: "low", CRITICAL: "critical"}


@dataclass
class BatteryFailsafe:
    """The latched battery failsafe level of one pack and the timers of its thresholds.

    Attributes
    ----------
    level : int
        MAV_BATTERY_CHARGE_STATE reached (OK, LOW or CRITICAL); it never improves.
    low_since, critical_since : float
        Sim time the voltage went below each threshold (inf: above it).
    """

    level: int = OK
    low_since: float = math.inf
    critical_since: float = math.inf

    def update(self, now: float, voltage: float, params: Mapping[str, float]) -> int | None:
        """Feed the failsafe voltage (V) at sim time ``now``; the new level when it got worse.

        Parameters
        ----------
        now : float
            Sim time, s.
        voltage : float
            The voltage BATT_FS_VOLTSRC picks, V.
        params : mapping
            The vehicle's parameters (BATT_LOW_VOLT, BATT_CRT_VOLT, BATT_LOW_TIMER).
        """
        timer = params["BATT_LOW_TIMER"]
        low, critical = params["BATT_LOW_VOLT"], params["BATT_CRT_VOLT"]
        self.low_since = _below_since(self.low_since, now, voltage, low)
        self.critical_since = _below_since(self.critical_since, now, voltage, critical)
        level = OK
        if now - self.critical_since >= timer:
            level = CRITICAL
        elif now - self.low_since >= timer:
            level = LOW
        if level <= self.level:
            return None
        self.level = level
        return level

    @staticmethod
    def text(level: int, voltage: float, consumed_mah: float) -> str:
        """AP_BattMonitor's STATUSTEXT for a new level ("Battery 1 is low 14.60V used 4800 mAh")."""
        return f"Battery 1 is {_LEVEL_NAME[level]} {voltage:.2f}V used {consumed_mah:.0f} mAh"

    @staticmethod
    def action(level: int, params: Mapping[str, float]) -> str | None:
        """The mode (or ``"DISARM"``) the level's BATT_FS_*_ACT asks for; None: warn only."""
        key = "BATT_FS_CRT_ACT" if level == CRITICAL else "BATT_FS_LOW_ACT"
        return BATTERY_ACTIONS.get(int(params[key]))


def _below_since(since: float, now: float, voltage: float, threshold: float) -> float:
    if threshold <= 0 or voltage >= threshold:
        return math.inf
    return min(since, now)


def gcs_failsafe_due(
    now: float, last_gcs: float, params: Mapping[str, float], armed: bool, in_failsafe: bool
) -> bool:
    """True when the ground-station failsafe triggers now (FS_GCS_ENABLE, FS_GCS_TIMEOUT).

    Parameters
    ----------
    now, last_gcs : float
        Sim time now and of the last HEARTBEAT from SYSID_MYGCS (-inf: never seen), s.
    params : mapping
        The vehicle's parameters.
    armed, in_failsafe : bool
        The motors are armed; the failsafe is already in force.
    """
    if params["FS_GCS_ENABLE"] == 0 or not armed or in_failsafe or not math.isfinite(last_gcs):
        return False
    return now - last_gcs > params["FS_GCS_TIMEOUT"]
