"""Datagram transports behind one small Protocol: UDP on the event loop, and fault wrappers."""

from __future__ import annotations

import asyncio
import errno
import math
import socket
from collections import deque
from collections.abc import Awaitable, Callable, Iterable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from ecfleet.errors import ParameterError
from ecfleet.fleet.mavlink.errors import HostUnavailable, PortInUse

Address = tuple[str, int]

DEFAULT_QUEUE = 4096
# Datagrams read per readiness event, and the kernel receive queue asked for (bytes).
READ_BATCH = 64
RECEIVE_BUFFER = 4 * 1024 * 1024
MAX_DATAGRAM = 65535


class DatagramLink(Protocol):
    """A datagram endpoint: one reader awaits ``recv``; anyone may ``send``."""

    async def recv(self) -> tuple[bytes, Address]:
        """Wait for the next datagram and the address it came from."""
        ...

    def send(self, data: bytes, address: Address) -> None:
        """Send one datagram to ``address`` without blocking."""
        ...

    def close(self) -> None:
        """Release the endpoint; pending and later ``recv`` calls raise ``ConnectionError``."""
        ...

    @property
    def local_address(self) -> Address:
        """The address this endpoint is bound to."""
        ...


# Opens one datagram link bound to (host, port); port 0 picks a free one. UdpLink.bind is one.
LinkFactory = Callable[[str, int], Awaitable["DatagramLink"]]


@dataclass
class LinkStats:
    """Counters of one link: datagrams and bytes each way, and datagrams dropped on a full queue."""

    datagrams_in: int = 0
    datagrams_out: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    dropped_in: int = 0
    send_errors: int = 0


_CLOSED = object()


class QueuedLink:
    """Base of the UDP and in-memory links: a bounded receive queue and the link's counters.

    The queue is a deque with a waiting reader's future rather than an ``asyncio.Queue``
    (a third of the cost per datagram, which the fleet link pays ~5,000 times a second).
    """

    def __init__(self, maxsize: int) -> None:
        self._items: deque[object] = deque()
        self._waiters: deque[asyncio.Future[None]] = deque()
        self._maxsize = maxsize
        self.stats = LinkStats()
        self.closed = False

    def _wake(self) -> None:
        while self._waiters:
            waiter = self._waiters.popleft()
            if not waiter.done():
                waiter.set_result(None)
                return

    def deliver(self, data: bytes, address: Address) -> None:
        """Queue one datagram received from ``address`` (dropped and counted when the queue is full)."""
        if self.closed:
            return
        if len(self._items) >= self._maxsize:
            self.stats.dropped_in += 1
            return
        self.stats.datagrams_in += 1
        self.stats.bytes_in += len(data)
        self._items.append((data, address))
        if self._waiters:
            self._wake()

    async def recv(self) -> tuple[bytes, Address]:
        while not self._items:
            if self.closed:
                raise ConnectionError("link closed")
            waiter = asyncio.get_running_loop().create_future()
            self._waiters.append(waiter)
            try:
                await waiter
            except asyncio.CancelledError:
                if waiter.done() and not waiter.cancelled():
                    self._wake()  # it was woken for an item: pass the turn on
                raise
        item = self._items.popleft()
        if item is _CLOSED:
            self._items.appendleft(_CLOSED)  # every later recv raises too
            raise ConnectionError("link closed")
        return item  # type: ignore[return-value]

    def _mark_closed(self) -> None:
        if not self.closed:
            self.closed = True
            self._items.append(_CLOSED)
            self._wake()


class UdpLink(QueuedLink):
    """A non-blocking UDP socket read by the event loop, with a bounded receive queue.

    Create it with :meth:`bind` inside a running event loop. Every readiness
    event drains up to :data:`READ_BATCH` datagrams from the kernel (asyncio's
    own datagram transport reads one per event, which lets the kernel queue
    overflow under load), and the socket asks for a :data:`RECEIVE_BUFFER`
    kernel queue (capped by ``net.core.rmem_max``).
    """

    def __init__(self, sock: socket.socket, maxsize: int = DEFAULT_QUEUE) -> None:
        super().__init__(maxsize)
        self._sock = sock
        self._loop = asyncio.get_running_loop()
        self._loop.add_reader(sock.fileno(), self._read_ready)
        host, port = sock.getsockname()[:2]
        self._address: Address = (host, port)

    @classmethod
    async def bind(
        cls, host: str = "127.0.0.1", port: int = 0, maxsize: int = DEFAULT_QUEUE
    ) -> UdpLink:
        """Bind a UDP socket on ``host:port`` (0 picks a free port).

        Raises
        ------
        PortInUse
            If the port is already bound by another socket.
        HostUnavailable
            If ``host`` does not resolve, or is not an address of this machine.
        """
        loop = asyncio.get_running_loop()
        try:
            infos = await loop.getaddrinfo(
                host, port, type=socket.SOCK_DGRAM, flags=socket.AI_PASSIVE
            )
        except socket.gaierror as exc:
            raise HostUnavailable(host, f"does not resolve ({exc.strerror})") from None
        # IPv4 first, as the simulator resolves its peers in IPv4.
        infos.sort(key=lambda info: info[0] != socket.AF_INET)
        family, kind, proto, _, address = infos[0]
        sock = socket.socket(family, kind, proto)
        try:
            sock.setblocking(False)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)
            sock.bind(address)
        except OSError as exc:
            sock.close()
            if exc.errno == errno.EADDRINUSE:
                raise PortInUse(host, port) from None
            if exc.errno == errno.EADDRNOTAVAIL:
                raise HostUnavailable(host, "is not an address of this machine") from None
            raise
        return cls(sock, maxsize)

    @property
    def local_address(self) -> Address:
        return self._address

    @property
    def udp_socket(self) -> socket.socket:
        """The bound socket (for a process that sends from this link's address)."""
        return self._sock

    def _read_ready(self) -> None:
        for _ in range(READ_BATCH):
            try:
                data, addr = self._sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                # ICMP port-unreachable on loopback when the peer is not listening yet: count, carry on.
                self.stats.send_errors += 1
                continue
            self.deliver(data, (addr[0], addr[1]))

    def send(self, data: bytes, address: Address) -> None:
        if self.closed:
            return
        try:
            self._sock.sendto(data, address)
        except OSError:  # a full send buffer or an unreachable peer: UDP drops, we count
            self.stats.send_errors += 1
            return
        self.stats.datagrams_out += 1
        self.stats.bytes_out += len(data)

    def close(self) -> None:
        if not self.closed:
            self._loop.remove_reader(self._sock.fileno())
            self._sock.close()
        self._mark_closed()


class _OutboundFilter:
    """A link whose sends pass through :meth:`send` of a subclass; receiving is the inner link's."""

    def __init__(self, inner: DatagramLink) -> None:
        self.inner = inner

    async def recv(self) -> tuple[bytes, Address]:
        return await self.inner.recv()

    def send(self, data: bytes, address: Address) -> None:
        self.inner.send(data, address)

    def close(self) -> None:
        self.inner.close()

    @property
    def local_address(self) -> Address:
        return self.inner.local_address


@dataclass(frozen=True)
class Faults:
    """What a :class:`FaultyLink` does to every datagram of one direction.

    Attributes
    ----------
    loss : float
        Probability in [0, 1] that a datagram is dropped.
    duplicate : float
        Probability in [0, 1] that a datagram that got through is delivered twice.
    latency : float
        Seconds (event-loop time) every datagram is held; order is kept.
    """

    loss: float = 0.0
    duplicate: float = 0.0
    latency: float = 0.0

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate"):
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not 0 <= value <= 1
            ):
                raise ParameterError(name, "Faults", "a float in [0, 1]", value)
        latency = self.latency
        if (
            isinstance(latency, bool)
            or not isinstance(latency, (int, float))
            or not 0 <= latency < math.inf
        ):
            raise ParameterError("latency", "Faults", "a finite float >= 0 (seconds)", latency)

    @property
    def active(self) -> bool:
        """True if this direction changes anything."""
        return bool(self.loss or self.duplicate or self.latency)


#: No faults at all (the default of each direction).
NO_FAULTS = Faults()


@dataclass
class FaultStats:
    """Counters of one direction of a :class:`FaultyLink`: datagrams seen, dropped, duplicated."""

    seen: int = 0
    dropped: int = 0
    duplicated: int = 0


class _FaultLine:
    """One direction of a fault link: loss and duplication drawn per datagram, then a delay line."""

    def __init__(
        self, faults: Faults, rng: np.random.Generator, sink: Callable[[bytes, Address], None]
    ) -> None:
        self.faults = faults
        self.rng = rng
        self.sink = sink
        self.stats = FaultStats()
        self._held: deque[tuple[float, bytes, Address]] = deque()
        self._timer: asyncio.TimerHandle | None = None

    @property
    def holding(self) -> bool:
        """True while delayed datagrams wait for their time."""
        return bool(self._held)

    def push(self, data: bytes, address: Address) -> None:
        """Pass one datagram through the faults to the sink (now, or after the latency)."""
        self.stats.seen += 1
        # Two draws per datagram whatever happens, so the stream of faults depends only on the count.
        u_loss, u_dup = self.rng.random(2)
        if u_loss < self.faults.loss:
            self.stats.dropped += 1
            return
        copies = 1
        if u_dup < self.faults.duplicate:
            self.stats.duplicated += 1
            copies = 2
        if not self.faults.latency:
            for _ in range(copies):
                self.sink(data, address)
            return
        loop = asyncio.get_running_loop()
        due = loop.time() + self.faults.latency
        self._held.extend([(due, data, address)] * copies)
        if self._timer is None:
            self._timer = loop.call_at(due, self._release)

    def _release(self) -> None:
        loop = asyncio.get_running_loop()
        now = loop.time()
        while self._held and self._held[0][0] <= now:
            _, data, address = self._held.popleft()
            self.sink(data, address)
        self._timer = loop.call_at(self._held[0][0], self._release) if self._held else None

    def close(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        self._held.clear()


def _retrieve(future: asyncio.Future[Any]) -> None:
    if not future.cancelled():
        future.exception()


class FaultyLink:
    """Wrap a link with loss, duplication and latency on what it sends and on what it receives.

    The one fault injector of the project: the simulator wraps its UDP or in-memory links
    in it (``ecfleet sim --loss``), and :meth:`MemoryNetwork.faults
    <ecfleet.fleet.mavlink.memnet.MemoryNetwork.faults>` puts it on what one address sends.
    Every datagram costs two draws of ``rng`` in its direction; delayed datagrams keep
    their order.

    Parameters
    ----------
    inner : DatagramLink
        The link to wrap.
    rng : numpy.random.Generator
        Source of the faults (seeded by the caller); each direction gets its own child.
    send, receive : Faults
        What happens to outgoing and to incoming datagrams.

    Attributes
    ----------
    sent, received : FaultStats
        Counters of each direction.
    """

    def __init__(
        self,
        inner: DatagramLink,
        rng: np.random.Generator,
        send: Faults = NO_FAULTS,
        receive: Faults = NO_FAULTS,
    ) -> None:
        self.inner = inner
        out_rng, in_rng = rng.spawn(2)
        self._out = _FaultLine(send, out_rng, inner.send)
        self._in = _FaultLine(receive, in_rng, self._arrive)
        self._arrived: deque[tuple[bytes, Address]] = deque()
        self._wake = asyncio.Event()
        self._reading: asyncio.Future[tuple[bytes, Address]] | None = None

    @property
    def sent(self) -> FaultStats:
        return self._out.stats

    @property
    def received(self) -> FaultStats:
        return self._in.stats

    def _arrive(self, data: bytes, address: Address) -> None:
        self._arrived.append((data, address))
        self._wake.set()

    async def recv(self) -> tuple[bytes, Address]:
        if not self._in.faults.active:
            return await self.inner.recv()
        while not self._arrived:
            if self._reading is None and not self._in.holding:  # nothing else to wait for
                self._in.push(*await self.inner.recv())
                continue
            if self._reading is None:
                self._reading = asyncio.ensure_future(self.inner.recv())
            waited: set[asyncio.Future[Any]] = {self._reading}
            wake: asyncio.Future[Any] | None = None
            if self._in.holding:  # a delayed datagram may come due before the next arrives
                self._wake.clear()
                wake = asyncio.ensure_future(self._wake.wait())
                waited.add(wake)
            try:
                # asyncio.wait, not await: cancelling recv must not cancel the read in flight.
                await asyncio.wait(waited, return_when=asyncio.FIRST_COMPLETED)
            finally:
                if wake is not None:
                    wake.cancel()
            if self._reading.done():
                reading, self._reading = self._reading, None
                self._in.push(*reading.result())  # ConnectionError once the inner link closed
        return self._arrived.popleft()

    def send(self, data: bytes, address: Address) -> None:
        self._out.push(data, address)

    def close(self) -> None:
        self._out.close()
        self._in.close()
        self.inner.close()
        if self._reading is not None:  # it ends with ConnectionError: retrieved, whoever awaits it
            self._reading.add_done_callback(_retrieve)

    @property
    def local_address(self) -> Address:
        return self.inner.local_address


class CorruptingLink(_OutboundFilter):
    """Wrap a link and flip one random byte of each outgoing datagram with probability ``rate``."""

    def __init__(self, inner: DatagramLink, rate: float, rng: np.random.Generator) -> None:
        super().__init__(inner)
        self.rate = float(rate)
        self.rng = rng
        self.corrupted = 0

    def send(self, data: bytes, address: Address) -> None:
        if data and self.rng.random() < self.rate:
            buf = bytearray(data)
            i = int(self.rng.integers(len(buf)))
            buf[i] ^= int(self.rng.integers(1, 256))
            data = bytes(buf)
            self.corrupted += 1
        self.inner.send(data, address)


def first_busy_udp_port(host: str, ports: Iterable[int]) -> int | None:
    """The first of ``ports`` that cannot be bound on ``host`` right now, or None if all are free."""
    for port in ports:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind((host, port))
            except OSError as exc:
                if exc.errno == errno.EADDRINUSE:
                    return port
                raise
    return None


def free_udp_base(
    count: int,
    rng: np.random.Generator,
    host: str = "127.0.0.1",
    low: int = 20000,
    high: int = 60000,
    attempts: int = 200,
) -> int:
    """A base port such that ``base .. base + count - 1`` are all free UDP ports on ``host`` now.

    Bases are drawn at random in ``[low, high - count)`` so that parallel users rarely collide.
    """
    for _ in range(attempts):
        base = int(rng.integers(low, high - count))
        if first_busy_udp_port(host, range(base, base + count)) is None:
            return base
    raise PortInUse(host, low)
