"""ArduCopter flight-mode encodings: the mode numbers of HEARTBEAT.custom_mode and DO_SET_MODE.

ArduCopter puts its mode number in HEARTBEAT.custom_mode as a plain integer (no main/sub
packing as PX4 has) and takes the same number in DO_SET_MODE param2 (or SET_MODE's
custom_mode) with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED in param1 / base_mode. The numbers are
``Mode::Number`` of ArduPilot's ``ArduCopter/mode.h``; pymavlink's ``mode_mapping_acm`` and
MAVSDK's ``ardupilot_custom_mode.hpp`` use the same table.
"""

from __future__ import annotations

from enum import IntEnum

__all__ = ["MODES", "CopterMode", "custom_mode_for", "mode_name"]


class CopterMode(IntEnum):
    """ArduCopter's ``Mode::Number`` (``ArduCopter/mode.h``)."""

    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    CIRCLE = 7
    LAND = 9
    DRIFT = 11
    SPORT = 13
    FLIP = 14
    AUTOTUNE = 15
    POSHOLD = 16
    BRAKE = 17
    THROW = 18
    AVOID_ADSB = 19
    GUIDED_NOGPS = 20
    SMART_RTL = 21
    FLOWHOLD = 22
    FOLLOW = 23
    ZIGZAG = 24
    SYSTEMID = 25
    AUTOROTATE = 26
    AUTO_RTL = 27
    TURTLE = 28


#: Mode number by name (the names ``mode.h`` gives, which MAVProxy and pymavlink also use).
MODES: dict[str, int] = {m.name: int(m) for m in CopterMode}
_BY_NUMBER = {number: name for name, number in MODES.items()}


def mode_name(custom_mode: int) -> str:
    """Name of the ArduCopter mode in a HEARTBEAT.custom_mode, or ``"UNKNOWN(n)"``."""
    return _BY_NUMBER.get(int(custom_mode), f"UNKNOWN({int(custom_mode)})")


def custom_mode_for(name: str) -> int:
    """HEARTBEAT.custom_mode (and DO_SET_MODE param2) of the named mode (a key of :data:`MODES`)."""
    return MODES[name]
