"""PX4 flight-mode encodings: DO_SET_MODE main/sub modes and the packed HEARTBEAT custom_mode."""

from __future__ import annotations

from enum import IntEnum


class MainMode(IntEnum):
    """PX4 main modes (DO_SET_MODE param2)."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class AutoSubMode(IntEnum):
    """PX4 AUTO sub modes (DO_SET_MODE param3 when param2 is AUTO)."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


# Flight modes by name, as (main, sub); "HOLD" is PX4's AUTO.LOITER.
MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (MainMode.MANUAL, 0),
    "ALTCTL": (MainMode.ALTCTL, 0),
    "POSCTL": (MainMode.POSCTL, 0),
    "OFFBOARD": (MainMode.OFFBOARD, 0),
    "STABILIZED": (MainMode.STABILIZED, 0),
    "ACRO": (MainMode.ACRO, 0),
    "READY": (MainMode.AUTO, AutoSubMode.READY),
    "TAKEOFF": (MainMode.AUTO, AutoSubMode.TAKEOFF),
    "HOLD": (MainMode.AUTO, AutoSubMode.LOITER),
    "MISSION": (MainMode.AUTO, AutoSubMode.MISSION),
    "RTL": (MainMode.AUTO, AutoSubMode.RTL),
    "LAND": (MainMode.AUTO, AutoSubMode.LAND),
}
_BY_PAIR = {pair: name for name, pair in MODES.items()}


def pack_custom_mode(main: int, sub: int = 0) -> int:
    """Return the HEARTBEAT.custom_mode word: ``main << 16 | sub << 24`` (PX4 ``px4_custom_mode``)."""
    return (int(main) & 0xFF) << 16 | (int(sub) & 0xFF) << 24


def unpack_custom_mode(custom_mode: int) -> tuple[int, int]:
    """Return ``(main, sub)`` from a HEARTBEAT.custom_mode word."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def mode_name(custom_mode: int) -> str:
    """Name of the PX4 mode in a HEARTBEAT.custom_mode word, or ``"UNKNOWN(main,sub)"``."""
    main, sub = unpack_custom_mode(custom_mode)
    if main != MainMode.AUTO:
        sub = 0
    return _BY_PAIR.get((main, sub), f"UNKNOWN({main},{sub})")


def custom_mode_for(name: str) -> int:
    """HEARTBEAT.custom_mode word of the named mode (a key of :data:`MODES`)."""
    main, sub = MODES[name]
    return pack_custom_mode(main, sub)
