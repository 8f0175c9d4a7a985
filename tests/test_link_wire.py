"""What the Fleet puts on the wire, seen by a bare MAVLink peer on a real loopback UDP socket."""

from __future__ import annotations

import asyncio
import socket
import threading
import time

import numpy as np
import pytest

from ecfleet.fleet.gcs.link import Fleet, FleetConfig, VehicleEndpoint
from ecfleet.fleet.mavlink import px4
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.codec import MavlinkCodec, mavlink
from ecfleet.fleet.mavlink.errors import ProtocolViolation
from ecfleet.fleet.mavlink.frames import Geodetic, MissionFrame
from ecfleet.fleet.mavlink.transport import UdpLink
from ecfleet.records import Setpoint

from support.ports import free_udp_port
from support.recorder import Recorder

ORIGIN = Geodetic(45.4064, 11.8768, 30.0)
SPEEDUP = 10.0


async def _peer_session(rng: np.random.Generator) -> dict:
    frame = MissionFrame(ORIGIN)
    spawn = rng.uniform(-80, 80, 2)
    vehicle_origin = frame.to_geodetic(spawn[0], spawn[1], 0.0)
    peer = await UdpLink.bind("127.0.0.1", 0)
    codec = MavlinkCodec(7, 1)
    port = free_udp_port()
    clock = ScaledClock(SPEEDUP)
    log = Recorder()
    config = FleetConfig((VehicleEndpoint(7, "127.0.0.1", port),), ORIGIN)
    out: dict = {"frame": frame, "vehicle_origin": vehicle_origin, "log": log}
    try:
        async with Fleet(config, clock, log) as fleet:
            target = Setpoint(7, *rng.uniform(-50, 50, 2), -rng.uniform(3, 20))
            with pytest.raises(ProtocolViolation, match="origin unknown"):
                fleet.set_target(target)

            def send(msg: mavlink.MAVLink_message) -> None:
                peer.send(codec.encode(msg), ("127.0.0.1", port))

            send(
                mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_QUADROTOR,
                    mavlink.MAV_AUTOPILOT_PX4,
                    1,
                    px4.custom_mode_for("HOLD"),
                    3,
                    3,
                )
            )
            send(
                mavlink.MAVLink_gps_global_origin_message(
                    round(vehicle_origin.latitude * 1e7),
                    round(vehicle_origin.longitude * 1e7),
                    round(vehicle_origin.altitude * 1e3),
                    0,
                )
            )
            assert await fleet.wait_until(lambda: fleet.state(7).transform is not None, timeout=2.0)
            fleet.set_target(target)
            out["target"] = target
            out["origin_seen"] = fleet.state(7).origin
            received: list[tuple[float, mavlink.MAVLink_message]] = []
            deadline = clock.now() + 3.5
            while clock.now() < deadline:
                try:
                    async with asyncio.timeout(clock.real_seconds(0.5)):
                        data, _ = await peer.recv()
                except TimeoutError:
                    continue
                received += [(clock.now(), m) for m in codec.feed(data)]
            out["received"] = received
            out["stats"] = fleet.stats
    finally:
        peer.close()
    return out


@pytest.fixture(scope="module")
def session(request: pytest.FixtureRequest) -> dict:
    seed = int(request.config.ecfleet_seed)  # type: ignore[attr-defined]
    return asyncio.run(_peer_session(np.random.default_rng(seed)))


def test_gcs_heartbeat_at_one_hertz(session: dict) -> None:
    beats = [(t, m) for t, m in session["received"] if m.get_type() == "HEARTBEAT"]
    assert 2 <= len(beats) <= 5  # 3.5 s of clock time at 1 Hz
    for _, m in beats:
        assert (m.type, m.autopilot) == (mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID)
        assert (m.get_srcSystem(), m.get_srcComponent()) == (245, 190)


def test_setpoints_in_the_vehicles_local_frame(session: dict) -> None:
    sps = [m for _, m in session["received"] if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert len(sps) >= 40  # 20 Hz for 3.5 s, minus scheduling
    target: Setpoint = session["target"]
    frame: MissionFrame = session["frame"]
    expected = frame.mission_to_local(
        session["origin_seen"], target.north, target.east, target.down
    )
    for m in sps:
        assert (m.target_system, m.target_component) == (7, 1)
        assert m.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED and m.type_mask == 2552
        assert (m.x, m.y, m.z) == pytest.approx(expected, abs=1e-4)
    # The local target differs from the mission-frame one by about the vehicle's spawn offset.
    spawn = frame.from_geodetic(session["vehicle_origin"])
    assert (sps[0].x + spawn[0], sps[0].y + spawn[1]) == pytest.approx(
        (target.north, target.east), abs=0.02
    )
    times = np.array([int(m.time_boot_ms) for m in sps])
    assert np.all(np.diff(times) >= 0)


def test_setpoint_stream_is_observed_and_counted(session: dict) -> None:
    log: Recorder = session["log"]
    stats = session["stats"]
    assert len(log.setpoints) == stats.setpoints_sent >= 40
    assert stats.late_setpoints == sum(late for _, _, late in log.setpoints)
    assert stats.max_send_gap > 0 and 0.0 <= stats.late_fraction <= 1.0


def _heartbeat_peer(port: int, stop: threading.Event, real_period: float) -> None:
    """A vehicle in its own thread, whatever our loop does: per period a heartbeat and 60 other messages."""
    codec = MavlinkCodec(9, 1)
    hb = mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 1, px4.custom_mode_for("HOLD"), 3, 3
    )
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        k = 0
        while not stop.wait(real_period / 60):
            msg = (
                hb
                if k % 60 == 0
                else mavlink.MAVLink_local_position_ned_message(k, 0, 0, 0, 0, 0, 0)
            )
            s.sendto(codec.encode(msg), ("127.0.0.1", port))
            k += 1


def _block_event_loop(seconds: float) -> None:
    """Stand-in for a controller bug: synchronous work on the event loop."""
    time.sleep(seconds)


def test_own_stall_is_reported_and_not_taken_for_link_loss() -> None:
    async def scenario() -> tuple[list[str], bool, float, int]:
        port = free_udp_port()
        clock = ScaledClock(SPEEDUP)
        observer = Recorder()
        config = FleetConfig(
            (VehicleEndpoint(9, "127.0.0.1", port),), ORIGIN, heartbeat_timeout=3.0
        )
        stop = threading.Event()
        async with Fleet(config, clock, observer) as fleet:
            # 1 Hz heartbeats in clock time, 60 messages per second, like the simulator.
            peer = threading.Thread(
                target=_heartbeat_peer, args=(port, stop, clock.real_seconds(1.0))
            )
            peer.start()
            try:
                assert await fleet.wait_until(
                    lambda: fleet.state(9).last_heartbeat is not None, 5.0
                )
                _block_event_loop(clock.real_seconds(4.0))  # longer than the heartbeat timeout
                await clock.sleep(1.0)
                lost = fleet.is_lost(9)
            finally:
                stop.set()
                await asyncio.to_thread(peer.join)
            events = [e.kind for e in observer.events]
            return events, lost, fleet.stats.max_loop_gap, fleet.stats.loop_stalls

    events, lost, max_gap, stalls = asyncio.run(scenario())
    assert "link_stall" in events and stalls >= 1 and max_gap >= 4.0
    assert not lost and "vehicle_lost" not in events
