"""An in-memory datagram network: links bound to addresses, per-sender faults, endpoints silenced at will."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ecfleet.fleet.mavlink.errors import PortInUse
from ecfleet.fleet.mavlink.transport import (
    DEFAULT_QUEUE,
    Address,
    CorruptingLink,
    DatagramLink,
    Faults,
    FaultyLink,
    QueuedLink,
)

__all__ = ["LinkFaults", "MemoryLink", "MemoryNetwork", "NetworkStats"]

# Port 0 picks the lowest free port from here up, per host (deterministic, like a fresh machine).
FIRST_FREE_PORT = 32768


@dataclass
class NetworkStats:
    """Counters of a :class:`MemoryNetwork`.

    Attributes
    ----------
    delivered : int
        Datagrams put in a receiver's queue (including those its full queue then dropped).
    undeliverable : int
        Datagrams sent to an address no link is bound to.
    blocked : int
        Datagrams dropped because their sender or destination is blocked.
    """

    delivered: int = 0
    undeliverable: int = 0
    blocked: int = 0


@dataclass
class LinkFaults:
    """The fault wrappers installed on what one address sends (see :meth:`MemoryNetwork.faults`).

    Attributes
    ----------
    faulty : FaultyLink
        Drops, duplicates and delays datagrams (its ``sent`` counters).
    corrupting : CorruptingLink
        Flips one byte of each datagram with its ``rate`` (``corrupted`` counts them), before
        the loss draw.
    """

    faulty: FaultyLink
    corrupting: CorruptingLink

    @property
    def dropped(self) -> int:
        """Datagrams the fault link dropped."""
        return self.faulty.sent.dropped

    @property
    def corrupted(self) -> int:
        """Datagrams the corruption wrapper altered."""
        return self.corrupting.corrupted


class _Wire:
    """The bare path from one link into the network: the innermost link the fault wrappers wrap."""

    def __init__(self, network: MemoryNetwork, link: MemoryLink) -> None:
        self._network = network
        self._link = link

    async def recv(self) -> tuple[bytes, Address]:
        return await self._link.recv()

    def send(self, data: bytes, address: Address) -> None:
        self._network._route(bytes(data), self._link.local_address, address)

    def close(self) -> None:
        self._link.close()

    @property
    def local_address(self) -> Address:
        return self._link.local_address


class MemoryLink(QueuedLink):
    """A link bound on a :class:`MemoryNetwork` (create it with :meth:`MemoryNetwork.bind`)."""

    def __init__(self, network: MemoryNetwork, address: Address, maxsize: int) -> None:
        super().__init__(maxsize)
        self._network = network
        self._address = address
        self.outbound: DatagramLink = _Wire(network, self)

    @property
    def local_address(self) -> Address:
        return self._address

    def send(self, data: bytes, address: Address) -> None:
        if self.closed:
            return
        self.stats.datagrams_out += 1
        self.stats.bytes_out += len(data)
        self.outbound.send(data, address)

    def close(self) -> None:
        if not self.closed:
            self._network._release(self)
        self._mark_closed()


class MemoryNetwork:
    """Datagram links in one process, addressed like UDP sockets, for deterministic whole-system tests.

    ``await net.bind(host, port)`` has the signature of
    :data:`~ecfleet.fleet.mavlink.transport.LinkFactory`, so it can replace UDP
    wherever a ``bind`` is injected. A datagram is delivered, synchronously and in
    send order, to the link bound at its destination; a datagram to an address
    nobody is bound to is dropped and counted. Hosts are plain names: no
    resolution, ``"127.0.0.1"`` and ``"localhost"`` are different hosts.

    Parameters
    ----------
    maxsize : int
        Receive queue bound of every link (a full queue drops and counts).
    """

    def __init__(self, maxsize: int = DEFAULT_QUEUE) -> None:
        self.maxsize = maxsize
        self.stats = NetworkStats()
        self._links: dict[Address, MemoryLink] = {}
        self._blocked: set[Address] = set()

    async def bind(self, host: str, port: int) -> MemoryLink:
        """Bind a link at ``(host, port)``; port 0 picks a free one.

        Raises
        ------
        PortInUse
            If a link is already bound there.
        """
        if port == 0:
            port = FIRST_FREE_PORT
            while (host, port) in self._links:
                port += 1
        address = (host, port)
        if address in self._links:
            raise PortInUse(host, port)
        link = MemoryLink(self, address, self.maxsize)
        self._links[address] = link
        return link

    def faults(
        self,
        address: Address,
        rng: np.random.Generator,
        loss: float = 0.0,
        corruption: float = 0.0,
        duplicate: float = 0.0,
        latency: float = 0.0,
    ) -> LinkFaults:
        """Make what the link bound at ``address`` sends faulty (replacing earlier faults).

        Parameters
        ----------
        address : tuple of (str, int)
            The sending link's address.
        rng : numpy.random.Generator
            Source of the faults (seeded by the caller).
        loss, duplicate, latency : float
            As in :class:`~ecfleet.fleet.mavlink.transport.Faults` (latency in seconds).
        corruption : float
            Probability in [0, 1] that a datagram has one byte flipped (before the loss draw).

        Returns
        -------
        LinkFaults
            The wrappers, with their counters.

        Raises
        ------
        KeyError
            If no link is bound at ``address``.
        """
        link = self._links[address]
        faulty = FaultyLink(_Wire(self, link), rng, send=Faults(loss, duplicate, latency))
        faults = LinkFaults(faulty, CorruptingLink(faulty, corruption, rng))
        link.outbound = faults.corrupting
        return faults

    def block(self, address: Address) -> None:
        """Silence ``address``: nothing it sends and nothing sent to it gets through (counted)."""
        self._blocked.add(address)

    def unblock(self, address: Address) -> None:
        """Let ``address`` talk again."""
        self._blocked.discard(address)

    def forge(self, data: bytes, source: Address, destination: Address) -> None:
        """Deliver ``data`` to ``destination`` as if ``source`` sent it (a raw-socket attacker)."""
        self._route(data, source, destination)

    @property
    def addresses(self) -> list[Address]:
        """Addresses currently bound, in bind order."""
        return list(self._links)

    def _route(self, data: bytes, source: Address, destination: Address) -> None:
        if source in self._blocked or destination in self._blocked:
            self.stats.blocked += 1
            return
        link = self._links.get(destination)
        if link is None:
            self.stats.undeliverable += 1
            return
        self.stats.delivered += 1
        link.deliver(data, source)

    def _release(self, link: MemoryLink) -> None:
        if self._links.get(link.local_address) is link:
            del self._links[link.local_address]
