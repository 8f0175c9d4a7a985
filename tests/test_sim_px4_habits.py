"""The simulator's PX4 SITL habits for real ground stations: the GCS link on 14550, global and body
setpoints, the messages PX4 streams, quick refusals, and the commands a GCS sends."""

from __future__ import annotations

import asyncio
import math
import re
import socket
import subprocess
import sys
import time
from collections import defaultdict

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.generator.mavcrc import x25crc
from pymavlink.mavftp import MAVFTP, FtpError
from pymavlink.mavftp_op import OP_Nack, OP_OpenFileRO, OP_WriteFile

from ecfleet.fleet.mavlink import virtual_time
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.codec import MavlinkCodec, mavlink
from ecfleet.fleet.mavlink.frames import Geodetic, MissionFrame
from ecfleet.fleet.mavlink.memnet import MemoryNetwork
from ecfleet.fleet.sim.physics import Limits
from ecfleet.fleet.sim.simulator import FleetSimulator
from ecfleet.fleet.sim.vehicle import PHYSICS_DT, Vehicle
from ecfleet.missions.run.sim_setup import example_sim_config

from support.ports import free_udp_port

WAIT = 30.0  # real seconds, bound of each wait (never reached when things work)
NAN = math.nan
HOME = Geodetic(45.4064, 11.8768, 30.0)
GCS_PORT = 14550
POSITION_ONLY = 0x0DF8  # type_mask: position, no velocity, acceleration or yaw
POSITION_YAW = 0x09F8  # MAVSDK set_position_ned


class Bench:
    """A sans-I/O vehicle, a GCS codec (255/190) and a sim clock advanced by hand."""

    def __init__(self) -> None:
        self.now = 100.0
        self.v = Vehicle(1, (0.0, 0.0), HOME, Limits(), self.now)
        self.gcs = MavlinkCodec(255, 190)
        self.rx = MavlinkCodec(1, 1)
        self.out: list[mavlink.MAVLink_message] = []

    def send(self, msg: mavlink.MAVLink_message) -> list[mavlink.MAVLink_message]:
        (decoded,) = self.rx.feed(self.gcs.encode(msg))
        replies = [m for m, _ in self.v.handle(decoded, self.now)]
        self.out.extend(replies)
        return replies

    def command(self, cmd: int, *params: float) -> mavlink.MAVLink_message:
        p = [*params, *([NAN] * (7 - len(params)))]
        replies = self.send(mavlink.MAVLink_command_long_message(1, 1, cmd, 0, *p))
        (ack,) = [m for m in replies if m.get_type() == "COMMAND_ACK"]
        assert ack.command == cmd and (ack.target_system, ack.target_component) == (255, 190)
        return ack

    def advance(self, seconds: float, stream: mavlink.MAVLink_message | None = None) -> None:
        """Tick at 50 Hz for ``seconds``, sending ``stream`` at 10 Hz if given."""
        for i in range(int(round(seconds / PHYSICS_DT))):
            self.now += PHYSICS_DT
            if stream is not None and i % 5 == 0:
                self.send(stream)
            self.out.extend(self.v.tick(self.now))

    def of_type(self, name: str) -> list[mavlink.MAVLink_message]:
        return [m for m in self.out if m.get_type() == name]

    def position(self) -> tuple[float, float, float]:
        s = self.v.state
        return s.north, s.east, s.down

    def offboard(self, first: mavlink.MAVLink_message) -> None:
        """Airborne at 5 m, then in OFFBOARD streaming ``first``."""
        assert self.command(400, 1).result == mavlink.MAV_RESULT_ACCEPTED
        assert self.command(22, *[NAN] * 6, HOME.altitude + 5.0).result == 0
        self.advance(6.0)
        self.advance(1.0, stream=first)
        assert self.command(176, 129, 6, 0).result == mavlink.MAV_RESULT_ACCEPTED


def local(frame: int, mask: int, *xyz_v: float) -> mavlink.MAVLink_message:
    x, y, z, vx, vy, vz = (*xyz_v, 0.0, 0.0, 0.0)[:6]
    return mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, frame, mask, x, y, z, vx, vy, vz, 0, 0, 0, 0.0, 0.0
    )


def global_int(frame: int, g: Geodetic, alt: float) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_set_position_target_global_int_message(
        0,
        1,
        1,
        frame,
        POSITION_ONLY,
        round(g.latitude * 1e7),
        round(g.longitude * 1e7),
        alt,
        0,
        0,
        0,
        0,
        0,
        0,
        0.0,
        0.0,
    )


# --------------------------------------------------------------------------- the GCS link, real UDP
def _bind_gcs_port() -> socket.socket:
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # no SO_REUSEADDR: exclusive
    try:
        listener.bind(("0.0.0.0", GCS_PORT))
    except OSError as exc:
        listener.close()
        pytest.fail(
            f"UDP port {GCS_PORT} is taken ({exc.strerror}): close the ground station or "
            "listener using it (QGroundControl, MAVProxy) to run this test"
        )
    listener.settimeout(0.5)
    return listener


def _ready_lines(proc: subprocess.Popen[str]) -> list[str]:
    assert proc.stdout is not None
    lines: list[str] = []
    while not lines or not lines[-1].startswith("ready"):
        line = proc.stdout.readline()
        assert line, f"ecfleet sim exited early: {proc.communicate(timeout=WAIT)[1]}"
        lines.append(line.strip())
    return lines


@pytest.mark.slow  # ecfleet sim as a process, real UDP
def test_plain_ecfleet_sim_reaches_a_listener_on_14550_and_refuses_mavftp_at_once() -> None:
    listener = _bind_gcs_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "ecfleet.missions.cli", "sim", "--vehicles", "3"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        lines = _ready_lines(proc)
        gcs_link = re.compile(rf"sysid (\d+): .*GCS link to [\d.]+:{GCS_PORT} from [\d.]+:(\d+)")
        sources = {
            int(m[2]): int(m[1]) for m in map(gcs_link.search, lines) if m is not None
        }  # GCS-link source port -> sysid
        assert sorted(sources.values()) == [1, 2, 3]
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        seen: set[int] = set()
        deadline = time.monotonic() + WAIT
        while seen != {1, 2, 3} and time.monotonic() < deadline:
            try:
                data, (_, port) = listener.recvfrom(65535)
            except TimeoutError:
                continue
            for msg in parser.parse_buffer(data) or []:
                if msg.get_type() == "HEARTBEAT" and sources.get(port) == msg.get_srcSystem():
                    assert msg.autopilot == mavlink.MAV_AUTOPILOT_PX4
                    seen.add(msg.get_srcSystem())
        assert seen == {1, 2, 3}

        # A ground station talking to vehicle 2's GCS link: MAVFTP is refused with a NAK (a
        # MAVProxy parameter download then falls back to PARAM_REQUEST_LIST), not left to time out.
        (port_2,) = [p for p, sid in sources.items() if sid == 2]
        conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port_2}", source_system=255, source_component=190
        )
        try:
            conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            assert conn.wait_heartbeat(timeout=WAIT) is not None
            ftp = MAVFTP(conn, target_system=2, target_component=1)
            ftp.cmd_get(["@PARAM/param.pck"], callback=lambda fh: None)
            result = ftp.process_ftp_reply("OpenFileRO", timeout=WAIT)
            assert result.error_code == FtpError.FileNotFound
        finally:
            conn.close()
    finally:
        listener.close()
        proc.terminate()
        proc.communicate(timeout=WAIT)
    assert proc.returncode == 0


@pytest.mark.slow  # MAVSDK over real UDP
def test_mavsdk_telemetry_altitude_raw_gps_and_fixedwing_metrics_arrive(
    rng: np.random.Generator,
) -> None:
    pytest.importorskip("mavsdk")
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    port = free_udp_port()
    cfg = example_sim_config(n_vehicles=1, base_port=port, gcs_port=0)

    async def first(stream):  # type: ignore[no-untyped-def]
        async with asyncio.timeout(WAIT):
            async for value in stream:
                return value

    async def main() -> tuple[object, object, object, Geodetic]:
        async with (
            FleetSimulator(cfg, clock=ScaledClock(1.0), rng=rng) as sim,
            Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as gcs,
        ):
            await sim.wait_ready()
            await gcs.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await gcs.first_autopilot(timeout_s=WAIT)
            assert system is not None
            telemetry = TelemetryAsync(system)
            altitude = await first(telemetry.subscribe_altitude())
            raw_gps = await first(telemetry.subscribe_raw_gps())
            metrics = await first(telemetry.subscribe_fixedwing_metrics())
            return altitude, raw_gps, metrics, sim.home(1)

    altitude, raw_gps, metrics, home = asyncio.run(main())
    assert altitude.altitude_amsl_m == pytest.approx(home.altitude, abs=0.01)
    assert altitude.altitude_relative_m == pytest.approx(0.0, abs=0.01)
    assert altitude.altitude_local_m == pytest.approx(0.0, abs=0.01)
    assert raw_gps.altitude_ellipsoid_m == pytest.approx(home.altitude, abs=0.01)
    assert raw_gps.horizontal_uncertainty_m > 0 and raw_gps.vertical_uncertainty_m > 0
    assert raw_gps.velocity_uncertainty_m_s > 0 and raw_gps.heading_uncertainty_deg > 0
    assert metrics.throttle_percentage == 0 and metrics.climb_rate_m_s == pytest.approx(0.0)


# --------------------------------------------------------------------------- setpoints
@pytest.mark.parametrize(
    ("frame", "alt_of"),
    [
        (mavlink.MAV_FRAME_GLOBAL_INT, lambda g: g.altitude),
        (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, lambda g: g.altitude - HOME.altitude),
    ],
)
def test_global_setpoints_fly_to_the_geodetic_target(frame: int, alt_of) -> None:  # type: ignore[no-untyped-def]
    b = Bench()
    target = (14.0, -9.0, -7.0)
    g = MissionFrame(HOME).to_geodetic(*target)
    setpoint = global_int(frame, g, alt_of(g))
    b.offboard(setpoint)
    b.advance(15.0, stream=setpoint)
    assert b.v.mode == "OFFBOARD"
    assert b.position() == pytest.approx(target, abs=0.05)


def test_global_setpoint_in_a_frame_without_altitude_reference_is_dropped() -> None:
    b = Bench()
    b.send(global_int(mavlink.MAV_FRAME_LOCAL_NED, HOME, 5.0))
    assert b.v.offboard is None
    assert any("frame 1 unsupported" in m.text for m in b.of_type("STATUSTEXT"))


def test_body_and_offset_setpoints_move_by_the_offset_once() -> None:
    b = Bench()
    hold = local(mavlink.MAV_FRAME_LOCAL_NED, POSITION_YAW, 0.0, 0.0, -5.0)
    hold.yaw = math.pi / 2  # face east
    b.offboard(hold)
    b.advance(4.0, stream=hold)
    assert b.v.state.yaw == pytest.approx(math.pi / 2)
    # MAVProxy `position 4 0 0`: BODY_NED, position only -> 4 m forward = east. Streamed, the
    # target stays where the first one put it.
    b.advance(10.0, stream=local(mavlink.MAV_FRAME_BODY_NED, POSITION_ONLY, 4.0, 0.0, 0.0))
    assert b.position() == pytest.approx((0.0, 4.0, -5.0), abs=0.05)
    # BODY_OFFSET_NED: 2 m to the right of east-facing = south, 1 m up.
    b.advance(10.0, stream=local(mavlink.MAV_FRAME_BODY_OFFSET_NED, POSITION_ONLY, 0.0, 2.0, -1.0))
    assert b.position() == pytest.approx((-2.0, 4.0, -6.0), abs=0.05)
    # LOCAL_OFFSET_NED: north / east / down offsets whatever the heading.
    b.advance(10.0, stream=local(mavlink.MAV_FRAME_LOCAL_OFFSET_NED, POSITION_ONLY, 3.0, 0.0, 0.0))
    assert b.position() == pytest.approx((1.0, 4.0, -6.0), abs=0.05)
    # Body velocity: forward 1 m/s = east.
    b.advance(3.0, stream=local(mavlink.MAV_FRAME_BODY_NED, 0x0DC7, 0, 0, 0, 1.0, 0.0, 0.0))
    s = b.v.state
    assert (s.v_north, s.v_east) == pytest.approx((0.0, 1.0), abs=1e-6) and b.v.mode == "OFFBOARD"


# --------------------------------------------------------------------------- messages
def test_streams_altitude_vfr_hud_and_gps_accuracies() -> None:
    b = Bench()
    b.offboard(local(mavlink.MAV_FRAME_LOCAL_NED, POSITION_ONLY, 0.0, 0.0, -5.0))
    b.out.clear()
    b.advance(3.0, stream=local(mavlink.MAV_FRAME_LOCAL_NED, 0x0DC7, 0, 0, 0, 2.0, 0.0, -1.0))
    alt, hud, gps = (
        b.of_type("ALTITUDE")[-1],
        b.of_type("VFR_HUD")[-1],
        b.of_type("GPS_RAW_INT")[-1],
    )
    height = alt.altitude_local  # one message is one instant; the climb moves on between them
    assert 5.5 < height < -b.v.state.down and alt.altitude_terrain == pytest.approx(height)
    assert alt.altitude_relative == pytest.approx(height, abs=0.01) and alt.bottom_clearance < 0
    assert alt.altitude_amsl == pytest.approx(HOME.altitude + height, abs=0.01)
    assert alt.altitude_monotonic == alt.altitude_amsl
    assert hud.groundspeed == pytest.approx(2.0, abs=0.05) and hud.climb == pytest.approx(1.0)
    assert hud.throttle > 0 and HOME.altitude + height < hud.alt < HOME.altitude - b.v.state.down
    assert gps.alt_ellipsoid == gps.alt and min(gps.h_acc, gps.v_acc, gps.vel_acc, gps.hdg_acc) > 0


def test_protocol_version_is_a_valid_mavlink2_frame_on_both_requests() -> None:
    b = Bench()
    for command, params in ((519, ()), (512, (300,))):
        b.out.clear()
        assert b.command(command, *params).result == mavlink.MAV_RESULT_ACCEPTED
        (reply,) = b.of_type("PROTOCOL_VERSION")
        assert (reply.version, reply.min_version, reply.max_version) == (200, 100, 200)
    frame = MavlinkCodec(1, 1).encode(reply)
    assert frame[0] == 0xFD and int.from_bytes(frame[7:10], "little") == 300
    crc = x25crc(frame[1 : 10 + frame[1]])
    crc.accumulate([217])  # CRC_EXTRA of PROTOCOL_VERSION in MAVLink's minimal.xml
    assert int.from_bytes(frame[-2:], "little") == crc.crc
    assert b.command(512, 9999).result == mavlink.MAV_RESULT_DENIED  # never sent: PX4 denies


def _ftp(opcode: int, seq: int) -> mavlink.MAVLink_message:
    path = b"@PARAM/param.pck"
    header = seq.to_bytes(2, "little") + bytes([0, opcode, len(path), 0, 0, 0]) + bytes(4)
    return mavlink.MAVLink_file_transfer_protocol_message(
        0, 1, 1, list((header + path).ljust(251, b"\0"))
    )


def test_mavftp_requests_get_a_nak_naming_the_request() -> None:
    b = Bench()
    for opcode, error in ((OP_OpenFileRO, FtpError.FileNotFound), (OP_WriteFile, FtpError.Fail)):
        (nak,) = b.send(_ftp(opcode, seq=41))
        payload = bytes(nak.payload)
        assert (nak.target_system, nak.target_component) == (255, 190)
        assert int.from_bytes(payload[0:2], "little") == 42  # the request's seq + 1
        assert (payload[3], payload[4], payload[5], payload[12]) == (OP_Nack, 1, opcode, error)


# --------------------------------------------------------------------------- commands
def test_change_speed_caps_the_offboard_flight_and_is_checked() -> None:
    b = Bench()
    b.offboard(local(mavlink.MAV_FRAME_LOCAL_NED, POSITION_ONLY, 0.0, 0.0, -5.0))
    assert b.command(178, 1, 2.0).result == mavlink.MAV_RESULT_ACCEPTED
    far = local(mavlink.MAV_FRAME_LOCAL_NED, POSITION_ONLY, 40.0, 0.0, -5.0)
    b.out.clear()
    b.advance(6.0, stream=far)
    speeds = [math.hypot(m.vx, m.vy) for m in b.of_type("LOCAL_POSITION_NED")]
    assert max(speeds) == pytest.approx(2.0, abs=0.01)
    assert b.command(178, 1, -2.0).result == mavlink.MAV_RESULT_ACCEPTED  # back to MPC_XY_VEL_MAX
    b.out.clear()
    b.advance(6.0, stream=far)
    assert max(math.hypot(m.vx, m.vy) for m in b.of_type("LOCAL_POSITION_NED")) > 4.0
    for bad in ((9, 2.0), (1, 0.0), (1, NAN)):
        assert b.command(178, *bad).result == mavlink.MAV_RESULT_DENIED


def test_set_home_moves_home_and_the_return_point_not_the_origin() -> None:
    b = Bench()
    new_home = MissionFrame(HOME).to_geodetic(6.0, 8.0, 0.0)
    ack = b.command(179, 0, NAN, NAN, NAN, new_home.latitude, new_home.longitude, HOME.altitude)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    (home,) = b.of_type("HOME_POSITION")
    # COMMAND_LONG carries degrees as float32 (~0.5 m resolution).
    assert (home.x, home.y, home.z) == pytest.approx((6.0, 8.0, 0.0), abs=0.5)
    assert b.command(512, 49).result == 0
    origin = b.of_type("GPS_GLOBAL_ORIGIN")[-1]
    assert (origin.latitude, origin.longitude) == (
        round(HOME.latitude * 1e7),
        round(HOME.longitude * 1e7),
    )
    assert b.command(400, 1).result == 0 and b.command(22).result == 0
    b.advance(5.0)
    assert b.command(20).result == mavlink.MAV_RESULT_ACCEPTED
    b.advance(30.0)
    assert b.v.truth().landed
    assert b.position()[:2] == pytest.approx((home.x, home.y), abs=0.3)
    assert b.command(179, 1).result == mavlink.MAV_RESULT_ACCEPTED  # here
    assert b.command(179, 0, NAN, NAN, NAN, 123.0, 0.0, 0.0).result == mavlink.MAV_RESULT_DENIED


def test_land_start_without_a_mission_landing_is_cancelled_like_px4() -> None:
    assert Bench().command(189).result == 6  # MAV_RESULT_CANCELLED


def test_reboot_is_denied_in_the_air_and_restarts_the_boot_on_the_ground(seed: int) -> None:
    cfg = example_sim_config(n_vehicles=1, gcs_port=0)

    kept: dict[str, float] = {}

    async def scenario() -> tuple[list[int], list[int]]:
        net = MemoryNetwork()
        gcs_link = await net.bind(cfg.host, cfg.vehicles[0].port)
        codec = MavlinkCodec(255, 190)
        results: dict[int, list[int]] = defaultdict(list)
        boot_ms: list[int] = []

        def command(cmd: int, *p: float) -> None:
            params = [*p, *([NAN] * (7 - len(p)))]
            msg = mavlink.MAVLink_command_long_message(1, 1, cmd, 0, *params)
            gcs_link.send(codec.encode(msg), sim.local_address(1))

        async def listen() -> None:
            while True:
                data, _ = await gcs_link.recv()
                for msg in codec.feed_datagram(data):
                    if msg.get_type() == "COMMAND_ACK":
                        results[msg.command].append(msg.result)
                    elif msg.get_type() == "LOCAL_POSITION_NED":
                        boot_ms.append(msg.time_boot_ms)

        clock = ScaledClock(1.0)
        async with FleetSimulator(
            cfg, clock=clock, rng=np.random.default_rng(seed), bind=net.bind
        ) as sim:
            task = asyncio.create_task(listen())
            await clock.sleep(2.0)
            command(400, 1)
            command(178, 1, 2.0)  # a speed limit for this boot only
            command(22)
            await sim.wait_until(lambda: sim.truth(1).up > 1.0)
            command(246, 1)  # in the air: denied
            await clock.sleep(1.0)
            command(21)
            await sim.wait_until(lambda: not sim.truth(1).armed, timeout=60.0)
            before = len(boot_ms)
            kept["charge"] = sim.vehicle(1).battery.state.remaining
            command(246, 1)
            await clock.sleep(3.0)
            kept["after"] = sim.vehicle(1).battery.state.remaining
            kept["speed"] = sim.vehicle(1).limits.max_speed
            task.cancel()
            return results[246], boot_ms[before - 5 :]

    rebooted, boot_ms = virtual_time.run(scenario())
    assert rebooted == [mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_ACCEPTED]
    drop = [i for i in range(1, len(boot_ms)) if boot_ms[i] < boot_ms[i - 1]]
    assert len(drop) == 1 and boot_ms[drop[0]] < 3000 < boot_ms[drop[0] - 1]
    # The same battery comes back (a reboot does not recharge it), the boot's speed limit does not.
    assert kept["charge"] < 1.0 and kept["after"] == pytest.approx(kept["charge"], abs=1e-3)
    assert kept["speed"] == cfg.limits.max_speed
