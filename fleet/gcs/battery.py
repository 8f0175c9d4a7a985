"""Battery records from BATTERY_STATUS and SYS_STATUS, and the latest one of each vehicle."""

from __future__ import annotations

import math

from ecfleet.fleet.mavlink.codec import Message, mavlink
from ecfleet.records import Battery

__all__ = ["BatteryBook", "from_battery_status", "from_sys_status"]

_UNUSED_CELL = 65535  # UINT16_MAX in voltages[]: no such cell
_NAN = math.nan
_STATES = {
    value: name.removeprefix("MAV_BATTERY_CHARGE_STATE_")
    for name, value in vars(mavlink).items()
    if name.startswith("MAV_BATTERY_CHARGE_STATE_") and name != "MAV_BATTERY_CHARGE_STATE_ENUM_END"
}


def _pack_voltage(msg: Message) -> float:
    """Sum of the cell voltages (cells 1..10 and 11..14), V; NaN when none is reported.

    MAVLink: unknown cell voltages are UINT16_MAX in voltages[] and 0 in voltages_ext[];
    a battery without cell readings puts its total in cell 1.
    """
    cells = [v for v in msg.voltages if v != _UNUSED_CELL]
    cells += [v for v in getattr(msg, "voltages_ext", ()) or () if v not in (0, _UNUSED_CELL)]
    return sum(cells) / 1000.0 if cells else _NAN


def _known(value: int, unknown: int, per_unit: float) -> float:
    """``value / per_unit``, or NaN for the field's ``unknown`` marker."""
    return _NAN if value == unknown else value / per_unit


def from_battery_status(vehicle: int, msg: Message, now: float) -> Battery:
    """A :class:`Battery` of a BATTERY_STATUS (current cA, consumed mAh and hJ, remaining %)."""
    return Battery(
        vehicle,
        now,
        _pack_voltage(msg),
        _known(msg.current_battery, -1, 100.0),
        _known(msg.battery_remaining, -1, 100.0),
        _known(msg.current_consumed, -1, 1.0),
        _known(msg.energy_consumed, -1, 0.01),  # hJ
        _STATES.get(getattr(msg, "charge_state", 0), "UNDEFINED"),
        "BATTERY_STATUS",
    )


def from_sys_status(vehicle: int, msg: Message, now: float) -> Battery:
    """A :class:`Battery` of SYS_STATUS's battery fields (mV, cA, %; no consumption, no state)."""
    return Battery(
        vehicle,
        now,
        _known(msg.voltage_battery, 65535, 1000.0),
        _known(msg.current_battery, -1, 100.0),
        _known(msg.battery_remaining, -1, 100.0),
        _NAN,
        _NAN,
        "UNDEFINED",
        "SYS_STATUS",
    )


class BatteryBook:
    """The latest battery record of each vehicle.

    BATTERY_STATUS (battery id 0, the one PX4's failsafe watches) is the source; SYS_STATUS
    stands in only for a vehicle that has sent no BATTERY_STATUS.
    """

    def __init__(self) -> None:
        self.latest: dict[int, Battery] = {}

    def feed(self, vehicle: int, msg: Message, now: float) -> Battery | None:
        """Update from one message; return the new record, or None if the message is ignored."""
        kind = msg.get_type()
        if kind == "BATTERY_STATUS":
            if msg.id != 0:
                return None
            record = from_battery_status(vehicle, msg, now)
        elif kind == "SYS_STATUS":
            previous = self.latest.get(vehicle)
            if previous is not None and previous.source == "BATTERY_STATUS":
                return None
            record = from_sys_status(vehicle, msg, now)
        else:
            return None
        self.latest[vehicle] = record
        return record

    def remaining(self, vehicle: int) -> float:
        """Latest remaining fraction of ``vehicle`` (NaN if unknown)."""
        record = self.latest.get(vehicle)
        return record.remaining if record is not None else _NAN
