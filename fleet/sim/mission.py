"""The vehicle side of the MAVLink mission protocol: upload, download, clear and current item (sans-I/O).

The vehicle drives an upload (it requests every item and re-requests on timeout),
answers a download item by item, clears, and moves the current item. Two lists are
stored: the mission (``mission_type`` 0, flown by the mission mode) and the geofence
(``mission_type`` 1, checked item by item and as a whole by
:mod:`ecfleet.fleet.sim.geofence`; AUTOPILOT_VERSION advertises ``MISSION_FENCE``). Rally
points are not stored: clearing them or uploading an empty list is accepted and a
non-empty one is refused with ``MAV_MISSION_UNSUPPORTED`` (``MISSION_RALLY`` is not
advertised, so QGroundControl does not offer them).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from ecfleet.fleet.mavlink.codec import Message, mavlink
from ecfleet.fleet.sim.geofence import check_fence, check_fence_item
from ecfleet.fleet.sim.messages import VehicleMessageBuilder
from ecfleet.fleet.sim.mission_items import (
    GLOBAL_FRAMES,
    NAV_FLOWN,
    NAV_POSITION,
    RELATIVE_FRAMES,
    MissionItem,
    check_item,
)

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

_MISSION = M.MAV_MISSION_TYPE_MISSION
_FENCE = M.MAV_MISSION_TYPE_FENCE
_EMPTY_TYPES = frozenset({M.MAV_MISSION_TYPE_RALLY})
# Per stored list: the check of one item as it arrives, and of the whole list at the end.
_ItemCheck = Callable[[MissionItem], int]
_ListCheck = Callable[[Sequence[MissionItem]], int]
_CHECKS: dict[int, tuple[_ItemCheck, _ListCheck]] = {
    _MISSION: (check_item, lambda items: M.MAV_MISSION_ACCEPTED),
    _FENCE: (check_fence_item, check_fence),
}
_UPLOAD_NAMES = {_MISSION: "Mission", _FENCE: "Geofence"}


@dataclass
class _Upload:
    """An upload in progress: who sends it, which list, how many items, what arrived, when we last asked."""

    partner: tuple[int, int]
    mission_type: int
    count: int
    items: list[MissionItem]
    asked: float  # sim s of the last request
    progress: float  # sim s of the last new item
    legacy: bool = False  # the partner sends MISSION_ITEM: request with MISSION_REQUEST


class MissionServer:
    """The stored mission and fence, and the vehicle's side of every mission transfer.

    Feed mission messages addressed to the vehicle to :meth:`handle` (it returns the
    replies for the sender) and call :meth:`tick` regularly (it returns re-requests
    and timeout notices for every destination).

    Attributes
    ----------
    items : tuple of MissionItem
        The stored mission.
    fence : tuple of MissionItem
        The stored fence list (:mod:`ecfleet.fleet.sim.geofence`); kept across mode changes
        and missions, replaced by an upload, emptied by a clear.
    current : int
        Sequence number of the current item (0 when the mission is empty).
    revision : int
        Incremented every time the stored mission changes (upload, clear).
    fence_revision : int
        Incremented every time the stored fence changes (upload, clear).
    """

    def __init__(self) -> None:
        self.items: tuple[MissionItem, ...] = ()
        self.fence: tuple[MissionItem, ...] = ()
        self.current = 0
        self.revision = 0
        self.fence_revision = 0
        self._upload: _Upload | None = None
        # (partner, mission_type, count) of the last upload acked
        self._last_upload: tuple[tuple[int, int], int, int] | None = None

    @property
    def count(self) -> int:
        """Number of stored mission items."""
        return len(self.items)

    def stored(self, mission_type: int) -> tuple[MissionItem, ...]:
        """The stored list of ``mission_type`` (empty for a type that is not stored)."""
        if mission_type == _MISSION:
            return self.items
        return self.fence if mission_type == _FENCE else ()

    # ------------------------------------------------------------------ state changes
    def set_current(self, seq: int) -> bool:
        """Make ``seq`` the current item; False (nothing changes) if it is out of range."""
        if not 0 <= seq < self.count:
            return False
        self.current = seq
        return True

    def _store(self, items: tuple[MissionItem, ...], mission_type: int = _MISSION) -> None:
        if mission_type == _FENCE:
            self.fence = items
            self.fence_revision += 1
            return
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
            count = len(self.stored(msg.mission_type))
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
            return M.MAVLink_mission_request_message(*up.partner, seq, up.mission_type)
        return M.MAVLink_mission_request_int_message(*up.partner, seq, up.mission_type)

    def _on_count(self, msg: Message, sender: tuple[int, int], now: float) -> list[Message]:
        mission_type, count = msg.mission_type, msg.count
        if mission_type in _EMPTY_TYPES:
            result = M.MAV_MISSION_ACCEPTED if count == 0 else M.MAV_MISSION_UNSUPPORTED
            return [self._ack(sender, result, mission_type)]
        if mission_type not in _CHECKS:
            return [self._ack(sender, M.MAV_MISSION_UNSUPPORTED, mission_type)]
        if self._upload is not None and self._upload.partner != sender:
            return [self._ack(sender, M.MAV_MISSION_DENIED, mission_type)]
        if count > MAX_ITEMS:
            return [self._ack(sender, M.MAV_MISSION_NO_SPACE, mission_type)]
        self._upload = None
        if count == 0:
            self._store((), mission_type)
            return [self._ack(sender, M.MAV_MISSION_ACCEPTED, mission_type)]
        self._upload = _Upload(sender, mission_type, count, [], now, now)
        return [self._request(self._upload, now)]

    def _on_item(self, msg: Message, sender: tuple[int, int], now: float) -> list[Message]:
        up, seq, kind = self._upload, msg.seq, msg.mission_type
        if up is None or up.partner != sender or up.mission_type != kind:
            if self._last_upload == (
                sender,
                kind,
                seq + 1,
            ):  # our ACK was lost: the last item again
                return [self._ack(sender, M.MAV_MISSION_ACCEPTED, kind)]
            return [self._ack(sender, M.MAV_MISSION_ERROR, kind)]
        if seq < len(up.items):
            return []  # a repeat of an item we have: the ground station answered a re-request late
        if seq > len(up.items):
            self._upload = None
            return [self._ack(sender, M.MAV_MISSION_INVALID_SEQUENCE, kind)]
        try:
            item = MissionItem.from_message(msg)
        except ValueError:
            self._upload = None
            return [self._ack(sender, M.MAV_MISSION_INVALID_PARAM5_X, kind)]
        check_one, check_all = _CHECKS[kind]
        result = check_one(item)
        if result != M.MAV_MISSION_ACCEPTED:
            self._upload = None
            return [self._ack(sender, result, kind)]
        up.items.append(item)
        up.progress = now
        up.legacy = msg.get_type() == "MISSION_ITEM"
        if len(up.items) < up.count:
            return [self._request(up, now)]
        self._upload = None
        result = check_all(up.items)
        if result != M.MAV_MISSION_ACCEPTED:
            return [self._ack(sender, result, kind)]
        self._last_upload = (sender, kind, up.count)
        self._store(tuple(up.items), kind)
        return [self._ack(sender, M.MAV_MISSION_ACCEPTED, kind)]

    def _on_request(self, msg: Message, sender: tuple[int, int], legacy: bool) -> list[Message]:
        seq, kind = msg.seq, msg.mission_type
        stored = self.stored(kind)
        if not 0 <= seq < len(stored):
            return [self._ack(sender, M.MAV_MISSION_INVALID_SEQUENCE, kind)]
        current = kind == _MISSION and seq == self.current
        return [stored[seq].message(seq, current, sender, legacy, kind)]

    def _on_clear(self, msg: Message, sender: tuple[int, int]) -> list[Message]:
        mission_type = msg.mission_type
        if mission_type == M.MAV_MISSION_TYPE_ALL:
            self._upload = None
            self._store((), _MISSION)
            self._store((), _FENCE)
        elif mission_type in _CHECKS:
            if self._upload is not None and self._upload.mission_type == mission_type:
                self._upload = None
            self._store((), mission_type)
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
            text = f"{_UPLOAD_NAMES[up.mission_type]} upload timed out"
            return [VehicleMessageBuilder.statustext(M.MAV_SEVERITY_CRITICAL, text)]
        if now - up.asked >= RETRY_INTERVAL:
            return [self._request(up, now)]
        return []
