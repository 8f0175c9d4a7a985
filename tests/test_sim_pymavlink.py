"""The simulator over real UDP sockets against plain pymavlink clients (udpin, 255/190)."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pymap3d
import pytest
from pymavlink import mavutil

from ecfleet.fleet.mavlink import px4
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.codec import mavlink
from ecfleet.fleet.sim.config import VehicleSpec
from ecfleet.fleet.sim.simulator import FleetSimulator
from ecfleet.missions.run.sim_setup import example_sim_config

from support.ports import free_udp_port

# Slow: pymavlink clients fly the simulator over real UDP sockets, in real time.
pytestmark = pytest.mark.slow

WAIT = 20.0  # real seconds, upper bound of every wait (never reached when things work)


class Peer:
    """A pymavlink udpin client polled from the event loop (never blocking it)."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
        )
        self.seen: list[mavlink.MAVLink_message] = []

    def close(self) -> None:
        self.conn.close()

    def drain(self) -> None:
        while (msg := self.conn.recv_match(blocking=False)) is not None:
            if msg.get_type() != "BAD_DATA":
                self.seen.append(msg)

    async def wait_for(
        self, pred: Callable[[mavlink.MAVLink_message], bool], timeout: float = WAIT
    ) -> mavlink.MAVLink_message:
        """First message (from now on) satisfying ``pred``."""
        start = len(self.seen)
        async with asyncio.timeout(timeout):
            while True:
                self.drain()
                for msg in self.seen[start:]:
                    if pred(msg):
                        return msg
                start = len(self.seen)
                await asyncio.sleep(0.005)

    async def command(self, sysid: int, cmd: int, *params: float) -> mavlink.MAVLink_message:
        p = [*params, *([math.nan] * (7 - len(params)))]
        self.conn.mav.command_long_send(sysid, 1, cmd, 0, *p)
        return await self.wait_for(
            lambda m: (
                m.get_type() == "COMMAND_ACK" and m.command == cmd and m.get_srcSystem() == sysid
            )
        )

    def setpoint(self, sysid: int, n: float, e: float, d: float) -> None:
        self.conn.mav.set_position_target_local_ned_send(
            0, sysid, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x09F8, n, e, d, 0, 0, 0, 0, 0, 0, 0, 0
        )


def _heartbeat_from(
    sysid: int, mode: str | None = None, armed: bool | None = None
) -> Callable[[object], bool]:
    def pred(m: mavlink.MAVLink_message) -> bool:
        if m.get_type() != "HEARTBEAT" or m.get_srcSystem() != sysid:
            return False
        if mode is not None and px4.mode_name(m.custom_mode) != mode:
            return False
        return armed is None or bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED) == armed

    return pred


async def _stream(
    peer: Peer | dict[int, Peer],
    clock: ScaledClock,
    targets: dict[int, tuple[float, float, float]],
    seconds: float,
) -> None:
    """Send each vehicle its setpoint at 10 Hz sim time for ``seconds`` of sim time (one peer or one per vehicle)."""
    peers = peer if isinstance(peer, dict) else dict.fromkeys(targets, peer)
    end = clock.now() + seconds
    while clock.now() < end:
        for sysid, target in targets.items():
            peers[sysid].setpoint(sysid, *target)
            peers[sysid].drain()
        await clock.sleep(0.1)


async def _takeoff(peer: Peer, sysid: int) -> None:
    assert (await peer.command(sysid, 400, 1)).result == mavlink.MAV_RESULT_ACCEPTED
    assert (await peer.command(sysid, 22)).result == mavlink.MAV_RESULT_ACCEPTED
    await peer.wait_for(_heartbeat_from(sysid, mode="HOLD", armed=True))


def test_pymavlink_sees_every_vehicle_on_a_shared_port_and_gets_acks(
    rng: np.random.Generator,
) -> None:
    port = free_udp_port()
    base = example_sim_config(n_vehicles=3, base_port=port)
    cfg = replace(base, vehicles=tuple(replace(v, port=port) for v in base.vehicles))

    async def main() -> None:
        peer = Peer(port)
        try:
            async with FleetSimulator(cfg, clock=ScaledClock(2.0), rng=rng) as sim:
                await sim.wait_ready()
                for kind in ("HEARTBEAT", "LOCAL_POSITION_NED", "NAMED_VALUE_FLOAT"):
                    for sysid in (1, 2, 3):
                        await peer.wait_for(
                            lambda m, k=kind, s=sysid: m.get_type() == k and m.get_srcSystem() == s
                        )
                for sysid in (1, 2, 3):
                    ack = await peer.command(sysid, 31999)  # unknown command
                    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
                    assert (ack.target_system, ack.target_component, ack.get_srcComponent()) == (
                        255,
                        190,
                        1,
                    )
                # Readings carry the LOCAL_POSITION_NED clock and nothing about where they were taken.
                for sysid in (1, 2, 3):
                    mine = [m for m in peer.seen if m.get_srcSystem() == sysid]
                    field = [m for m in mine if m.get_type() == "NAMED_VALUE_FLOAT"]
                    local = [m.time_boot_ms for m in mine if m.get_type() == "LOCAL_POSITION_NED"]
                    assert {m.name for m in field} == {"FIELD"} and field[0].get_fieldnames() == [
                        "time_boot_ms",
                        "name",
                        "value",
                    ]
                    assert min(local) <= field[-1].time_boot_ms <= max(local) + 100
                ack = await peer.command(2, 400, 1)
                assert ack.result == mavlink.MAV_RESULT_ACCEPTED
                await peer.wait_for(_heartbeat_from(2, armed=True))
                assert [sim.truth(i).armed for i in (1, 2, 3)] == [False, True, False]
                acks = [m for m in peer.seen if m.get_type() == "COMMAND_ACK" and m.command == 400]
                assert {m.get_srcSystem() for m in acks} == {2}
        finally:
            peer.close()

    asyncio.run(main())


def test_offboard_refused_without_stream_and_failsafe_on_stream_loss(
    rng: np.random.Generator,
) -> None:
    port = free_udp_port()
    cfg = example_sim_config(n_vehicles=1, base_port=port)
    clock = ScaledClock(
        2.5
    )  # the 10 Hz stream then tolerates 0.4 s real stalls before COM_OF_LOSS_T

    async def main() -> None:
        peer = Peer(port)
        try:
            async with FleetSimulator(cfg, clock=clock, rng=rng) as sim:
                await peer.wait_for(_heartbeat_from(1))
                await _takeoff(peer, 1)
                refused = await peer.command(1, 176, 129, 6, 0)
                assert refused.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
                target = (4.0, 3.0, -6.0)
                await _stream(peer, clock, {1: target}, 1.0)
                assert (await peer.command(1, 176, 129, 6, 0)).result == mavlink.MAV_RESULT_ACCEPTED
                await _stream(peer, clock, {1: target}, 5.0)
                t = sim.truth(1)
                spawn = cfg.vehicles[0]
                assert t.mode == "OFFBOARD"
                assert (
                    math.dist(
                        (t.north - spawn.start_north, t.east - spawn.start_east, -t.up), target
                    )
                    < 0.5
                )
                last = clock.now()
                text = await peer.wait_for(
                    lambda m: m.get_type() == "STATUSTEXT" and "offboard" in m.text.lower()
                )
                assert text.severity <= mavlink.MAV_SEVERITY_CRITICAL
                hb = await peer.wait_for(_heartbeat_from(1, mode="HOLD"))
                assert hb.system_status == mavlink.MAV_STATE_CRITICAL
                assert sim.truth(1).mode == "HOLD"
                assert sim.vehicle(1).t - sim.vehicle(1).last_setpoint >= 1.0
                assert clock.now() - last > 0  # the failsafe came after the stream stopped
        finally:
            peer.close()

    asyncio.run(main())


def test_auto_disarm_after_ten_seconds_on_the_ground(rng: np.random.Generator) -> None:
    port = free_udp_port()
    cfg = example_sim_config(n_vehicles=1, base_port=port)
    clock = ScaledClock(10.0)

    async def main() -> None:
        peer = Peer(port)
        try:
            async with FleetSimulator(cfg, clock=clock, rng=rng):
                await peer.wait_for(_heartbeat_from(1))
                armed_at = clock.now()  # before the command: the vehicle arms later than this
                assert (await peer.command(1, 400, 1)).result == mavlink.MAV_RESULT_ACCEPTED
                await peer.wait_for(_heartbeat_from(1, armed=True))
                await peer.wait_for(_heartbeat_from(1, armed=False))
                assert clock.now() - armed_at >= 10.0
                assert any(
                    m.get_type() == "STATUSTEXT" and "disarm" in m.text.lower() for m in peer.seen
                )
        finally:
            peer.close()

    asyncio.run(main())


def test_spawn_frames_differ_but_map_one_mission_point_consistently(
    rng: np.random.Generator,
) -> None:
    port_a, port_b = free_udp_port(), free_udp_port()
    base = example_sim_config(n_vehicles=2, base_port=port_a)
    cfg = replace(
        base, vehicles=(VehicleSpec(1, port_a, 40.0, 45.0), VehicleSpec(2, port_b, 55.0, 60.0))
    )
    clock = ScaledClock(2.5)
    point = np.array([50.0, 50.0, -8.0])  # mission frame: north, east, down
    o = cfg.origin

    async def main() -> None:
        peers = {1: Peer(port_a), 2: Peer(port_b)}
        try:
            async with FleetSimulator(cfg, clock=clock, rng=rng) as sim:
                local_targets = {}
                for sysid, peer in peers.items():
                    await peer.wait_for(_heartbeat_from(sysid))
                    assert (
                        await peer.command(sysid, 512, 242)
                    ).result == mavlink.MAV_RESULT_ACCEPTED
                    home = await peer.wait_for(lambda m: m.get_type() == "HOME_POSITION")
                    origin = await peer.wait_for(lambda m: m.get_type() == "GPS_GLOBAL_ORIGIN")
                    assert (origin.latitude, origin.longitude) == (home.latitude, home.longitude)
                    n, e, _ = pymap3d.geodetic2ned(
                        home.latitude / 1e7,
                        home.longitude / 1e7,
                        home.altitude / 1e3,
                        o.latitude,
                        o.longitude,
                        o.altitude,
                    )
                    spec = cfg.vehicles[sysid - 1]
                    assert math.hypot(n - spec.start_north, e - spec.start_east) < 0.05
                    local_targets[sysid] = (point[0] - n, point[1] - e, point[2])
                    await _takeoff(peer, sysid)
                await _stream(peers, clock, local_targets, 1.0)
                for sysid, peer in peers.items():
                    assert (
                        await peer.command(sysid, 176, 129, 6, 0)
                    ).result == mavlink.MAV_RESULT_ACCEPTED
                await _stream(peers, clock, local_targets, 8.0)
                locals_ = {}
                for sysid, peer in peers.items():
                    t = sim.truth(sysid)
                    assert math.dist((t.north, t.east, -t.up), point) < 0.3
                    lp = await peer.wait_for(
                        lambda m, s=sysid: (
                            m.get_type() == "LOCAL_POSITION_NED" and m.get_srcSystem() == s
                        )
                    )
                    locals_[sysid] = np.array([lp.x, lp.y, lp.z])
                    assert np.allclose(locals_[sysid], local_targets[sysid], atol=0.3)
                spawn_gap = np.array([15.0, 15.0, 0.0])
                assert np.allclose(locals_[1] - locals_[2], spawn_gap, atol=0.4)
        finally:
            for peer in peers.values():
                peer.close()

    asyncio.run(main())


def test_gcs_link_and_replies_to_any_peer_and_kill(rng: np.random.Generator) -> None:
    port, gcs_port = free_udp_port(), free_udp_port()
    cfg = replace(
        example_sim_config(n_vehicles=2, base_port=port), gcs_port=gcs_port, host="localhost"
    )
    cfg = replace(cfg, vehicles=tuple(replace(v, port=port) for v in cfg.vehicles))

    async def main() -> None:
        peer, gcs = Peer(port), Peer(gcs_port)
        try:
            async with FleetSimulator(cfg, clock=ScaledClock(2.0), rng=rng) as sim:
                for p in (peer, gcs):  # both links carry every vehicle's telemetry
                    for sysid in (1, 2):
                        await p.wait_for(_heartbeat_from(sysid))
                # A third client talks to vehicle 2 directly from its own port and gets answers.
                host, vport = sim.local_address(2)
                other = mavutil.mavlink_connection(
                    f"udpout:{host}:{vport}", source_system=254, source_component=190
                )
                try:
                    other.mav.command_long_send(2, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0)
                    async with asyncio.timeout(WAIT):
                        while (ack := other.recv_match(type="COMMAND_ACK", blocking=False)) is None:  # noqa: ASYNC110
                            await asyncio.sleep(0.005)
                    assert ack.get_srcSystem() == 2 and (
                        ack.target_system,
                        ack.target_component,
                    ) == (254, 190)
                    # The ACK went to the asker only, telemetry to it as well from now on.
                    assert not any(m.get_type() == "COMMAND_ACK" for m in peer.seen + gcs.seen)
                    async with asyncio.timeout(WAIT):
                        while other.recv_match(type="LOCAL_POSITION_NED", blocking=False) is None:  # noqa: ASYNC110
                            await asyncio.sleep(0.005)
                finally:
                    other.close()
                # kill: vehicle 1 falls silent on both links while vehicle 2 carries on.
                sim.kill(1)
                await asyncio.sleep(0.05)
                for p in (peer, gcs):
                    p.drain()
                    p.seen.clear()
                for _ in range(3):
                    await peer.wait_for(_heartbeat_from(2))
                gcs.drain()
                assert not any(m.get_srcSystem() == 1 for m in peer.seen + gcs.seen)
                assert any(m.get_srcSystem() == 2 for m in gcs.seen)
        finally:
            peer.close()
            gcs.close()

    asyncio.run(main())


def test_two_airborne_vehicles_closer_than_the_separation_are_flagged(
    rng: np.random.Generator,
) -> None:
    """Vehicles 3 m apart take off with a 5 m radius: both send STATUSTEXT, once, counted."""
    port = free_udp_port()
    base = example_sim_config(n_vehicles=3, base_port=port)
    spawns = [(0.0, 0.0), (0.0, 3.0), (30.0, 0.0)]  # 1 and 2 too close; 3 far from both
    cfg = replace(
        base,
        separation=5.0,
        vehicles=tuple(VehicleSpec(i + 1, port, n, e) for i, (n, e) in enumerate(spawns)),
    )

    async def main() -> None:
        peer = Peer(port)
        try:
            async with FleetSimulator(cfg, clock=ScaledClock(2.0), rng=rng) as sim:
                await sim.wait_ready()
                assert sim.separation_breaches == 0  # on the ground: nothing flagged
                for sysid in (1, 2, 3):
                    await peer.wait_for(_heartbeat_from(sysid))
                for sysid in (1, 2, 3):
                    await _takeoff(peer, sysid)

                def flags() -> dict[int, str]:
                    peer.drain()
                    return {
                        m.get_srcSystem(): m.text
                        for m in peer.seen
                        if m.get_type() == "STATUSTEXT" and m.text.startswith("separation")
                    }

                while len(flags()) < 2:
                    await peer.wait_for(lambda m: m.get_type() == "STATUSTEXT")
                await asyncio.sleep(0.5)  # still too close: not flagged again
                flagged = flags()
                assert sorted(flagged) == [1, 2]
                assert "vehicle 2" in flagged[1] and "vehicle 1" in flagged[2]
                assert sim.separation_breaches == 1
                assert 2.5 < sim.closest_approach < 3.5
        finally:
            peer.close()

    asyncio.run(main())
