"""One datagram endpoint's reader and sender, and a router fanning messages out per (system id, type)."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from ecfleet.fleet.gcs.peers import PeerTable
from ecfleet.fleet.mavlink.clock import Clock
from ecfleet.fleet.mavlink.codec import CodecStats, MavlinkCodec, Message, mavlink
from ecfleet.fleet.mavlink.signing import LinkSigning
from ecfleet.fleet.mavlink.transport import Address, DatagramLink
from ecfleet.records import FleetEvent

__all__ = ["Endpoint", "Handler", "Router", "RouterStats"]

log = logging.getLogger(__name__)

# Datagrams an endpoint decodes and routes before it lets the event loop run something else
# (~0.5 ms of work: the setpoint stream at speed-up 20 has 2.5 ms per period).
YIELD_EVERY = 8

# Called with each routed message and the time it arrived; whatever it returns is ignored.
Handler = Callable[[Message, float], object]

_MESSAGE_IDS = {cls.msgname: msg_id for msg_id, cls in mavlink.mavlink_map.items()}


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
    Handlers run synchronously in the reader task and must not block. :meth:`wants` tells
    the endpoints which frames to decode at all: those with a handler, and every HEARTBEAT
    (discovery and the trust boundary read them).
    """

    def __init__(self) -> None:
        self._handlers: dict[tuple[int, str | None], list[Handler]] = {}
        # (system id, message type) -> its handlers then the system's catch-all ones.
        self._routes: dict[tuple[int, str], list[Handler]] = {}
        self._wanted: set[tuple[int, int]] = set()
        self._wants_all: set[int] = set()
        self.stats = RouterStats()

    def subscribe(self, system_id: int, msg_type: str | None, handler: Handler) -> None:
        """Call ``handler(msg, now)`` for every message of ``msg_type`` from ``system_id``."""
        self._handlers.setdefault((system_id, msg_type), []).append(handler)
        self._routes.clear()
        if msg_type is None:
            self._wants_all.add(system_id)
        elif msg_type in _MESSAGE_IDS:
            self._wanted.add((system_id, _MESSAGE_IDS[msg_type]))

    def wants(self, system_id: int, msg_id: int) -> bool:
        """True if a message ``msg_id`` from ``system_id`` has a handler, or is a HEARTBEAT."""
        return (
            msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT
            or (system_id, msg_id) in self._wanted
            or system_id in self._wants_all
        )

    def _route(self, key: tuple[int, str]) -> list[Handler]:
        route = self._routes.get(key)
        if route is None:
            route = self._routes[key] = self._handlers.get(key, []) + self._handlers.get(
                (key[0], None), []
            )
        return route

    def dispatch(self, msg: Message, now: float) -> None:
        """Route one message; a failing handler is logged with its traceback and counted."""
        sysid = msg.get_srcSystem()
        by_system = self.stats.by_system
        by_system[sysid] = by_system.get(sysid, 0) + 1
        handlers = self._route((sysid, msg.get_type()))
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
    """One bound datagram link (udpin): admits each vehicle from the address it was discovered at.

    Datagrams from addresses no vehicle was discovered at share one decoder (a
    datagram holds whole frames, so no parser state is kept per stranger); each
    discovered address gets its own codec (its outgoing sequence numbers). Frames the
    router does not want (:meth:`Router.wants`) are skipped before decoding (counted
    in :attr:`ignored`). Every decoded message passes the endpoint's :class:`~ecfleet.fleet.gcs.peers.PeerTable`
    before routing, and nothing is ever sent to an address that is not a
    discovered vehicle's.

    Parameters
    ----------
    link : DatagramLink
        The bound link; this endpoint's :meth:`run` is its only reader.
    router : Router
        Where admitted messages go.
    clock : Clock
        Timestamps for the router (controller seconds).
    system_id, component_id : int
        Our ids, stamped on every message we encode.
    vehicles : iterable of int
        System ids flown on this endpoint; other ids are dropped.
    on_event : callable, optional
        Receives the trust boundary's events (foreign sources, duplicate system ids).
    signing : LinkSigning, optional
        Signs everything sent and drops what is not correctly signed, before the trust boundary.
    on_turn : callable, optional
        Called after each datagram (the fleet link takes a due streaming tick there, so the
        setpoint stream does not wait behind every other reader's turn).
    """

    def __init__(
        self,
        link: DatagramLink,
        router: Router,
        clock: Clock,
        system_id: int,
        component_id: int,
        vehicles: Iterable[int],
        on_event: Callable[[FleetEvent], None] | None = None,
        signing: LinkSigning | None = None,
        on_turn: Callable[[], None] | None = None,
    ) -> None:
        self.link = link
        self._on_turn = on_turn
        self.router = router
        self.clock = clock
        self.system_id = system_id
        self.component_id = component_id
        self.peers = PeerTable(vehicles)
        self._on_event = on_event or (lambda event: None)
        self.signing = signing
        # One set of counters for all the codecs of this endpoint (read every streaming tick).
        self.stats = CodecStats()
        self._stranger = MavlinkCodec(system_id, component_id, signing, self.stats)
        self._codecs: dict[Address, MavlinkCodec] = {}
        self.unsent = 0

    @property
    def messages_in(self) -> int:
        """Messages decoded on this endpoint (admitted or not)."""
        return self.stats.messages_in

    @property
    def messages_out(self) -> int:
        """Messages encoded on this endpoint."""
        return self.stats.messages_out

    @property
    def bad_frames(self) -> int:
        """Frames that failed to decode on this endpoint."""
        return self.stats.bad_frames

    @property
    def ignored(self) -> int:
        """Frames skipped undecoded on this endpoint (no handler wants them)."""
        return self.stats.ignored

    def knows(self, system_id: int) -> bool:
        """True once ``system_id`` was discovered here (so we can reply to it)."""
        return system_id in self.peers.address_of

    def feed(self, data: bytes, address: Address) -> None:
        """Decode one datagram from ``address``, admit its messages and route them."""
        now = self.clock.now()
        codec = self._codecs.get(address, self._stranger)
        for msg in codec.feed_datagram(data, self.router.wants):
            verdict = self.peers.admit(msg, address, now)
            for event in verdict.events:
                self._on_event(event)
            if verdict.reason is None:
                if address not in self._codecs:  # just discovered
                    self._codecs[address] = MavlinkCodec(
                        self.system_id, self.component_id, self.signing, self.stats
                    )
                self.router.dispatch(msg, now)

    async def run(self) -> None:
        """Read datagrams until the link closes, giving the event loop a turn every few of them.

        A queue filled by a burst (200 vehicles' telemetry) is otherwise drained in one go,
        and the setpoint stream waits for the whole of it.
        """
        handled = 0
        while True:
            try:
                data, address = await self.link.recv()
            except ConnectionError:
                return
            self.feed(data, address)
            if self._on_turn is not None:
                self._on_turn()
            handled += 1
            if handled % YIELD_EVERY == 0:
                await asyncio.sleep(0)

    def send(self, system_id: int, msg: Message) -> bool:
        """Encode ``msg`` for the address ``system_id`` was discovered at; False if it was not yet."""
        address = self.peers.address_of.get(system_id)
        if address is None:
            self.unsent += 1
            return False
        self.link.send(self._codecs[address].encode(msg), address)
        return True

    def broadcast(self, msg: Message) -> int:
        """Send ``msg`` once to each discovered vehicle address; return how many."""
        addresses = self.peers.addresses
        for address in addresses:
            self.link.send(self._codecs[address].encode(msg), address)
        return len(addresses)
