"""Loss detection: clock timeout and a real-time floor, over the memory network under virtual time."""

from __future__ import annotations

from collections.abc import Awaitable, Callable

import numpy as np

from ecfleet.fleet.gcs.config import MIN_LOSS_REAL
from ecfleet.fleet.gcs.link import Fleet
from ecfleet.fleet.mavlink import virtual_time
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.memnet import MemoryNetwork
from ecfleet.fleet.sim.simulator import FleetSimulator
from ecfleet.missions.run.sim_setup import example_sim_config

from support.fleet import fleet_config
from support.recorder import Recorder

HEARTBEAT_TIMEOUT = 3.0


Body = Callable[[Fleet, FleetSimulator, MemoryNetwork, ScaledClock], Awaitable[object]]


def run(seed: int, speedup: float, body: Body) -> tuple[object, Recorder]:
    async def scenario() -> object:
        net = MemoryNetwork()
        cfg = example_sim_config(n_vehicles=2)
        clock = ScaledClock(speedup)
        async with (
            Fleet(
                fleet_config(cfg, heartbeat_timeout=HEARTBEAT_TIMEOUT), clock, events, bind=net.bind
            ) as fleet,
            FleetSimulator(cfg, clock=clock, rng=np.random.default_rng(seed), bind=net.bind) as sim,
        ):
            await fleet.wait_connected(timeout=30.0)
            return await body(fleet, sim, net, clock)

    events = Recorder()
    return virtual_time.run(scenario()), events


def test_silence_shorter_than_the_real_time_floor_is_not_a_loss(seed: int) -> None:
    speedup = 20.0  # the 3 s clock timeout is 150 ms of real time; the floor is 30 clock s
    floor = MIN_LOSS_REAL * speedup

    async def body(
        fleet: Fleet, sim: FleetSimulator, net: MemoryNetwork, clock: ScaledClock
    ) -> object:
        address = sim.local_address(2)
        net.block(address)
        await clock.sleep(floor / 2)  # far beyond heartbeat_timeout, within the floor
        short = fleet.is_lost(2)
        net.unblock(address)
        await clock.sleep(5.0)
        silent_from = fleet.state(2).last_heartbeat
        net.block(address)
        assert await fleet.wait_until(lambda: fleet.is_lost(2), timeout=3 * floor)
        detected = clock.now()
        net.unblock(address)
        assert await fleet.wait_until(lambda: not fleet.is_lost(2), timeout=10.0)
        return short, detected - silent_from, fleet.lost

    (short, silent_for, lost), events = run(seed, speedup, body)
    assert short is False
    assert floor <= silent_for <= floor + 1.5  # heartbeats are 1 s apart, ticks 0.1 s
    assert lost == set()
    [lost_event] = events.kinds("vehicle_lost")
    [back] = events.kinds("vehicle_recovered")
    assert lost_event.vehicle == back.vehicle == 2 and back.time > lost_event.time
    assert all(
        e.vehicle == 2 for e in events.kinds("vehicle_lost") + events.kinds("vehicle_recovered")
    )


def test_silenced_vehicle_is_lost_after_the_timeout_and_recovers(seed: int) -> None:
    speedup = 1.0  # the floor (1.5 s) is below the clock timeout: the timeout decides

    async def body(
        fleet: Fleet, sim: FleetSimulator, net: MemoryNetwork, clock: ScaledClock
    ) -> object:
        silent_from = fleet.state(1).last_heartbeat
        boot_ms = sim.vehicle(1).time_boot_ms()
        sim.silence(1, True)
        assert await fleet.wait_until(lambda: fleet.is_lost(1), timeout=20.0)
        detected = clock.now()
        await clock.sleep(2.0)
        moved_on = sim.vehicle(1).time_boot_ms() - boot_ms  # silent, not crashed: still simulated
        sim.silence(1, False)
        assert await fleet.wait_until(lambda: not fleet.is_lost(1), timeout=10.0)
        return detected - silent_from, moved_on, fleet.is_lost(2)

    (silent_for, moved_on, other_lost), events = run(seed, speedup, body)
    assert HEARTBEAT_TIMEOUT <= silent_for <= HEARTBEAT_TIMEOUT + 1.5
    assert moved_on >= 1000 * (HEARTBEAT_TIMEOUT + 2.0) and other_lost is False
    assert [e.vehicle for e in events.kinds("vehicle_lost")] == [1]
    assert [e.vehicle for e in events.kinds("vehicle_recovered")] == [1]
