"""Uploading a geofence to a vehicle: the fence items, and the mission protocol's upload (mission_type 1).

The ground station announces the list (MISSION_COUNT), the vehicle asks for every item
(MISSION_REQUEST_INT, or MISSION_REQUEST from an older autopilot) and ends with MISSION_ACK;
the vehicle drives the transfer and re-requests what it misses. The ground station only
re-sends MISSION_COUNT when the vehicle asks for nothing, a bounded number of times.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.codec import Message, mavlink
from ecfleet.fleet.mavlink.errors import LinkTimeout

__all__ = ["FENCE_REPLIES", "FenceUploader", "fence_items", "inclusion_polygon_items"]

M = mavlink
FENCE = M.MAV_MISSION_TYPE_FENCE
FENCE_REPLIES = ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
_COMPONENT = 1  # the autopilot


def inclusion_polygon_items(vehicle: int, vertices: Sequence[tuple[float, float]]) -> list[Message]:
    """The fence list of one inclusion polygon: MISSION_ITEM_INT per vertex.

    Parameters
    ----------
    vehicle : int
        Target system id.
    vertices : sequence of (float, float)
        ``(latitude, longitude)`` in degrees, at least 3, in order around the polygon.

    Returns
    -------
    list of Message
        ``MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION`` items in ``MAV_FRAME_GLOBAL_INT``,
        ``param1`` = the vertex count, ``mission_type`` = fence.
    """
    return _polygon_items(vehicle, vertices, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 0)


def fence_items(
    vehicle: int,
    inclusion: Sequence[tuple[float, float]],
    exclusions: Sequence[Sequence[tuple[float, float]]] = (),
) -> list[Message]:
    """The fence list of an area with no-fly zones: one inclusion polygon, then exclusion polygons.

    Parameters
    ----------
    vehicle : int
        Target system id.
    inclusion : sequence of (float, float)
        The inclusion polygon's ``(latitude, longitude)`` degrees, at least 3, in order.
    exclusions : sequence of sequences of (float, float)
        Each exclusion polygon's vertices, the same way (PX4 keeps a vehicle out of each).

    Returns
    -------
    list of Message
        :func:`inclusion_polygon_items`, then per exclusion polygon its
        ``MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION`` items, numbered on.
    """
    items = inclusion_polygon_items(vehicle, inclusion)
    cmd = M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
    for polygon in exclusions:
        items += _polygon_items(vehicle, polygon, cmd, len(items))
    return items


def _polygon_items(
    vehicle: int, vertices: Sequence[tuple[float, float]], cmd: int, first: int
) -> list[Message]:
    """MISSION_ITEM_INT per vertex of one fence polygon of command ``cmd``, numbered from ``first``."""
    n = len(vertices)
    frame = M.MAV_FRAME_GLOBAL_INT
    return [
        M.MAVLink_mission_item_int_message(
            vehicle,
            _COMPONENT,
            seq,
            frame,
            cmd,
            0,
            1,
            float(n),
            0.0,
            0.0,
            0.0,
            round(lat * 1e7),
            round(lon * 1e7),
            0.0,
            FENCE,
        )  # fmt: skip
        for seq, (lat, lon) in enumerate(vertices, start=first)
    ]


@dataclass
class _Transfer:
    items: Sequence[Message]
    result: asyncio.Future[int]
    progress: asyncio.Event = field(default_factory=asyncio.Event)
    requested: bool = False


class FenceUploader:
    """Fence uploads to any vehicle of a link, one at a time per vehicle.

    Parameters
    ----------
    clock : ScaledClock
        Timeouts are in its (sim) seconds.
    send : callable
        ``send(vehicle, msg) -> bool`` (the link's router).
    subscribe : callable
        ``subscribe(vehicle, msg_type, handler)``; the uploader taps :data:`FENCE_REPLIES` of
        a vehicle at its first upload.
    timeout : float
        Clock seconds without a request or the ACK before MISSION_COUNT is sent again.
    retries : int
        Times MISSION_COUNT is sent again before :class:`LinkTimeout`.
    """

    def __init__(
        self,
        clock: ScaledClock,
        send: Callable[[int, Message], bool],
        subscribe: Callable[[int, str, Callable[[Message, float], None]], None],
        timeout: float = 1.5,
        retries: int = 3,
    ) -> None:
        self.clock, self._send, self._subscribe = clock, send, subscribe
        self.timeout, self.retries = timeout, retries
        self._tapped: set[int] = set()
        self._transfers: dict[int, _Transfer] = {}
        self._locks: dict[int, asyncio.Lock] = {}

    def _on_reply(self, vehicle: int, msg: Message) -> None:
        t = self._transfers.get(vehicle)
        if t is None or t.result.done() or getattr(msg, "mission_type", 0) != FENCE:
            return
        t.progress.set()
        if msg.get_type() == "MISSION_ACK":
            t.result.set_result(int(msg.type))
            return
        if 0 <= msg.seq < len(t.items):
            t.requested = True
            self._send(vehicle, t.items[msg.seq])

    def _tap(self, vehicle: int) -> None:
        if vehicle in self._tapped:
            return
        self._tapped.add(vehicle)

        def handler(msg: Message, now: float) -> None:
            self._on_reply(vehicle, msg)

        for kind in FENCE_REPLIES:
            self._subscribe(vehicle, kind, handler)

    async def upload(self, vehicle: int, items: Sequence[Message]) -> int:
        """Upload ``items`` (a fence list) to ``vehicle``; the MAV_MISSION_RESULT of its ACK.

        Raises
        ------
        LinkTimeout
            The vehicle answered nothing after every MISSION_COUNT, or stopped mid-transfer.
        """
        self._tap(vehicle)
        lock = self._locks.setdefault(vehicle, asyncio.Lock())
        async with lock:
            t = _Transfer(items, asyncio.get_running_loop().create_future())
            self._transfers[vehicle] = t
            try:
                return await self._attempts(vehicle, t)
            finally:
                del self._transfers[vehicle]

    async def _attempts(self, vehicle: int, t: _Transfer) -> int:
        count = M.MAVLink_mission_count_message(vehicle, _COMPONENT, len(t.items), FENCE)
        silent = 0
        self._send(vehicle, count)
        while not t.result.done():
            t.progress.clear()
            progress = asyncio.ensure_future(t.progress.wait())
            waited: set[asyncio.Future[Any]] = {t.result, progress}
            try:
                await asyncio.wait(
                    waited,
                    timeout=self.clock.real_seconds(self.timeout),
                    return_when=asyncio.FIRST_COMPLETED,
                )
            finally:
                progress.cancel()
            if t.result.done() or t.progress.is_set():
                silent = 0
                continue
            silent += 1
            if silent > self.retries:
                raise LinkTimeout("the fence upload's MISSION_ACK", self.timeout, vehicle)
            if not t.requested:  # the count was lost: announce again
                self._send(vehicle, count)
        return t.result.result()
