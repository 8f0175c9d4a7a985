"""The vehicle side of the MAVLink mission protocol: upload, download, clear and current item (sans-I/O).

The vehicle drives an upload (it requests every item and re-requests on timeout),
answers a download item by item, clears, and moves the current item. Only the
mission list (``mission_type`` 0) is stored: fence and rally lists are always
empty, so clearing them or uploading an empty one is accepted and a non-empty one
is refused with ``MAV_MISSION_UNSUPPORTED`` (AUTOPILOT_VERSION does not advertise
``MISSION_FENCE`` or ``MISSION_RALLY``, so QGroundControl does not offer them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ecfleet.fleet.mavlink.codec import Message, mavlink
from ecfleet.fleet.sim.messages import VehicleMessageBuilder

__all__ = [
    "GLOBAL_FRAMES",
    "MAX_ITEMS",
    "MISSION_MESSAGES",
    "NAV_FLOWN",
    "NAV_POSITION",
    "RELATIVE_FRAMES",
    "RETRY_INTERVAL",
    "TRANSFER_TIMEOUT",
    "MissionItem",
    "MissionServer",
    "check_item",
]

M = mavlink
# The messages :meth:`MissionServer.handle` answers.
MISSION_MESSAGES = (
    "MISSION_COUNT",
    "MISSION_ITEM_INT",
    "MISSION_ITEM",
    "MISSION_REQUEST_LIST",
    "MISSION_REQUEST_INT",
    "MISSION_REQUEST",
    "MISSION_CLEAR_ALL",
    "MISSION_SET_CURRENT",
    "MISSION_ACK",
)
RETRY_INTERVAL = 0.5  # sim s before an item the ground station has not sent is requested again
TRANSFER_TIMEOUT = 5.0  # sim s without a new item before an upload is abandoned (PX4's 5 s)
MAX_ITEMS = 1000  # items a mission may hold; a larger MISSION_COUNT gets MAV_MISSION_NO_SPACE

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
_STORED_TYPE = M.MAV_MISSION_TYPE_MISSION
_EMPTY_TYPES = frozenset({M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY})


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

    def message(self, seq: int, current: bool, target: tuple[int, int], legacy: bool) -> Message:
        """MISSION_ITEM_INT (or MISSION_ITEM when ``legacy``) carrying this item as ``seq``."""
        head = (*target, seq, self.frame, self.command, int(current), self.autocontinue)
        params = (self.param1, self.param2, self.param3, self.param4)
        if legacy:
            scale = _scale(self.frame)
            return M.MAVLink_mission_item_message(
                *head, *params, self.x / scale, self.y / scale, self.z, _STORED_TYPE
            )
        return M.MAVLink_mission_item_int_message(
            *head, *params, self.x, self.y, self.z, _STORED_TYPE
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
    if item.frame not in GLOBAL_FRAMES:
        return M.MAV_MISSION_UNSUPPORTED_FRAME
    if not -90e7 <= item.x <= 90e7:
        return M.MAV_MISSION_INVALID_PARAM5_X
    if not -180e7 <= item.y <= 180e7:
        return M.MAV_MISSION_INVALID_PARAM6_Y
    if not math.isfinite(item.z):
        return M.MAV_MISSION_INVALID_PARAM7
    return M.MAV_MISSION_ACCEPTED


@dataclass
class _Upload:
    """An upload in progress: who sends it, how many items, what arrived, when we last asked."""

    partner: tuple[int, int]
    count: int
    items: list[MissionItem]
    asked: float  # sim s of the last request
    progress: float  # sim s of the last new item
    legacy: bool = False  # the partner sends MISSION_ITEM: request with MISSION_REQUEST


class MissionServer:
    """The stored mission and the vehicle's side of every mission transfer.

    Feed mission messages addressed to the vehicle to :meth:`handle` (it returns the
    replies for the sender) and call :meth:`tick` regularly (it returns re-requests
    and timeout notices for every destination).

    Attributes
    ----------
    items : tuple of MissionItem
        The stored mission.
    current : int
        Sequence number of the current item (0 when the mission is empty).
    revision : int
        Incremented every time the stored items change (upload, clear).
    """

    def __init__(self) -> None:
        self.items: tuple[MissionItem, ...] = ()
        self.current = 0
        self.revision = 0
        self._upload: _Upload | None = None
        self._last_upload: tuple[tuple[int, int], int] | None = None  # (partner, count) acked

    @property
    def count(self) -> int:
        """Number of stored items."""
        return len(self.items)

    # ------------------------------------------------------------------ state changes
    def set_current(self, seq: int) -> bool:
        """Make ``seq`` the current item; False (nothing changes) if it is out of range."""
        if not 0 <= seq < self.count:
            return False
        self.current = seq
        return True

    def _store(self, items: tuple[MissionItem, ...]) -> None:
        self.items = items
        self.current = 0
        self.revision += 1

    # ------------------------------------------------------------------ protocol
    def handle(self, msg: Message, now: float) -> list[Message]:
        """Answer one mission message; return the replies to its sender."""
        kind = msg.get_type()
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "MISSION_COUNT":
            return self._on_count(msg, sender, now)
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._on_item(msg, sender, now)
        if kind == "MISSION_REQUEST_LIST":
            count = self.count if msg.mission_type == _STORED_TYPE else 0
            return [M.MAVLink_mission_count_message(*sender, count, msg.mission_type)]
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            return self._on_request(msg, sender, kind == "MISSION_REQUEST")
        if kind == "MISSION_CLEAR_ALL":
            return self._on_clear(msg, sender)
        if kind == "MISSION_SET_CURRENT":
            self.set_current(msg.seq)  # the next MISSION_CURRENT tells the result
            return []
        if kind == "MISSION_ACK":
            up = self._upload
            if up is not None and up.partner == sender and msg.type != M.MAV_MISSION_ACCEPTED:
                self._upload = None  # the ground station cancelled its upload
        return []

    @staticmethod
    def _ack(sender: tuple[int, int], result: int, mission_type: int) -> Message:
        return M.MAVLink_mission_ack_message(*sender, result, mission_type)

    def _request(self, up: _Upload, now: float) -> Message:
        up.asked = now
        seq = len(up.items)
        if up.legacy:
            return M.MAVLink_mission_request_message(*up.partner, seq, _STORED_TYPE)
        return M.MAVLink_mission_request_int_message(*up.partner, seq, _STORED_TYPE)

    def _on_count(self, msg: Message, sender: tuple[int, int], now: float) -> list[Message]:
        mission_type, count = msg.mission_type, msg.count
        if mission_type in _EMPTY_TYPES:
            result = M.MAV_MISSION_ACCEPTED if count == 0 else M.MAV_MISSION_UNSUPPORTED
            return [self._ack(sender, result, mission_type)]
        if mission_type != _STORED_TYPE:
            return [self._ack(sender, M.MAV_MISSION_UNSUPPORTED, mission_type)]
        if self._upload is not None and self._upload.partner != sender:
            return [self._ack(sender, M.MAV_MISSION_DENIED, mission_type)]
        if count > MAX_ITEMS:
            return [self._ack(sender, M.MAV_MISSION_NO_SPACE, mission_type)]
        self._upload = None
        if count == 0:
            self._store(())
            return [self._ack(sender, M.MAV_MISSION_ACCEPTED, mission_type)]
        self._upload = _Upload(sender, count, [], now, now)
        return [self._request(self._upload, now)]

    def _on_item(self, msg: Message, sender: tuple[int, int], now: float) -> list[Message]:
        up, seq = self._upload, msg.seq
        if up is None or up.partner != sender:
            if self._last_upload == (sender, seq + 1):  # our ACK was lost: the last item again
                return [self._ack(sender, M.MAV_MISSION_ACCEPTED, _STORED_TYPE)]
            return [self._ack(sender, M.MAV_MISSION_ERROR, _STORED_TYPE)]
        if seq < len(up.items):
            return []  # a repeat of an item we have: the ground station answered a re-request late
        if seq > len(up.items):
            self._upload = None
            return [self._ack(sender, M.MAV_MISSION_INVALID_SEQUENCE, _STORED_TYPE)]
        try:
            item = MissionItem.from_message(msg)
        except ValueError:
            self._upload = None
            return [self._ack(sender, M.MAV_MISSION_INVALID_PARAM5_X, _STORED_TYPE)]
        result = check_item(item)
        if result != M.MAV_MISSION_ACCEPTED:
            self._upload = None
            return [self._ack(sender, result, _STORED_TYPE)]
        up.items.append(item)
        up.progress = now
        up.legacy = msg.get_type() == "MISSION_ITEM"
        if len(up.items) < up.count:
            return [self._request(up, now)]
        self._upload = None
        self._last_upload = (sender, up.count)
        self._store(tuple(up.items))
        return [self._ack(sender, M.MAV_MISSION_ACCEPTED, _STORED_TYPE)]

    def _on_request(self, msg: Message, sender: tuple[int, int], legacy: bool) -> list[Message]:
        seq = msg.seq
        if msg.mission_type != _STORED_TYPE or not 0 <= seq < self.count:
            return [self._ack(sender, M.MAV_MISSION_INVALID_SEQUENCE, msg.mission_type)]
        return [self.items[seq].message(seq, seq == self.current, sender, legacy)]

    def _on_clear(self, msg: Message, sender: tuple[int, int]) -> list[Message]:
        mission_type = msg.mission_type
        if mission_type in (_STORED_TYPE, M.MAV_MISSION_TYPE_ALL):
            self._upload = None
            self._store(())
        elif mission_type not in _EMPTY_TYPES:
            return [self._ack(sender, M.MAV_MISSION_UNSUPPORTED, mission_type)]
        return [self._ack(sender, M.MAV_MISSION_ACCEPTED, mission_type)]

    def tick(self, now: float) -> list[Message]:
        """Re-request the awaited item, or abandon an upload that stopped; messages for all."""
        up = self._upload
        if up is None:
            return []
        if now - up.progress > TRANSFER_TIMEOUT:
            self._upload = None
            text = "Mission upload timed out"
            return [VehicleMessageBuilder.statustext(M.MAV_SEVERITY_CRITICAL, text)]
        if now - up.asked >= RETRY_INTERVAL:
            return [self._request(up, now)]
        return []
