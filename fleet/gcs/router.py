"""One datagram endpoint's reader and sender, and a router fanning messages out per (system id, type)."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field

from ecfleet.fleet.mavlink.clock import Clock
from ecfleet.fleet.mavlink.codec import MavlinkCodec, Message
from ecfleet.fleet.mavlink.transport import Address, DatagramLink

__all__ = ["Endpoint", "Handler", "Router", "RouterStats"]

log = logging.getLogger(__name__)

Handler = Callable[[Message, float], None]


@dataclass
class RouterStats:
    """Counters of the router: messages delivered, unrouted, and handler failures."""

    routed: int = 0
    unrouted: int = 0
    handler_errors: int = 0
    by_system: dict[int, int] = field(default_factory=dict)


class Router:
    """Delivers each decoded message to the handlers subscribed to its (system id, message type).

    A handler subscribed with ``msg_type=None`` receives every message of that system.
    Handlers run synchronously in the reader task and must not block.
    """

    def __init__(self) -> None:
        self._handlers: dict[tuple[int, str | None], list[Handler]] = {}
        self.stats = RouterStats()

    def subscribe(self, system_id: int, msg_type: str | None, handler: Handler) -> None:
        """Call ``handler(msg, now)`` for every message of ``msg_type`` from ``system_id``."""
        self._handlers.setdefault((system_id, msg_type), []).append(handler)

    def dispatch(self, msg: Message, now: float) -> None:
        """Route one message; a failing handler is logged with its traceback and counted."""
        sysid = msg.get_srcSystem()
        self.stats.by_system[sysid] = self.stats.by_system.get(sysid, 0) + 1
        handlers = self._handlers.get((sysid, msg.get_type()), []) + self._handlers.get(
            (sysid, None), []
        )
        if not handlers:
            self.stats.unrouted += 1
            return
        self.stats.routed += 1
        for handler in handlers:
            try:
                handler(msg, now)
            except Exception:  # the one dispatch boundary: keep reading, count, keep the traceback
                self.stats.handler_errors += 1
                log.exception("handler for %s from system %d failed", msg.get_type(), sysid)


class Endpoint:
    """One bound datagram link (udpin): decodes per peer address and replies to the peers heard.

    Parameters
    ----------
    link : DatagramLink
        The bound link; this endpoint's :meth:`run` is its only reader.
    router : Router
        Where decoded messages go.
    clock : Clock
        Timestamps for the router (controller seconds).
    system_id, component_id : int
        Our ids, stamped on every message we encode.
    """

    def __init__(
        self, link: DatagramLink, router: Router, clock: Clock, system_id: int, component_id: int
    ) -> None:
        self.link = link
        self.router = router
        self.clock = clock
        self.system_id = system_id
        self.component_id = component_id
        self._codecs: dict[Address, MavlinkCodec] = {}
        self._peer_of: dict[int, Address] = {}
        self.unsent = 0

    def _codec(self, address: Address) -> MavlinkCodec:
        codec = self._codecs.get(address)
        if codec is None:
            codec = self._codecs[address] = MavlinkCodec(self.system_id, self.component_id)
        return codec

    @property
    def peers(self) -> list[Address]:
        """Peer addresses heard so far."""
        return list(self._codecs)

    @property
    def messages_in(self) -> int:
        """Messages decoded on this endpoint."""
        return sum(c.stats.messages_in for c in self._codecs.values())

    @property
    def messages_out(self) -> int:
        """Messages encoded on this endpoint."""
        return sum(c.stats.messages_out for c in self._codecs.values())

    @property
    def bad_frames(self) -> int:
        """Frames that failed to decode on this endpoint."""
        return sum(c.stats.bad_frames for c in self._codecs.values())

    def knows(self, system_id: int) -> bool:
        """True once a message from ``system_id`` arrived here (so we can reply to it)."""
        return system_id in self._peer_of

    def feed(self, data: bytes, address: Address) -> None:
        """Decode one datagram from ``address`` and route its messages."""
        now = self.clock.now()
        for msg in self._codec(address).feed(data):
            self._peer_of[msg.get_srcSystem()] = address
            self.router.dispatch(msg, now)

    async def run(self) -> None:
        """Read datagrams until the link closes."""
        while True:
            try:
                data, address = await self.link.recv()
            except ConnectionError:
                return
            self.feed(data, address)

    def send(self, system_id: int, msg: Message) -> bool:
        """Encode ``msg`` for the peer that ``system_id`` talks from; False if it was never heard."""
        address = self._peer_of.get(system_id)
        if address is None:
            self.unsent += 1
            return False
        self.link.send(self._codec(address).encode(msg), address)
        return True

    def broadcast(self, msg: Message) -> int:
        """Send ``msg`` to every peer heard; return how many."""
        for address, codec in self._codecs.items():
            self.link.send(codec.encode(msg), address)
        return len(self._codecs)
