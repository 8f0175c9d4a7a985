"""The trust boundary at the link: a vehicle speaks only from where it was discovered."""

from __future__ import annotations

import asyncio
import dataclasses
import math

import numpy as np
import pytest

from ecfleet.fleet.gcs.link import Fleet
from ecfleet.fleet.gcs.peers import MAX_OFFENDERS, OFFENDER_TTL, PeerTable
from ecfleet.fleet.mavlink import virtual_time
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.codec import MavlinkCodec, mavlink
from ecfleet.fleet.mavlink.errors import DuplicateSystemId
from ecfleet.fleet.mavlink.memnet import MemoryNetwork
from ecfleet.fleet.mavlink.transport import DatagramLink, UdpLink
from ecfleet.fleet.sim.simulator import FleetSimulator
from ecfleet.missions.cli.exits import exit_code
from ecfleet.missions.run.sim_setup import example_sim_config
from ecfleet.records import Setpoint

from support.fleet import fleet_config
from support.ports import free_udp_base
from support.recorder import Recorder

FAR = 5000.0  # m: a position no vehicle of these tests ever reports


def _heartbeat() -> mavlink.MAVLink_message:
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 1, 0, mavlink.MAV_STATE_ACTIVE, 3
    )


def _spoofed(sysid: int, codec: MavlinkCodec) -> list[bytes]:
    """A heartbeat, a far-away position and an ACK, all claiming ``sysid``."""
    msgs = [
        _heartbeat(),
        mavlink.MAVLink_local_position_ned_message(10**6, FAR, FAR, -FAR, 0.0, 0.0, 0.0),
        mavlink.MAVLink_command_ack_message(
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 245, 190
        ),
    ]
    assert codec.src_system == sysid
    return [codec.encode(m) for m in msgs]


def test_injected_packets_over_udp_reach_nothing_and_are_counted(seed: int) -> None:
    async def scenario() -> dict:
        rng = np.random.default_rng(seed)
        cfg = example_sim_config(n_vehicles=2, base_port=free_udp_base(2, rng))
        clock = ScaledClock(5.0)
        observer = Recorder()
        config = fleet_config(cfg, heartbeat_timeout=10.0, command_timeout=1.5)
        async with (
            Fleet(config, clock, observer) as fleet,
            FleetSimulator(cfg, clock=clock, rng=rng) as sim,
        ):
            await sim.wait_ready()
            await fleet.wait_connected(timeout=20.0)
            injector = await UdpLink.bind(cfg.host, 0)
            codec = MavlinkCodec(1, 1)  # vehicle 1's ids, from another socket
            try:
                target = fleet.vehicle_ids[0]
                t = fleet.telemetry(target)
                fleet.set_target(Setpoint(target, t.north, t.east, t.down))  # setpoints stream
                for _ in range(5):
                    for frame in _spoofed(1, codec):
                        injector.send(frame, (cfg.host, cfg.vehicles[0].port))
                    await clock.sleep(0.5)
                await fleet.arm(1)  # commands and heartbeats go to the real vehicle only
                await clock.sleep(2.0)
                return {
                    "received": injector.stats.datagrams_in,
                    "sent": injector.stats.datagrams_out,
                    "dropped": dict(fleet.stats.dropped),
                    "armed": sim.truth(1).armed,
                    "telemetry": [x for x in observer.telemetry if x.vehicle == 1],
                    "events": observer.events,
                    "injector": injector.local_address,
                    "setpoints": fleet.stats.setpoints_sent,
                }
            finally:
                injector.close()

    out = asyncio.run(scenario())
    assert out["sent"] == 15 and out["received"] == 0
    assert out["dropped"]["foreign_source"] == 15  # every spoofed message, before routing
    assert out["armed"] and out["setpoints"] > 0
    assert out["telemetry"] and all(abs(t.north) < FAR / 2 for t in out["telemetry"])
    host, port = out["injector"]
    foreign = [e for e in out["events"] if e.kind == "foreign_source"]
    duplicate = [e for e in out["events"] if e.kind == "duplicate_system_id"]
    assert (
        len(foreign) == 1
        and foreign[0].level == "warning"
        and f"{host}:{port}" in foreign[0].message
    )
    assert len(duplicate) == 1 and duplicate[0].level == "error" and duplicate[0].vehicle == 1


def test_many_source_ports_get_no_traffic_and_one_event_each(seed: int) -> None:
    async def scenario() -> dict:
        net = MemoryNetwork()
        cfg = example_sim_config(n_vehicles=2)
        clock = ScaledClock(5.0)
        observer = Recorder()
        async with (
            Fleet(fleet_config(cfg), clock, observer, bind=net.bind) as fleet,
            FleetSimulator(cfg, clock=clock, rng=np.random.default_rng(seed), bind=net.bind),
        ):
            await fleet.wait_connected(timeout=20.0)
            gcs = (cfg.host, cfg.vehicles[0].port)
            injectors: list[DatagramLink] = [await net.bind("intruder", 0) for _ in range(200)]
            heartbeats0 = fleet.stats.heartbeats_sent
            t0 = clock.now()
            for _ in range(3):
                for link in injectors:
                    link.send(MavlinkCodec(1, 1).encode(_heartbeat()), gcs)  # vehicle 1's id
                    link.send(MavlinkCodec(99, 1).encode(_heartbeat()), gcs)  # nobody's id
                await clock.sleep(1.0)
            elapsed = clock.now() - t0
            return {
                "received": sum(link.stats.datagrams_in for link in injectors),  # type: ignore[attr-defined]
                "heartbeats": fleet.stats.heartbeats_sent - heartbeats0,
                "elapsed": elapsed,
                "dropped": dict(fleet.stats.dropped),
                "events": observer.kinds("duplicate_system_id"),
                "addresses": {link.local_address for link in injectors},
            }

    out = virtual_time.run(scenario())
    assert out["received"] == 0
    # One GCS heartbeat a second to each of the two vehicles, nothing to the 200 intruders.
    assert out["heartbeats"] <= 2 * (int(out["elapsed"]) + 1)
    assert out["dropped"]["foreign_source"] == 600 and out["dropped"]["unknown_system"] == 600
    named = [
        a for a in out["addresses"] if any(f"{a[0]}:{a[1]} " in e.message for e in out["events"])
    ]
    assert len(out["events"]) == 200 and len(named) == 200  # one event per address, not per packet


def test_second_simulator_with_the_same_ids_fails_preflight(seed: int) -> None:
    async def scenario() -> None:
        net = MemoryNetwork()
        cfg = example_sim_config(n_vehicles=2)
        clock = ScaledClock(5.0)
        async with (
            Fleet(fleet_config(cfg), clock, bind=net.bind) as fleet,
            FleetSimulator(cfg, clock=clock, rng=np.random.default_rng(seed), bind=net.bind),
            FleetSimulator(cfg, clock=clock, rng=np.random.default_rng(seed + 1), bind=net.bind),
        ):
            with pytest.raises(DuplicateSystemId) as info:
                await fleet.wait_connected(timeout=20.0)
            message = str(info.value)
            assert "\n" not in message and exit_code(info.value) == 2
            assert f"system id {info.value.system_id} heartbeats from both" in message
            first, second = info.value.first, info.value.second
            assert first != second and f"{first[0]}:{first[1]}" in message
            assert f"{second[0]}:{second[1]}" in message

    virtual_time.run(scenario())


def test_second_simulator_in_flight_is_an_error_event_and_is_ignored(seed: int) -> None:
    async def scenario() -> dict:
        net = MemoryNetwork()
        cfg = example_sim_config(n_vehicles=2)
        clock = ScaledClock(5.0)
        observer = Recorder()
        async with (
            Fleet(fleet_config(cfg), clock, observer, bind=net.bind) as fleet,
            FleetSimulator(cfg, clock=clock, rng=np.random.default_rng(seed), bind=net.bind) as sim,
        ):
            await fleet.wait_connected(timeout=20.0)
            await fleet.arm(1)
            twin_cfg = dataclasses.replace(cfg, noise_std=0.0)
            async with FleetSimulator(
                twin_cfg, clock=clock, rng=np.random.default_rng(seed + 1), bind=net.bind
            ) as twin:
                await clock.sleep(15.0)
                return {
                    "events": observer.kinds("duplicate_system_id"),
                    "twin_heard_gcs": any(
                        math.isfinite(twin.vehicle(v).last_gcs) for v in twin.vehicle_ids
                    ),
                    "twin_armed": twin.truth(1).armed,
                    "agree": sim.truth(1).armed == fleet.state(1).armed,
                    "lost": fleet.lost,
                }

    out = virtual_time.run(scenario())
    # One error per vehicle of the twin (its one address each), rate-limited to every 10 s.
    assert {e.vehicle for e in out["events"]} == {1, 2}
    assert all(e.level == "error" for e in out["events"]) and len(out["events"]) <= 4
    assert not out["twin_heard_gcs"] and not out["twin_armed"]
    assert out["agree"] and out["lost"] == set()


def test_peer_table_state_for_strangers_is_bounded_and_expires() -> None:
    table = PeerTable([1])
    own, codec = ("10.0.0.1", 14540), MavlinkCodec(1, 1)
    [heartbeat] = MavlinkCodec(255, 0).feed(codec.encode(_heartbeat()))
    assert table.admit(heartbeat, own, 0.0).reason is None and table.address_of == {1: own}
    table.settle([1])
    events = [table.admit(heartbeat, ("10.9.9.9", p), 1.0).events for p in range(1, 1001)]
    assert all(len(e) == 1 for e in events)  # each address reported once...
    assert table.offenders == MAX_OFFENDERS  # ...but only the latest ones are remembered
    assert table.drops["foreign_source"] == 1000 and table.address_of == {1: own}
    assert table.admit(heartbeat, ("10.9.9.9", 1000), 2.0).events == ()  # rate-limited
    table.admit(heartbeat, ("10.9.9.9", 1), 2.0 + OFFENDER_TTL + 1.0)
    assert table.offenders == 1  # the others expired
