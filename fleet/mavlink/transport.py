"""Datagram transports behind one small Protocol: asyncio UDP, an in-memory pair, fault wrappers."""

from __future__ import annotations

import asyncio
import errno
import socket
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ecfleet.fleet.mavlink.errors import PortInUse

Address = tuple[str, int]

DEFAULT_QUEUE = 4096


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


class _QueueReceiver:
    """Bounded receive queue shared by the UDP and in-memory links."""

    def __init__(self, maxsize: int) -> None:
        self._queue: asyncio.Queue[object] = asyncio.Queue(maxsize=maxsize + 1)
        self._maxsize = maxsize
        self.stats = LinkStats()
        self.closed = False

    def _deliver(self, data: bytes, address: Address) -> None:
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


class UdpLink(_QueueReceiver):
    """An asyncio UDP socket with a bounded receive queue.

    Create it with :meth:`bind` inside a running event loop.
    """

    def __init__(self, maxsize: int = DEFAULT_QUEUE) -> None:
        super().__init__(maxsize)
        self._transport: asyncio.DatagramTransport | None = None

    @classmethod
    async def bind(
        cls, host: str = "127.0.0.1", port: int = 0, maxsize: int = DEFAULT_QUEUE
    ) -> UdpLink:
        """Bind a UDP socket on ``host:port`` (0 picks a free port).

        Raises
        ------
        PortInUse
            If the port is already bound by another socket.
        """
        link = cls(maxsize)
        loop = asyncio.get_running_loop()
        try:
            transport, _ = await loop.create_datagram_endpoint(
                lambda: _UdpProtocol(link), local_addr=(host, port)
            )
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise PortInUse(host, port) from None
            raise
        link._transport = transport  # type: ignore[assignment]
        return link

    @property
    def local_address(self) -> Address:
        assert self._transport is not None
        host, port = self._transport.get_extra_info("sockname")[:2]
        return (host, port)

    def send(self, data: bytes, address: Address) -> None:
        if self.closed or self._transport is None:
            return
        try:
            self._transport.sendto(data, address)
        except OSError:
            self.stats.send_errors += 1
            return
        self.stats.datagrams_out += 1
        self.stats.bytes_out += len(data)

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
        self._mark_closed()


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, link: UdpLink) -> None:
        self._link = link

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self._link._deliver(data, (addr[0], addr[1]))

    def error_received(self, exc: Exception) -> None:
        # ICMP port-unreachable on loopback when the peer is not listening yet: count, carry on.
        self._link.stats.send_errors += 1


class MemoryLink(_QueueReceiver):
    """One end of an in-memory datagram pair (see :func:`memory_pair`)."""

    def __init__(self, address: Address, maxsize: int = DEFAULT_QUEUE) -> None:
        super().__init__(maxsize)
        self._address = address
        self.peer: MemoryLink | None = None

    @property
    def local_address(self) -> Address:
        return self._address

    def send(self, data: bytes, address: Address) -> None:
        if self.closed or self.peer is None:
            return
        self.stats.datagrams_out += 1
        self.stats.bytes_out += len(data)
        self.peer._deliver(bytes(data), self._address)

    def close(self) -> None:
        self._mark_closed()


def memory_pair(maxsize: int = DEFAULT_QUEUE) -> tuple[MemoryLink, MemoryLink]:
    """Two in-memory links joined back to back (addresses ``mem:1`` and ``mem:2``)."""
    a = MemoryLink(("mem", 1), maxsize)
    b = MemoryLink(("mem", 2), maxsize)
    a.peer, b.peer = b, a
    return a, b


class LossyLink:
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
        self.inner = inner
        self.loss = float(loss)
        self.rng = rng
        self.dropped = 0

    async def recv(self) -> tuple[bytes, Address]:
        return await self.inner.recv()

    def send(self, data: bytes, address: Address) -> None:
        if self.rng.random() < self.loss:
            self.dropped += 1
            return
        self.inner.send(data, address)

    def close(self) -> None:
        self.inner.close()

    @property
    def local_address(self) -> Address:
        return self.inner.local_address


class CorruptingLink:
    """Wrap a link and flip one random byte of each outgoing datagram with probability ``rate``."""

    def __init__(self, inner: DatagramLink, rate: float, rng: np.random.Generator) -> None:
        self.inner = inner
        self.rate = float(rate)
        self.rng = rng
        self.corrupted = 0

    async def recv(self) -> tuple[bytes, Address]:
        return await self.inner.recv()

    def send(self, data: bytes, address: Address) -> None:
        if data and self.rng.random() < self.rate:
            buf = bytearray(data)
            i = int(self.rng.integers(len(buf)))
            buf[i] ^= int(self.rng.integers(1, 256))
            data = bytes(buf)
            self.corrupted += 1
        self.inner.send(data, address)

    def close(self) -> None:
        self.inner.close()

    @property
    def local_address(self) -> Address:
        return self.inner.local_address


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
