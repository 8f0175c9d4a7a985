"""The fault link: loss within binomial bounds, duplicates, latency in order, both directions."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from ecfleet.errors import ParameterError
from ecfleet.fleet.mavlink import virtual_time
from ecfleet.fleet.mavlink.memnet import MemoryNetwork
from ecfleet.fleet.mavlink.transport import Faults, FaultyLink, UdpLink

N = 4000
BURST = 20  # datagrams sent each way per 10 ms


def _bound(n: int, p: float) -> float:
    """Six standard deviations of a binomial count: a correct link fails this about once in 1e9."""
    return 6.0 * math.sqrt(n * p * (1.0 - p)) + 1.0


async def _exchange(
    faults_out: Faults, faults_in: Faults, seed: int
) -> tuple[FaultyLink, list[tuple[float, int]], list[tuple[float, int]], dict[int, float]]:
    """Send N numbered datagrams each way through one fault link; return when each arrived."""
    net = MemoryNetwork()
    loop = asyncio.get_running_loop()
    inner, peer = await net.bind("mem", 1), await net.bind("mem", 2)
    link = FaultyLink(inner, np.random.default_rng(seed), send=faults_out, receive=faults_in)
    sent_at: dict[int, float] = {}
    at_peer: list[tuple[float, int]] = []
    at_link: list[tuple[float, int]] = []

    async def drain(source: object, into: list[tuple[float, int]]) -> None:
        while True:
            data, _ = await source.recv()  # type: ignore[attr-defined]
            into.append((loop.time(), int.from_bytes(data, "big")))

    async with asyncio.TaskGroup() as tg:
        readers = [tg.create_task(drain(peer, at_peer)), tg.create_task(drain(link, at_link))]
        for i in range(N):
            sent_at[i] = loop.time()
            link.send(i.to_bytes(4, "big"), peer.local_address)
            peer.send(i.to_bytes(4, "big"), link.local_address)
            if i % BURST == BURST - 1:
                await asyncio.sleep(0.01)
        await asyncio.sleep(1.0 + faults_out.latency + faults_in.latency)
        for r in readers:
            r.cancel()
    link.close()
    peer.close()
    return link, at_peer, at_link, sent_at


@pytest.mark.parametrize("loss", [0.2, 0.4])
def test_loss_each_way_is_binomial_and_seeded(seed: int, loss: float) -> None:
    faults = Faults(loss=loss)
    link, at_peer, at_link, _ = virtual_time.run(_exchange(faults, faults, seed))
    for stats, arrived in ((link.sent, at_peer), (link.received, at_link)):
        assert stats.seen == N and stats.duplicated == 0
        assert abs(stats.dropped - N * loss) <= _bound(N, loss)
        assert len(arrived) == N - stats.dropped
        numbers = [i for _, i in arrived]
        assert numbers == sorted(set(numbers))  # no latency: in order, no copies
    # The two directions draw from independent streams: they do not drop the same datagrams.
    out = {i for _, i in at_peer}
    back = {i for _, i in at_link}
    assert out != back
    _, peer2, link2, _ = virtual_time.run(_exchange(faults, faults, seed))
    assert (peer2, link2) == (at_peer, at_link)  # the seed fixes every draw (virtual time, too)


def test_duplicates_are_counted_and_delivered_twice(seed: int) -> None:
    faults = Faults(duplicate=0.1)
    link, at_peer, at_link, _ = virtual_time.run(_exchange(faults, faults, seed))
    for stats, arrived in ((link.sent, at_peer), (link.received, at_link)):
        assert stats.dropped == 0
        assert abs(stats.duplicated - N * 0.1) <= _bound(N, 0.1)
        assert len(arrived) == N + stats.duplicated
        numbers = [i for _, i in arrived]
        counts = np.bincount(numbers, minlength=N)
        assert set(counts.tolist()) <= {1, 2} and int((counts == 2).sum()) == stats.duplicated


def test_latency_holds_every_datagram_and_keeps_the_order(seed: int) -> None:
    out, back = Faults(latency=0.05, loss=0.1), Faults(latency=0.2, duplicate=0.05)
    link, at_peer, at_link, sent_at = virtual_time.run(_exchange(out, back, seed))
    for arrived, latency in ((at_peer, 0.05), (at_link, 0.2)):
        numbers = [i for _, i in arrived]
        assert numbers == sorted(numbers)  # delayed, never reordered
        delays = np.array([t - sent_at[i] for t, i in arrived])
        assert delays.min() >= latency - 1e-6
        assert delays.max() <= latency + 0.01  # on a virtual clock nothing else adds delay
    assert link.sent.dropped > 0 and link.received.duplicated > 0


def test_a_closed_fault_link_ends_its_reader(seed: int) -> None:
    async def scenario() -> bool:
        net = MemoryNetwork()
        link = FaultyLink(
            await net.bind("mem", 1), np.random.default_rng(seed), receive=Faults(latency=0.1)
        )
        reader = asyncio.ensure_future(link.recv())
        await asyncio.sleep(0.01)
        link.close()
        with pytest.raises(ConnectionError):
            await reader
        return True

    assert virtual_time.run(scenario())


def test_the_same_fault_link_works_on_udp(seed: int) -> None:
    async def scenario() -> tuple[int, int, int]:
        a = FaultyLink(
            await UdpLink.bind("127.0.0.1", 0),
            np.random.default_rng(seed),
            send=Faults(loss=0.5),
            receive=Faults(duplicate=1.0),
        )
        b = await UdpLink.bind("127.0.0.1", 0)
        try:
            for i in range(200):
                a.send(bytes([i]), b.local_address)
            b.send(b"x", a.local_address)
            got = []
            async with asyncio.timeout(5.0):
                got.append(await a.recv())
                got.append(await a.recv())  # the duplicate
                for _ in range(200 - a.sent.dropped):  # every datagram the loss let through
                    await b.recv()
            return a.sent.dropped, b.stats.datagrams_in, len(got)
        finally:
            a.close()
            b.close()

    dropped, delivered, got = asyncio.run(scenario())
    assert abs(dropped - 100) <= _bound(200, 0.5) and delivered == 200 - dropped and got == 2


@pytest.mark.parametrize(
    ("field", "value"), [("loss", 1.5), ("duplicate", -0.1), ("latency", -1.0), ("loss", True)]
)
def test_bad_fault_values_name_the_field(field: str, value: object) -> None:
    with pytest.raises(ParameterError, match=f"'{field}' parameter of Faults"):
        Faults(**{field: value})  # type: ignore[arg-type]
