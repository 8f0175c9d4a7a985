"""The real Fleet flies the real FleetSimulator over an in-memory network under virtual time."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field

import numpy as np
import pytest

from ecfleet.fleet.gcs.link import Fleet
from ecfleet.fleet.mavlink import virtual_time
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.errors import PortInUse
from ecfleet.fleet.mavlink.memnet import LinkFaults, MemoryNetwork
from ecfleet.fleet.sim.simulator import FleetSimulator
from ecfleet.missions.run.sim_setup import example_sim_config
from ecfleet.records import Setpoint

from support.fleet import fleet_config
from support.recorder import Recorder

SPEEDUP = 5.0  # only sets the simulator's tick (0.1 s); virtual time costs no real time anyway


@dataclass
class Flight:
    """What one memory-network flight left behind."""

    observer: Recorder
    fleet: Fleet
    sim: FleetSimulator
    net: MemoryNetwork
    faults: list[LinkFaults] = field(default_factory=list)
    arrived: dict[int, float] = field(default_factory=dict)


Body = Callable[[Flight], Awaitable[None]]


async def _all(coros: list[Awaitable[None]]) -> None:
    async with asyncio.TaskGroup() as tg:
        for c in coros:
            tg.create_task(c)  # type: ignore[arg-type]


async def _mission(f: Flight) -> None:
    """Arm, take off, offboard to distinct targets, land, every vehicle at once."""
    fleet, ids = f.fleet, f.fleet.vehicle_ids
    await _all([fleet.arm(v) for v in ids])
    await _all([fleet.takeoff(v, 2.5) for v in ids])
    start = {v: fleet.telemetry(v) for v in ids}
    await _all(
        [fleet.start_offboard(Setpoint(v, start[v].north, start[v].east, -5.0)) for v in ids]
    )
    targets = {v: Setpoint(v, 20.0 + 10.0 * i, 30.0, -4.0 - i) for i, v in enumerate(ids)}
    for sp in targets.values():
        fleet.set_target(sp)

    def distance(v: int) -> float:
        t, sp = f.sim.truth(v), targets[v]
        return math.dist((t.north, t.east, -t.up), (sp.north, sp.east, sp.down))

    assert await fleet.wait_until(lambda: all(distance(v) < 0.3 for v in ids), 60.0)
    f.arrived = {v: distance(v) for v in ids}
    await _all([fleet.land(v) for v in ids])
    assert await fleet.wait_until(
        lambda: all(not fleet.state(v).armed and f.sim.truth(v).landed for v in ids), 60.0
    )


def fly(
    seed: int,
    n: int,
    body: Body = _mission,
    loss: float = 0.0,
    corruption: float = 0.0,
    **config: float,
) -> Flight:
    async def scenario() -> Flight:
        net = MemoryNetwork()
        rng = np.random.default_rng(seed)
        cfg = example_sim_config(n_vehicles=n)
        clock = ScaledClock(SPEEDUP)
        observer = Recorder()
        async with (
            Fleet(fleet_config(cfg, **config), clock, observer, bind=net.bind) as fleet,
            FleetSimulator(cfg, clock=clock, rng=rng, bind=net.bind) as sim,
        ):
            flight = Flight(observer, fleet, sim, net)
            if loss or corruption:
                fault_rng = np.random.default_rng([seed, 1])
                for address in net.addresses:  # both ways: the fleet's links and the vehicles'
                    flight.faults.append(
                        net.faults(address, fault_rng, loss=loss, corruption=corruption)
                    )
            await sim.wait_ready()
            await fleet.wait_connected(timeout=30.0)
            await body(flight)
        return flight

    return virtual_time.run(scenario())


def test_fleet_flies_the_simulator_over_the_memory_network(seed: int) -> None:
    f = fly(seed, 6)
    assert len(f.arrived) == 6 and max(f.arrived.values()) < 0.3
    stats = f.fleet.stats
    assert stats.bad_frames == 0 and stats.observer_errors == 0 and stats.late_setpoints == 0
    assert f.net.stats.undeliverable == 0 and f.sim.errors == 0
    kinds = {e.kind for e in f.observer.events}
    assert "mode" in kinds and "vehicle_lost" not in kinds and "link_stall" not in kinds
    # Every command went through on its first attempt: nothing is lost on this network. (The
    # pre-flight's fire-and-forget REQUEST_MESSAGE for a home or origin not yet heard is acked
    # with attempt 0: nothing waits for that ACK.)
    retried = {r.attempt for r in f.observer.commands if r.name != "REQUEST_MESSAGE"}
    assert retried == {1}


def test_same_seed_gives_identical_telemetry(seed: int) -> None:
    first, second = fly(seed, 4), fly(seed, 4)
    assert len(first.observer.telemetry) > 200
    assert first.observer.telemetry == second.observer.telemetry
    assert first.observer.commands == second.observer.commands
    assert first.observer.readings == second.observer.readings
    other = fly(seed + 1, 4)  # the seed matters: it draws the sensor noise
    assert [r.value for r in other.observer.readings] != [r.value for r in first.observer.readings]


def test_commands_complete_through_20_percent_loss(seed: int) -> None:
    # 20 % loss each way: one attempt fails with probability 1 - 0.8^2 = 0.36, so eleven attempts
    # all fail with probability 1.3e-5; ten heartbeats in a row are lost with probability 1e-7.
    f = fly(seed, 6, loss=0.2, command_retries=10, heartbeat_timeout=10.0)
    assert len(f.arrived) == 6
    assert sum(x.dropped for x in f.faults) > 1000
    assert max(r.attempt for r in f.observer.commands) > 1  # retries carried the commands
    assert "vehicle_lost" not in {e.kind for e in f.observer.events}


def test_corruption_is_counted_as_bad_frames_never_raised(seed: int) -> None:
    f = fly(seed, 4, corruption=0.1, command_retries=10, heartbeat_timeout=10.0)
    assert len(f.arrived) == 4
    corrupted = sum(x.corrupted for x in f.faults)
    assert corrupted > 100
    assert f.fleet.stats.bad_frames > 0 and f.fleet.stats.observer_errors == 0
    assert f.sim.errors == 0


def test_memory_network_binds_routes_and_counts() -> None:
    async def scenario() -> None:
        net = MemoryNetwork()
        a = await net.bind("gcs", 14540)
        b = await net.bind("gcs", 0)
        c = await net.bind("gcs", 0)
        assert b.local_address != c.local_address and 0 not in (b.local_address[1],)
        with pytest.raises(PortInUse):
            await net.bind("gcs", 14540)
        b.send(b"hello", ("gcs", 14540))
        assert await a.recv() == (b"hello", b.local_address)
        b.send(b"lost", ("nobody", 1))
        assert net.stats.undeliverable == 1
        net.block(a.local_address)
        b.send(b"silenced", a.local_address)
        a.send(b"silenced", b.local_address)
        assert net.stats.blocked == 2
        net.unblock(a.local_address)
        a.send(b"back", b.local_address)
        assert await b.recv() == (b"back", a.local_address)
        a.close()
        b.send(b"late", ("gcs", 14540))
        assert net.stats.undeliverable == 2
        assert (await net.bind("gcs", 14540)).local_address == ("gcs", 14540)  # released

    virtual_time.run(scenario())


def test_virtual_time_jumps_to_the_next_timer() -> None:
    async def scenario() -> tuple[float, float]:
        loop = asyncio.get_running_loop()
        clock = ScaledClock(10.0)
        t0 = clock.now()
        await clock.sleep(3600.0)  # an hour of clock time, 360 s of loop time
        return clock.now() - t0, loop.time()

    elapsed, loop_time = virtual_time.run(scenario())
    assert elapsed == pytest.approx(3600.0) and loop_time == pytest.approx(360.0)


def test_configured_telemetry_carries_only_what_the_link_reads(seed: int) -> None:
    """After configure_telemetry the unread streams stop and the position comes at the asked rate."""
    seen: dict[str, dict[int, int]] = {}

    async def body(f: Flight) -> None:
        fleet, ids = f.fleet, f.fleet.vehicle_ids

        def count(msg: object, now: float) -> None:
            kind = seen.setdefault(msg.get_type(), {})  # type: ignore[attr-defined]
            sysid = msg.get_srcSystem()  # type: ignore[attr-defined]
            kind[sysid] = kind.get(sysid, 0) + 1

        for v in ids:
            fleet.subscribe(v, None, count)
        await fleet.clock.sleep(5.0)
        assert all(seen["ATTITUDE"].get(v, 0) > 20 for v in ids)  # PX4's default streams
        problems = await asyncio.gather(*(fleet.configure_telemetry(v) for v in ids))
        assert problems == [[] for _ in ids]
        await fleet.clock.sleep(1.0)  # what was in flight has arrived
        seen.clear()
        await fleet.clock.sleep(20.0)

    f = fly(seed, 3, body, position_rate_hz=4.0)
    assert f.fleet.stats.ignored > 0  # ATTITUDE and the like, before they were turned off
    for name in ("ATTITUDE", "VFR_HUD", "ALTITUDE", "SYSTEM_TIME", "GPS_RAW_INT"):
        assert name not in seen, (name, seen.get(name))
    assert "GLOBAL_POSITION_INT" not in seen and "MISSION_CURRENT" not in seen
    for v in f.fleet.vehicle_ids:
        assert 78 <= seen["LOCAL_POSITION_NED"][v] <= 82  # 4 Hz over 20 s
        assert seen["HEARTBEAT"][v] >= 19 and 19 <= seen["EXTENDED_SYS_STATE"][v] <= 21
        assert seen["BATTERY_STATUS"][v] >= 19 and seen["NAMED_VALUE_FLOAT"][v] > 20
