"""Battery of the simulated vehicle: a pure energy model, PX4's warning levels and low-battery failsafe.

The pack is ``cells`` lithium cells in series holding ``capacity_wh`` of usable energy. The
vehicle draws ``hover_w`` in the air plus ``speed_w`` per m/s of speed (10 % of hover when
armed on the ground, avionics only when disarmed). The open-circuit voltage is linear in the
remaining charge between PX4's ``BAT1_V_EMPTY`` and ``BAT1_V_CHARGED`` per cell, and sags
by the current through a small internal resistance.

PX4 (``fromBatteryWarningActParam`` in commander/failsafe/failsafe.cpp): the warning level
is LOW below ``BAT_LOW_THR`` (0.15), CRITICAL below ``BAT_CRIT_THR`` (0.07), EMERGENCY below
``BAT_EMERGEN_THR`` (0.05); ``COM_LOW_BAT_ACT`` picks the action at CRITICAL / EMERGENCY:
0 warn / warn, 1 return / return, 2 land / land, 3 return / land. Only a level worse than
the one at arming acts. PX4's own default is 0 (warnings only); this simulator defaults to 3
so that a low battery brings the vehicle home, as a configured PX4 vehicle does. At 0 %
charge a flying vehicle lands whatever the action: PX4's failsafe only warns with action 0,
but an empty pack cannot hold a real vehicle up.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from ecfleet.fleet.mavlink.codec import Message, mavlink

__all__ = [
    "DEFAULT_BATTERY",
    "BatteryAlert",
    "BatteryModel",
    "BatteryState",
    "SimBattery",
    "battery_params",
    "drain",
    "failsafe_mode",
    "fresh",
    "open_circuit_voltage",
    "power_draw",
    "warning_level",
]

V_CHARGED = 4.05  # V per cell at full charge (PX4 BAT1_V_CHARGED)
V_EMPTY = 3.6  # V per cell when empty (PX4 BAT1_V_EMPTY)
V_NOMINAL = 3.7  # V per cell, for the mAh capacity
R_CELL = 0.005  # ohm per cell, internal resistance (voltage sag under load)
AVIONICS_W = 5.0  # W drawn whenever the vehicle is powered
IDLE_FRACTION = 0.1  # fraction of hover power with the motors idling on the ground
LOW_BAT_ACT = 3  # COM_LOW_BAT_ACT of this simulator (PX4's default is 0, warn only)

OK = mavlink.MAV_BATTERY_CHARGE_STATE_OK
LOW = mavlink.MAV_BATTERY_CHARGE_STATE_LOW
CRITICAL = mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL
EMERGENCY = mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY
_UNUSED_CELL = 65535  # UINT16_MAX: no such cell


class Params(Protocol):
    """The vehicle's parameter table, read by name."""

    def __getitem__(self, name: str) -> float: ...


@dataclass(frozen=True, slots=True)
class BatteryModel:
    """The battery and power draw of every simulated vehicle.

    Attributes
    ----------
    capacity_wh : float
        Usable energy of a full pack, Wh.
    cells : int
        Cells in series (4: a 4S pack, 14.8 V nominal).
    hover_w : float
        Power drawn hovering, W.
    speed_w : float
        Extra power per m/s of speed (horizontal and vertical), W s/m.
    """

    capacity_wh: float = 150.0
    cells: int = 4
    hover_w: float = 350.0
    speed_w: float = 8.0

    @property
    def capacity_mah(self) -> float:
        """Capacity in mAh at the nominal cell voltage."""
        return self.capacity_wh / (self.cells * V_NOMINAL) * 1000.0


DEFAULT_BATTERY = BatteryModel()


@dataclass(frozen=True, slots=True)
class BatteryState:
    """Charge and electrical state of one pack.

    Attributes
    ----------
    remaining : float
        Remaining fraction of the capacity, 0..1.
    voltage : float
        Terminal voltage, V (after the sag of ``current``).
    current : float
        Current drawn, A.
    consumed_mah, consumed_j : float
        Charge (mAh) and energy (J) drawn since boot.
    """

    remaining: float
    voltage: float
    current: float = 0.0
    consumed_mah: float = 0.0
    consumed_j: float = 0.0


def power_draw(model: BatteryModel, armed: bool, on_ground: bool, speed: float) -> float:
    """Power drawn, W: avionics, plus idling motors on the ground or hover + speed in the air."""
    if not armed:
        return AVIONICS_W
    if on_ground:
        return AVIONICS_W + IDLE_FRACTION * model.hover_w
    return AVIONICS_W + model.hover_w + model.speed_w * abs(speed)


def open_circuit_voltage(model: BatteryModel, remaining: float) -> float:
    """Pack voltage with no load, V: linear per cell from V_EMPTY (0) to V_CHARGED (1)."""
    # min(1.0, max(0.0, remaining)) without two calls (it runs at every physics step).
    fraction = remaining if 0.0 < remaining < 1.0 else (1.0 if remaining >= 1.0 else 0.0)
    return model.cells * (V_EMPTY + fraction * (V_CHARGED - V_EMPTY))


def fresh(model: BatteryModel, remaining: float) -> BatteryState:
    """A pack at rest with ``remaining`` charge."""
    return BatteryState(remaining, open_circuit_voltage(model, remaining))


# The fields of a BatteryState as a plain tuple: remaining, voltage, current, consumed_mah, consumed_j.
_Pack = tuple[float, float, float, float, float]


def _drained(pack: _Pack, model: BatteryModel, power_w: float, dt: float) -> _Pack:
    """:func:`drain` on the fields of a state (the simulator steps its pack 50 times a second)."""
    remaining, _, _, consumed_mah, consumed_j = pack
    ocv = open_circuit_voltage(model, remaining)
    current = power_w / ocv
    energy = power_w * dt
    return (
        max(0.0, remaining - energy / (model.capacity_wh * 3600.0)),
        ocv - current * R_CELL * model.cells,
        current,
        consumed_mah + current * dt / 3.6,
        consumed_j + energy,
    )


def drain(state: BatteryState, model: BatteryModel, power_w: float, dt: float) -> BatteryState:
    """The pack after drawing ``power_w`` watts for ``dt`` seconds (never below empty)."""
    s = state
    pack = (s.remaining, s.voltage, s.current, s.consumed_mah, s.consumed_j)
    return BatteryState(*_drained(pack, model, power_w, dt))


def warning_level(remaining: float, low: float, critical: float, emergency: float) -> int:
    """MAV_BATTERY_CHARGE_STATE of a remaining fraction for PX4's three thresholds."""
    if remaining < emergency:
        return EMERGENCY
    if remaining < critical:
        return CRITICAL
    if remaining < low:
        return LOW
    return OK


def failsafe_mode(level: int, action: int) -> str | None:
    """The mode PX4's COM_LOW_BAT_ACT ``action`` enters at warning ``level`` (None: warn only)."""
    if level == CRITICAL:
        return {1: "RTL", 2: "LAND", 3: "RTL"}.get(action)
    if level == EMERGENCY:
        return {1: "RTL", 2: "LAND", 3: "LAND"}.get(action)
    return None


def battery_params(model: BatteryModel) -> dict[str, tuple[float, int]]:
    """The battery parameters of the vehicle (PX4 names; PX4 defaults except COM_LOW_BAT_ACT)."""
    real, integer = mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_INT32
    return {
        "BAT_LOW_THR": (0.15, real),
        "BAT_CRIT_THR": (0.07, real),
        "BAT_EMERGEN_THR": (0.05, real),
        "COM_LOW_BAT_ACT": (LOW_BAT_ACT, integer),
        "BAT1_N_CELLS": (model.cells, integer),
        "BAT1_V_CHARGED": (V_CHARGED, real),
        "BAT1_V_EMPTY": (V_EMPTY, real),
        "BAT1_CAPACITY": (round(model.capacity_mah), real),
    }


_DEPLETED = "Battery depleted! Landing"
_TEXT = {
    LOW: "Low battery level! Return advised",
    CRITICAL: "Critical battery level!",
    EMERGENCY: "Dangerously low battery level!",
}


@dataclass(frozen=True, slots=True)
class BatteryAlert:
    """A warning level reached in flight: the STATUSTEXT to send and the mode PX4 enters."""

    level: int
    severity: int
    text: str
    mode: str | None


class SimBattery:
    """One vehicle's pack, stepped with the physics; the warning level and the latched failsafe.

    Parameters
    ----------
    model : BatteryModel
    remaining : float
        Charge at boot, fraction 0..1.
    """

    def __init__(self, model: BatteryModel, remaining: float = 1.0) -> None:
        self.model = model
        s = fresh(model, remaining)
        self._pack: _Pack = (s.remaining, s.voltage, s.current, s.consumed_mah, s.consumed_j)
        self.level = OK
        self.level_at_arming = OK
        self.action: str | None = None  # failsafe mode in force while armed
        self._armed = False

    def step(
        self, power_w: float, dt: float, params: Params, armed: bool, flying: bool
    ) -> BatteryAlert | None:
        """Drain for ``dt`` s; return an alert when the warning level got worse in flight.

        The thresholds and the action are read from ``params`` (PARAM_SET changes them).
        """
        p = params
        self._pack = pack = _drained(self._pack, self.model, power_w, dt)
        level = warning_level(pack[0], p["BAT_LOW_THR"], p["BAT_CRIT_THR"], p["BAT_EMERGEN_THR"])
        if armed and not self._armed:
            self.level_at_arming = level
        if not armed:
            self.action = None
        self._armed = armed
        worse = level > self.level
        self.level = level
        if flying and pack[0] <= 0.0 and self.action != "LAND":
            # Whatever COM_LOW_BAT_ACT says (0 only warns, as PX4), an empty pack cannot hold
            # the vehicle up: it comes down where it is.
            self.action = "LAND"
            return BatteryAlert(EMERGENCY, mavlink.MAV_SEVERITY_EMERGENCY, _DEPLETED, "LAND")
        if not (worse and flying and level > self.level_at_arming):
            return None
        mode = failsafe_mode(level, int(p["COM_LOW_BAT_ACT"]))
        if mode is not None:
            # Escalate only: a vehicle already landing for its battery does not climb back.
            self.action = mode = "LAND" if self.action == "LAND" else mode
        severity = mavlink.MAV_SEVERITY_WARNING if level == LOW else mavlink.MAV_SEVERITY_CRITICAL
        then = {"RTL": " Returning", "LAND": " Landing"}.get(mode or "", "")
        return BatteryAlert(level, severity, _TEXT[level] + then, mode)

    @property
    def state(self) -> BatteryState:
        """The pack's charge and electrical state now."""
        return BatteryState(*self._pack)

    def required_mode(self, mode: str) -> str | None:
        """The failsafe mode to (re-)enter from ``mode``, or None (no failsafe, or already in it).

        An RTL failsafe accepts LAND (RTL's own final phase, or a landing commanded meanwhile).
        """
        if self.action is None or mode == self.action:
            return None
        if self.action == "RTL" and mode == "LAND":
            return None
        return self.action

    def percent(self) -> int:
        """Remaining charge, whole percent (BATTERY_STATUS / SYS_STATUS battery_remaining)."""
        return int(round(100.0 * self._pack[0]))

    def time_remaining(self) -> int:
        """Seconds until empty at the present draw (0 when drawing nothing)."""
        s = self.state
        power = s.current * s.voltage
        if power <= 0:
            return 0
        return int(s.remaining * self.model.capacity_wh * 3600.0 / power)

    def status_message(self) -> Message:
        """BATTERY_STATUS (id 0, all flight systems, LiPo): cell voltages in mV, current in cA."""
        s, cells = self.state, self.model.cells
        cell_mv = min(_UNUSED_CELL - 1, round(1000.0 * s.voltage / cells))
        voltages = [cell_mv] * min(cells, 10) + [_UNUSED_CELL] * (10 - min(cells, 10))
        ext = [cell_mv if i < cells - 10 else 0 for i in range(4)]
        return mavlink.MAVLink_battery_status_message(
            0,
            mavlink.MAV_BATTERY_FUNCTION_ALL,
            mavlink.MAV_BATTERY_TYPE_LIPO,
            32767,  # INT16_MAX: temperature unknown
            voltages,
            round(100.0 * s.current),
            round(s.consumed_mah),
            round(s.consumed_j / 100.0),  # hJ
            self.percent(),
            self.time_remaining(),
            self.level,
            ext,
        )

    def fill_sys_status(self, msg: Message) -> Message:
        """Put the pack's voltage (mV), current (cA) and remaining (%) into a SYS_STATUS."""
        s = self.state
        msg.voltage_battery = min(65534, round(1000.0 * s.voltage))
        msg.current_battery = round(100.0 * s.current)
        msg.battery_remaining = self.percent()
        return msg
