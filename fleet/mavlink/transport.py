"""Datagram transports behind one small Protocol: UDP on the event loop, and fault wrappers."""

from __future__ import annotations

import asyncio
import errno
import socket
from collections.abc import Awaitable, Callable, Iterable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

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
    """Base of the UDP and in-memory links: a bounded receive queue and the link's counters."""

    def __init__(self, maxsize: int) -> None:
        self._queue: asyncio.Queue[object] = asyncio.Queue(maxsize=maxsize + 1)
        self._maxsize = maxsize
        self.stats = LinkStats()
        self.closed = False

    def deliver(self, data: bytes, address: Address) -> None:
        """Queue one datagram received from ``address`` (dropped and counted when the queue is full)."""
        if self.closed:
            return
        if self._queue.qsize() >= self._maxsize:
            self.stats.dropped_in += 1
            return
        self.stats.datagrams_in += 1
        self.stats.bytes_in += len(data)
        self._queue.put_nowait((data, address))

    async def recv(self) -> tuple[bytes, Address]:
        if self.closed and self._queue.empty():
            raise ConnectionError("link closed")
        item = await self._queue.get()
        if item is _CLOSED:
            self._queue.put_nowait(_CLOSED)
            raise ConnectionError("link closed")
        return item  # type: ignore[return-value]

    def _mark_closed(self) -> None:
        if not self.closed:
            self.closed = True
            self._queue.put_nowait(_CLOSED)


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


class LossyLink(_OutboundFilter):
    """Wrap a link and drop each outgoing datagram with probability ``loss``.

    Parameters
    ----------
    inner : DatagramLink
        The link to wrap.
    loss : float
        Drop probability in [0, 1].
    rng : numpy.random.Generator
        Source of randomness (seeded by the caller).
    """

    def __init__(self, inner: DatagramLink, loss: float, rng: np.random.Generator) -> None:
        super().__init__(inner)
        self.loss = float(loss)
        self.rng = rng
        self.dropped = 0

    def send(self, data: bytes, address: Address) -> None:
        if self.rng.random() < self.loss:
            self.dropped += 1
            return
        self.inner.send(data, address)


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
