"""ArduCopter's mode rules for the simulated vehicle: which modes need a position, allow arming, take off.

The rules are the ``Mode`` overrides of ArduPilot's ``ArduCopter/mode.h``
(``requires_GPS``, ``allows_arming``, ``has_user_takeoff``); the refusal texts are those of
``Copter::set_mode`` / ``Copter::mode_change_failed`` (``ArduCopter/mode.cpp``, "Mode change
to %s failed: %s") and ``AP_Arming_Copter`` (``ArduCopter/AP_Arming.cpp``).

What the simulator flies in each mode (the vehicle has no radio control, so a mode for a pilot
holds where it is, as with centred sticks):

* ``GUIDED``: the ground station's targets; the takeoff of NAV_TAKEOFF.
* ``LOITER``, ``POSHOLD``, ``BRAKE``, the pilot modes: hold (and the user takeoff of
  ``LOITER`` / ``POSHOLD`` / ``ALT_HOLD``).
* ``LAND``, ``RTL``: land at the stopping point; climb to RTL_ALT, return, loiter, land.

The modes below the line in :data:`RULES` (``AUTO``, ``CIRCLE``, ``SMART_RTL`` and the rest)
are not simulated: a request for one is refused with ``init failed``, which is what ArduCopter
answers when a mode's ``init`` fails.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "FLOWN",
    "HOLDING",
    "RULES",
    "ModeRule",
    "arming_refusal",
    "mode_change_refusal",
    "takeoff_allowed",
]


@dataclass(frozen=True, slots=True)
class ModeRule:
    """What ``ArduCopter/mode.h`` says of one mode.

    Attributes
    ----------
    requires_gps : bool
        ``requires_GPS()``: the mode needs a position estimate (checked at arming, and on a
        mode change while armed).
    allows_arming : bool
        ``allows_arming(Method::MAVLINK)``: a ground station may arm in it.
    user_takeoff : str
        ``has_user_takeoff(must_navigate)``: ``"always"``, ``"no_navigation"`` (only when the
        mode need not navigate: ALT_HOLD) or ``"never"``.
    """

    requires_gps: bool
    allows_arming: bool
    user_takeoff: str = "never"


RULES: dict[str, ModeRule] = {
    "STABILIZE": ModeRule(False, True),
    "ACRO": ModeRule(False, True),
    "ALT_HOLD": ModeRule(False, True, "no_navigation"),
    "GUIDED": ModeRule(True, True, "always"),
    "LOITER": ModeRule(True, True, "always"),
    "POSHOLD": ModeRule(True, True, "always"),
    "BRAKE": ModeRule(True, False),
    "LAND": ModeRule(False, False),
    "RTL": ModeRule(True, False),
    "DRIFT": ModeRule(True, True),
    "SPORT": ModeRule(False, True),
    # Not simulated (their init is refused); rules as in mode.h for the arming checks.
    "AUTO": ModeRule(True, False),  # arming only with AUTO_OPTIONS bit 0
    "CIRCLE": ModeRule(True, False),
    "SMART_RTL": ModeRule(True, False),
    "FLIP": ModeRule(False, False),
    "AUTOTUNE": ModeRule(False, False),
}

#: The modes the simulator flies.
FLOWN = frozenset(
    ("STABILIZE", "ACRO", "ALT_HOLD", "GUIDED", "LOITER", "POSHOLD", "BRAKE")
    + ("LAND", "RTL", "DRIFT", "SPORT")
)
#: Flown modes that hold the vehicle where it is (no ground-station target, no landing).
HOLDING = FLOWN - {"GUIDED", "LAND", "RTL"}


def mode_change_refusal(name: str, armed: bool, position_ok: bool) -> str | None:
    """Why ArduCopter refuses to enter mode ``name`` now, or None if it accepts.

    ``Copter::set_mode`` skips the position check while disarmed (``ignore_checks =
    !motors->armed()``): the arming checks enforce it later.

    Parameters
    ----------
    name : str
        An ArduCopter mode name (a key of ``ecfleet.fleet.mavlink.ardupilot.MODES``).
    armed : bool
        The motors are armed.
    position_ok : bool
        The vehicle has a position estimate.
    """
    if name not in FLOWN:
        return "init failed"
    rule = RULES[name]
    if armed and rule.requires_gps and not position_ok:
        return "requires position"
    return None


def takeoff_allowed(name: str, must_navigate: bool) -> bool:
    """``has_user_takeoff(must_navigate)`` of mode ``name``."""
    rule = RULES.get(name)
    if rule is None:
        return False
    return rule.user_takeoff == "always" or (
        rule.user_takeoff == "no_navigation" and not must_navigate
    )


def arming_refusal(name: str, position_ok: bool, auto_options: int) -> str | None:
    """The STATUSTEXT of ArduCopter's refusal to arm in mode ``name``, or None.

    ``AP_Arming_Copter``: the mode must allow arming ("Mode not armable"; AUTO with
    AUTO_OPTIONS bit 0) and, if it needs a position, have one ("Need Position Estimate",
    one of the mandatory GPS checks, which ARMING_CHECK does not disable).
    """
    rule = RULES.get(name, ModeRule(False, False))
    allows = rule.allows_arming or (name == "AUTO" and auto_options & 1)
    if not allows:
        return "Arm: Mode not armable"
    if rule.requires_gps and not position_ok:
        return "PreArm: Need Position Estimate"
    return None
