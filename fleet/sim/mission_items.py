"""Mission items as the vehicle stores them, and the check of an item the mission mode flies (pure)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ecfleet.fleet.mavlink.codec import Message, mavlink

__all__ = [
    "GLOBAL_FRAMES",
    "NAV_FLOWN",
    "NAV_POSITION",
    "RELATIVE_FRAMES",
    "MissionItem",
    "check_item",
    "check_position",
]

M = mavlink
GLOBAL_FRAMES = frozenset(
    {
        M.MAV_FRAME_GLOBAL,
        M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        M.MAV_FRAME_GLOBAL_INT,
        M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    }
)
RELATIVE_FRAMES = frozenset({M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
_LOCAL_FRAMES = frozenset(
    {M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_ENU, M.MAV_FRAME_LOCAL_OFFSET_NED}
)
# NAV commands the mission mode flies; those with a position need a global frame.
NAV_POSITION = frozenset(
    {
        M.MAV_CMD_NAV_WAYPOINT,
        M.MAV_CMD_NAV_LOITER_UNLIM,
        M.MAV_CMD_NAV_LOITER_TIME,
        M.MAV_CMD_NAV_LAND,
        M.MAV_CMD_NAV_TAKEOFF,
    }
)
NAV_FLOWN = NAV_POSITION | {M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_NAV_DELAY}
_NAV_LAST = M.MAV_CMD_NAV_LAST  # commands up to this id are NAV commands; above: DO / CONDITION


def _scale(frame: int) -> float:
    """Factor between MISSION_ITEM's float x/y and MISSION_ITEM_INT's integers in ``frame``."""
    if frame in GLOBAL_FRAMES:
        return 1e7
    return 1e4 if frame in _LOCAL_FRAMES else 1.0


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One stored mission item, in MISSION_ITEM_INT's encoding.

    Attributes
    ----------
    frame, command : int
        MAV_FRAME and MAV_CMD.
    autocontinue : int
        1 to continue to the next item when this one is reached.
    param1, param2, param3, param4 : float
        Command parameters (NAV_WAYPOINT: hold s, acceptance radius m, pass radius, yaw deg).
    x, y : int
        Latitude and longitude in 1e-7 degrees in global frames; metres * 1e4 in local
        frames; the plain parameter otherwise.
    z : float
        Altitude, m (relative to home or AMSL, by frame), or param7.
    """

    frame: int
    command: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float

    @classmethod
    def from_message(cls, msg: Message) -> MissionItem:
        """The item of a MISSION_ITEM_INT, or of a MISSION_ITEM (float x/y, converted).

        Raises
        ------
        ValueError
            If a MISSION_ITEM's x or y is not finite in a global frame.
        """
        x, y = msg.x, msg.y
        if msg.get_type() == "MISSION_ITEM":
            scale = _scale(msg.frame)
            if scale != 1.0 and not (math.isfinite(x) and math.isfinite(y)):
                raise ValueError("non-finite position")
            x = round(x * scale) if math.isfinite(x) else 0
            y = round(y * scale) if math.isfinite(y) else 0
        return cls(
            msg.frame,
            msg.command,
            msg.autocontinue,
            float(msg.param1),
            float(msg.param2),
            float(msg.param3),
            float(msg.param4),
            int(x),
            int(y),
            float(msg.z),
        )

    def message(
        self,
        seq: int,
        current: bool,
        target: tuple[int, int],
        legacy: bool,
        mission_type: int = M.MAV_MISSION_TYPE_MISSION,
    ) -> Message:
        """MISSION_ITEM_INT (or MISSION_ITEM when ``legacy``) carrying this item as ``seq`` of ``mission_type``."""
        head = (*target, seq, self.frame, self.command, int(current), self.autocontinue)
        params = (self.param1, self.param2, self.param3, self.param4)
        if legacy:
            scale = _scale(self.frame)
            return M.MAVLink_mission_item_message(
                *head, *params, self.x / scale, self.y / scale, self.z, mission_type
            )
        return M.MAVLink_mission_item_int_message(
            *head, *params, self.x, self.y, self.z, mission_type
        )

    @property
    def latitude(self) -> float:
        """Latitude, degrees (global frames)."""
        return self.x * 1e-7

    @property
    def longitude(self) -> float:
        """Longitude, degrees (global frames)."""
        return self.y * 1e-7


def check_item(item: MissionItem) -> int:
    """MAV_MISSION_RESULT of one uploaded item: ACCEPTED, or why the mission mode cannot fly it."""
    if item.command <= _NAV_LAST and item.command not in NAV_FLOWN:
        return M.MAV_MISSION_UNSUPPORTED
    if item.command not in NAV_POSITION:
        return M.MAV_MISSION_ACCEPTED
    refused = check_position(item)
    if refused != M.MAV_MISSION_ACCEPTED:
        return refused
    if not math.isfinite(item.z):
        return M.MAV_MISSION_INVALID_PARAM7
    return M.MAV_MISSION_ACCEPTED


def check_position(item: MissionItem) -> int:
    """MAV_MISSION_RESULT of an item's horizontal position: a global frame, latitude, longitude.

    ``MAV_MISSION_UNSUPPORTED_FRAME`` outside :data:`GLOBAL_FRAMES`,
    ``MAV_MISSION_INVALID_PARAM5_X`` / ``_PARAM6_Y`` for a latitude / longitude (degE7) out of
    range, else ``MAV_MISSION_ACCEPTED``.
    """
    if item.frame not in GLOBAL_FRAMES:
        return M.MAV_MISSION_UNSUPPORTED_FRAME
    if not -90e7 <= item.x <= 90e7:
        return M.MAV_MISSION_INVALID_PARAM5_X
    if not -180e7 <= item.y <= 180e7:
        return M.MAV_MISSION_INVALID_PARAM6_Y
    return M.MAV_MISSION_ACCEPTED
