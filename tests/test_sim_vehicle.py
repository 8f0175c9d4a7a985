"""The sans-I/O vehicle against MAVLink frames built by a GCS codec, on an injected sim clock."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ecfleet.coverage.fields import paper_field
from ecfleet.fleet.mavlink import px4
from ecfleet.fleet.mavlink.codec import MavlinkCodec, mavlink
from ecfleet.fleet.mavlink.frames import Geodetic, MissionFrame
from ecfleet.fleet.sim.messages import ParamTable
from ecfleet.fleet.sim.physics import Limits
from ecfleet.fleet.sim.vehicle import PHYSICS_DT, Vehicle

NAN = math.nan
HOME = Geodetic(45.4064, 11.8768, 30.0)
POS_MASK = 0x09F8  # MAVSDK set_position_ned: position + yaw


class Bench:
    """A vehicle, a GCS codec (255/190) and a sim clock advanced by hand."""

    def __init__(self, system_id: int = 1, **kwargs: object) -> None:
        self.now = 100.0
        self.v = Vehicle(system_id, (10.0, 20.0), HOME, Limits(), self.now, **kwargs)  # type: ignore[arg-type]
        self.gcs = MavlinkCodec(255, 190)
        self.rx = MavlinkCodec(system_id, 1)
        self.out: list[mavlink.MAVLink_message] = []
        self.trace: dict[int, object] = {}  # time_boot_ms -> VehicleTruth after each tick

    def send(self, msg: mavlink.MAVLink_message) -> list[mavlink.MAVLink_message]:
        (decoded,) = self.rx.feed(self.gcs.encode(msg))
        replies = [m for m, _ in self.v.handle(decoded, self.now)]
        self.out.extend(replies)
        return replies

    def command(self, cmd: int, *params: float, target: int = 1) -> mavlink.MAVLink_message:
        p = [*params, *([NAN] * (7 - len(params)))]
        replies = self.send(mavlink.MAVLink_command_long_message(target, 1, cmd, 0, *p))
        acks = [m for m in replies if m.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1 and acks[0].command == cmd
        return acks[0]

    def setpoint(
        self,
        n: float,
        e: float,
        d: float,
        frame: int = mavlink.MAV_FRAME_LOCAL_NED,
        mask: int = POS_MASK,
    ) -> None:
        self.send(
            mavlink.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, frame, mask, n, e, d, 0, 0, 0, 0, 0, 0, 0.0, 0.0
            )
        )

    def advance(self, seconds: float, stream: tuple[float, float, float] | None = None) -> None:
        """Tick at 50 Hz for ``seconds``; stream a setpoint at 10 Hz if given."""
        steps = int(round(seconds / PHYSICS_DT))
        for i in range(steps):
            self.now += PHYSICS_DT
            if stream is not None and i % 5 == 0:
                self.setpoint(*stream)
            self.out.extend(self.v.tick(self.now))
            self.trace[self.v.time_boot_ms()] = self.v.truth()

    def of_type(self, name: str) -> list[mavlink.MAVLink_message]:
        return [m for m in self.out if m.get_type() == name]

    def texts(self) -> list[str]:
        return [m.text for m in self.of_type("STATUSTEXT")]

    def fly_to_hold(self, altitude: float = 2.5) -> None:
        assert self.command(400, 1).result == mavlink.MAV_RESULT_ACCEPTED
        assert self.command(22).result == mavlink.MAV_RESULT_ACCEPTED
        self.advance(altitude / 2.0 + 4.0)
        assert self.v.mode == "HOLD" and -self.v.state.down == pytest.approx(altitude, abs=0.1)


def test_unknown_command_is_unsupported_and_acked_to_the_sender() -> None:
    b = Bench()
    ack = b.command(31999, 1.0)
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
    assert (ack.target_system, ack.target_component) == (255, 190)


def test_commands_for_other_systems_or_components_are_ignored() -> None:
    b = Bench(system_id=3)
    assert b.send(mavlink.MAVLink_command_long_message(4, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)) == []
    assert b.send(mavlink.MAVLink_command_long_message(3, 2, 400, 0, 1, 0, 0, 0, 0, 0, 0)) == []
    assert not b.v.armed
    assert b.command(400, 1, target=0).result == mavlink.MAV_RESULT_ACCEPTED  # broadcast id 0
    assert b.v.armed


def test_offboard_refused_without_a_stream_and_accepted_with_one() -> None:
    b = Bench()
    ack = b.command(176, 129, px4.MainMode.OFFBOARD, 0)
    assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert b.v.mode == "HOLD" and any("Offboard" in t for t in b.texts())
    b.advance(1.0, stream=(0.0, 0.0, -3.0))
    assert b.command(176, 129, px4.MainMode.OFFBOARD, 0).result == mavlink.MAV_RESULT_ACCEPTED
    assert b.v.mode == "OFFBOARD"
    hb = b.of_type("HEARTBEAT")[-1]
    assert px4.mode_name(hb.custom_mode) == "OFFBOARD"


def test_set_mode_needs_custom_flag_and_separate_main_sub() -> None:
    b = Bench()
    assert b.command(176, 0, 4, 6).result == mavlink.MAV_RESULT_UNSUPPORTED
    packed = px4.custom_mode_for("LAND")  # the packed word in param2 is not a main mode
    assert b.command(176, 1, packed, 0).result != mavlink.MAV_RESULT_ACCEPTED
    assert b.command(176, 1, 4, 6).result == mavlink.MAV_RESULT_ACCEPTED
    assert b.v.mode == "LAND"


def test_offboard_loss_fails_safe_to_hold_after_com_of_loss_t() -> None:
    b = Bench()
    b.fly_to_hold()
    target = (3.0, -2.0, -5.0)
    b.advance(1.0, stream=target)
    assert b.command(176, 129, 6, 0).result == mavlink.MAV_RESULT_ACCEPTED
    b.advance(6.0, stream=target)
    assert np.allclose([b.v.state.north, b.v.state.east, b.v.state.down], target, atol=0.2)
    last_setpoint = b.v.last_setpoint
    b.out.clear()
    while b.v.mode == "OFFBOARD":
        b.advance(PHYSICS_DT)
    lost_after = b.now - last_setpoint
    assert 1.0 <= lost_after <= 1.0 + 2 * PHYSICS_DT
    assert b.v.mode == "HOLD" and b.v.failsafe
    assert any("offboard" in t.lower() for t in b.texts())
    hb = b.of_type("HEARTBEAT")[-1]
    assert (
        px4.mode_name(hb.custom_mode) == "HOLD" and hb.system_status == mavlink.MAV_STATE_CRITICAL
    )
    b.advance(3.0)  # holds where it was
    assert np.allclose([b.v.state.north, b.v.state.east, b.v.state.down], target, atol=0.3)


@pytest.mark.parametrize("speedup", [1.0, 10.0])
def test_a_fast_simulator_judges_offboard_loss_with_a_real_time_floor(speedup: float) -> None:
    """At speed-up 10 PX4's 1 s is 0.1 s of the host's time: the floor is 0.5 real seconds."""
    from ecfleet.fleet.sim.simulator import OFFBOARD_REAL_FLOOR

    b = Bench(offboard_floor=OFFBOARD_REAL_FLOOR * speedup)
    b.fly_to_hold()
    b.advance(1.0, stream=(0.0, 0.0, -4.0))
    assert b.command(176, 129, 6, 0).result == mavlink.MAV_RESULT_ACCEPTED
    last_setpoint = b.v.last_setpoint
    while b.v.mode == "OFFBOARD":
        b.advance(PHYSICS_DT)
    expected = max(1.0, OFFBOARD_REAL_FLOOR * speedup)  # 1 s at speed-up 1, 5 s at 10
    assert expected <= b.now - last_setpoint <= expected + 2 * PHYSICS_DT
    assert b.v.mode == "HOLD" and b.v.failsafe


def test_setpoint_in_unsupported_frame_is_dropped_with_statustext() -> None:
    b = Bench()
    b.setpoint(1.0, 1.0, -2.0, frame=mavlink.MAV_FRAME_BODY_FRD)
    assert b.v.offboard is None
    assert any("frame 12 unsupported" in t for t in b.texts())
    assert b.command(176, 129, 6, 0).result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED


def test_auto_disarm_without_takeoff_after_com_disarm_prflt() -> None:
    b = Bench()
    assert b.command(400, 1).result == mavlink.MAV_RESULT_ACCEPTED
    b.advance(9.8)
    assert b.v.armed
    b.advance(0.4)
    assert not b.v.armed
    assert any("disarm" in t.lower() for t in b.texts())


def test_land_touches_down_and_disarms_after_com_disarm_land() -> None:
    b = Bench()
    b.fly_to_hold()
    assert b.command(21).result == mavlink.MAV_RESULT_ACCEPTED
    while not b.v.state.on_ground:
        b.advance(PHYSICS_DT)
        assert b.v.landed_state() in (
            mavlink.MAV_LANDED_STATE_LANDING,
            mavlink.MAV_LANDED_STATE_ON_GROUND,
        )
    b.advance(1.8)
    assert b.v.armed
    b.advance(0.4)
    assert not b.v.armed and b.v.truth().landed


def test_takeoff_requires_arming_and_uses_mis_takeoff_alt() -> None:
    b = Bench()
    assert b.command(22).result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    set_alt = mavlink.MAVLink_param_set_message(
        1, 1, b"MIS_TAKEOFF_ALT", 6.0, mavlink.MAV_PARAM_TYPE_REAL32
    )
    (value,) = b.send(set_alt)
    assert value.get_type() == "PARAM_VALUE" and value.param_value == pytest.approx(6.0)
    b.fly_to_hold(altitude=6.0)
    assert b.v.truth().up == pytest.approx(6.0, abs=0.1)


def test_rtl_returns_home_and_lands() -> None:
    b = Bench()
    b.fly_to_hold()
    b.advance(1.0, stream=(15.0, 10.0, -8.0))
    b.command(176, 129, 6, 0)
    b.advance(12.0, stream=(15.0, 10.0, -8.0))
    assert b.command(20).result == mavlink.MAV_RESULT_ACCEPTED
    b.advance(40.0)
    s = b.v.state
    assert s.on_ground and math.hypot(s.north, s.east) < 0.5 and not b.v.armed


def test_params_list_and_bytewise_int_encoding() -> None:
    b = Bench(system_id=7)
    values = b.send(mavlink.MAVLink_param_request_list_message(7, 1))
    assert len(values) == values[0].param_count >= 9
    assert sorted(v.param_index for v in values) == list(range(len(values)))
    by_name = {v.param_id: v for v in values}
    for name in (
        "MIS_TAKEOFF_ALT",
        "COM_OF_LOSS_T",
        "COM_OBL_RC_ACT",
        "COM_DL_LOSS_T",
        "NAV_DLL_ACT",
        "COM_DISARM_LAND",
        "COM_DISARM_PRFLT",
        "MAV_SYS_ID",
        "MPC_XY_VEL_MAX",
    ):
        assert name in by_name
    sys_id = by_name["MAV_SYS_ID"]
    assert sys_id.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert ParamTable.decode(sys_id.param_value, sys_id.param_type) == 7
    (read,) = b.send(mavlink.MAVLink_param_request_read_message(7, 1, b"COM_OF_LOSS_T", -1))
    assert read.param_id == "COM_OF_LOSS_T" and read.param_value == pytest.approx(1.0)
    encoded = ParamTable.encode(4, mavlink.MAV_PARAM_TYPE_INT32)
    (echo,) = b.send(
        mavlink.MAVLink_param_set_message(
            7, 1, b"COM_OBL_RC_ACT", encoded, mavlink.MAV_PARAM_TYPE_INT32
        )
    )
    assert ParamTable.decode(echo.param_value, echo.param_type) == 4
    assert b.v.params["COM_OBL_RC_ACT"] == 4


def test_message_interval_and_request_message() -> None:
    b = Bench()
    assert (
        b.command(511, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 500_000).result
        == mavlink.MAV_RESULT_ACCEPTED
    )
    b.advance(5.0)
    assert 9 <= len(b.of_type("LOCAL_POSITION_NED")) <= 11
    assert b.command(511, 9999, 1000).result == mavlink.MAV_RESULT_UNSUPPORTED
    b.out.clear()
    for msg_id, name in (
        (148, "AUTOPILOT_VERSION"),
        (242, "HOME_POSITION"),
        (49, "GPS_GLOBAL_ORIGIN"),
    ):
        assert b.command(512, msg_id).result == mavlink.MAV_RESULT_ACCEPTED
        assert b.out[-1].get_type() == name
    assert b.command(512, 9999).result == mavlink.MAV_RESULT_DENIED
    assert (
        b.command(520, 1).result == mavlink.MAV_RESULT_ACCEPTED
        and b.out[-1].get_type() == "AUTOPILOT_VERSION"
    )
    assert (
        b.command(410).result == mavlink.MAV_RESULT_ACCEPTED
        and b.out[-1].get_type() == "HOME_POSITION"
    )


def test_ping_timesync_and_empty_mission() -> None:
    b = Bench()
    (pong,) = b.send(mavlink.MAVLink_ping_message(123456, 9, 0, 0))
    assert (pong.time_usec, pong.seq, pong.target_system, pong.target_component) == (
        123456,
        9,
        255,
        190,
    )
    (ts,) = b.send(mavlink.MAVLink_timesync_message(0, 777))
    assert ts.ts1 == 777 and ts.tc1 > 0
    (count,) = b.send(mavlink.MAVLink_mission_request_list_message(1, 1, 0))
    assert count.get_type() == "MISSION_COUNT" and count.count == 0 and count.target_system == 255


def test_telemetry_rates_and_health_bits() -> None:
    b = Bench()
    b.advance(10.0)
    counts = {
        name: len(b.of_type(name))
        for name in (
            "HEARTBEAT",
            "SYS_STATUS",
            "LOCAL_POSITION_NED",
            "GLOBAL_POSITION_INT",
            "ATTITUDE",
            "GPS_RAW_INT",
            "HOME_POSITION",
            "GPS_GLOBAL_ORIGIN",
            "SYSTEM_TIME",
            "EXTENDED_SYS_STATE",
        )
    }
    assert counts["HEARTBEAT"] in (10, 11) and counts["SYS_STATUS"] in (10, 11)
    assert 295 <= counts["LOCAL_POSITION_NED"] <= 305
    assert 49 <= counts["GLOBAL_POSITION_INT"] <= 51 and 99 <= counts["ATTITUDE"] <= 101
    assert (
        counts["HOME_POSITION"] >= 5
        and counts["GPS_GLOBAL_ORIGIN"] >= 5
        and counts["SYSTEM_TIME"] >= 10
    )
    status = b.of_type("SYS_STATUS")[-1]
    needed = mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_PREARM_CHECK | 7
    assert status.onboard_control_sensors_health & needed == needed
    hb = b.of_type("HEARTBEAT")[-1]
    assert (hb.type, hb.autopilot, hb.system_status) == (2, 12, mavlink.MAV_STATE_STANDBY)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and not hb.base_mode & 128


def test_sensor_reads_the_field_at_the_true_position(rng: np.random.Generator) -> None:
    field = paper_field().scaled(100.0)
    b = Bench(field=field, noise_std=0.5, sensor_rate_hz=5.0, rng=rng)
    b.fly_to_hold()
    b.advance(1.0, stream=(30.0, 25.0, -10.0))
    b.command(176, 129, 6, 0)
    b.out.clear()
    b.advance(80.0, stream=(30.0, 25.0, -10.0))
    readings = b.of_type("NAMED_VALUE_FLOAT")
    assert 399 <= len(readings) <= 401 and {m.name for m in readings} == {"FIELD"}
    residuals = []
    for reading in readings:
        truth = b.trace[reading.time_boot_ms]  # the true position at the reading's timestamp
        residuals.append(reading.value - field(np.array([truth.north, truth.east]))[0])
    r = np.array(residuals)
    # 400 draws of N(0, 0.5^2): the mean is within 6 standard errors, the std within 25 %.
    assert abs(r.mean()) < 6 * 0.5 / math.sqrt(len(r))
    assert 0.375 < r.std() < 0.625


def test_command_int_is_handled_like_command_long() -> None:
    b = Bench()
    msg = mavlink.MAVLink_command_int_message(
        1, 1, mavlink.MAV_FRAME_GLOBAL, 400, 0, 0, 1.0, 0, 0, 0, 0, 0, 0.0
    )
    (ack, *_) = b.send(msg)
    assert (
        ack.get_type() == "COMMAND_ACK"
        and ack.command == 400
        and ack.result == mavlink.MAV_RESULT_ACCEPTED
    )
    assert b.v.armed
    (ack, *_) = b.send(
        mavlink.MAVLink_command_int_message(1, 1, 0, 31999, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    )
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED


def test_velocity_setpoints_local_and_body_frame() -> None:
    b = Bench()
    b.fly_to_hold(altitude=2.5)
    velocity_mask = 0x0DC7  # ignore position, acceleration, yaw
    vel = mavlink.MAVLink_set_position_target_local_ned_message

    def stream_velocity(frame: int, vx: float, vy: float, seconds: float) -> None:
        for _ in range(int(seconds * 10)):
            b.send(vel(0, 1, 1, frame, velocity_mask, 0, 0, 0, vx, vy, 0.0, 0, 0, 0, 0, 0))
            b.advance(0.1)

    stream_velocity(mavlink.MAV_FRAME_LOCAL_NED, 0.0, 2.0, 1.0)
    assert b.command(176, 129, 6, 0).result == mavlink.MAV_RESULT_ACCEPTED
    stream_velocity(mavlink.MAV_FRAME_LOCAL_NED, 0.0, 2.0, 3.0)
    assert (b.v.state.v_north, b.v.state.v_east) == pytest.approx((0.0, 2.0), abs=1e-6)
    # Body frame: forward is the heading (yaw 0 = north here).
    stream_velocity(mavlink.MAV_FRAME_BODY_NED, 1.5, 0.0, 3.0)
    assert (b.v.state.v_north, b.v.state.v_east) == pytest.approx((1.5, 0.0), abs=1e-6)
    assert b.v.mode == "OFFBOARD" and -b.v.state.down == pytest.approx(2.5, abs=0.05)


def test_reposition_holds_at_the_geodetic_target() -> None:
    b = Bench()
    assert (
        b.command(192, -1, 1, 0, NAN, 45.4065, 11.8769, 40.0).result
        == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    )
    b.fly_to_hold()
    frame = MissionFrame(HOME)
    point = frame.to_geodetic(12.0, -7.0, 0.0)
    lat, lon = point.latitude, point.longitude
    assert (
        b.command(192, -1, 1, 0, NAN, lat, lon, HOME.altitude + 6.0).result
        == mavlink.MAV_RESULT_ACCEPTED
    )
    b.advance(15.0)
    s = b.v.state
    # COMMAND_LONG carries degrees as float32 (~0.5 m resolution); COMMAND_INT is exact below.
    assert b.v.mode == "HOLD" and (s.north, s.east, s.down) == pytest.approx(
        (12.0, -7.0, -6.0), abs=0.5
    )
    msg = mavlink.MAVLink_command_int_message(
        1,
        1,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        192,
        0,
        0,
        -1,
        1,
        0,
        NAN,
        round(HOME.latitude * 1e7),
        round(HOME.longitude * 1e7),
        3.0,
    )
    (ack, *_) = b.send(msg)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    b.advance(15.0)
    assert (b.v.state.north, b.v.state.east, b.v.state.down) == pytest.approx(
        (0.0, 0.0, -3.0), abs=0.05
    )


def test_data_link_loss_action_when_enabled() -> None:
    b = Bench()
    gcs_heartbeat = mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
    )
    b.send(gcs_heartbeat)
    b.fly_to_hold()
    b.advance(15.0)  # NAV_DLL_ACT = 0 (default): silence is fine
    assert b.v.mode == "HOLD" and not b.v.failsafe
    rtl = ParamTable.encode(2, mavlink.MAV_PARAM_TYPE_INT32)
    b.send(
        mavlink.MAVLink_param_set_message(1, 1, b"NAV_DLL_ACT", rtl, mavlink.MAV_PARAM_TYPE_INT32)
    )
    b.send(gcs_heartbeat)
    last = b.now
    while b.v.mode != "RTL":
        b.advance(PHYSICS_DT)
    assert (
        b.v.params["COM_DL_LOSS_T"] < b.now - last <= b.v.params["COM_DL_LOSS_T"] + 2 * PHYSICS_DT
    )
    assert b.v.failsafe and any("data link lost" in t for t in b.texts())
    b.send(gcs_heartbeat)
    assert any("regained" in t for t in b.texts())


def test_home_position_is_built_again_only_when_the_home_moves() -> None:
    b = Bench()
    b.advance(5.0)
    homes = b.of_type("HOME_POSITION")
    assert len(homes) >= 2 and all(h is homes[0] for h in homes)  # one message while home stays
    assert homes[0].time_usec <= 20_000  # stamped when first built, at boot (PX4: when set)
    origins = b.of_type("GPS_GLOBAL_ORIGIN")
    assert len(origins) >= 2 and all(o is origins[0] for o in origins)
    assert b.command(179, 1).result == mavlink.MAV_RESULT_ACCEPTED  # DO_SET_HOME: here
    b.advance(0.5)
    b.v.state = b.v.state._replace(north=7.0)
    assert b.command(179, 1).result == mavlink.MAV_RESULT_ACCEPTED
    moved = b.of_type("HOME_POSITION")[-1]
    assert moved is not homes[0] and moved.x == 7.0 and moved.time_usec == b.v.time_usec()
