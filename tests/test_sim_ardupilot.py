"""The ArduCopter flavour of the sans-I/O vehicle, against frames a GCS codec builds, on a hand-run clock."""

from __future__ import annotations

import math

import pytest
from pymavlink import mavutil

from ecfleet.errors import ConfigError
from ecfleet.fleet.mavlink import ardupilot
from ecfleet.fleet.mavlink.codec import MavlinkCodec, mavlink
from ecfleet.fleet.mavlink.frames import Geodetic
from ecfleet.fleet.sim.ardupilot_vehicle import POSITION_DELAY, ArduCopterVehicle
from ecfleet.fleet.sim.physics import Limits
from ecfleet.fleet.sim.vehicle import PHYSICS_DT
from ecfleet.missions.examples import example_path
from ecfleet.missions.files.config import load_mission
from ecfleet.missions.run.sim_setup import sim_config

M = mavlink
HOME = Geodetic(45.4064, 11.8768, 30.0)
ACCEPTED, FAILED = M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_FAILED
POS_MASK = 0x0DF8  # position only, ignore yaw (ArduPilot's GUIDED documentation)
VEL_MASK = 0x0DC7  # velocity only
GUIDED, LAND, RTL, LOITER = (ardupilot.MODES[n] for n in ("GUIDED", "LAND", "RTL", "LOITER"))


class Bench:
    """An ArduCopter vehicle, a GCS codec (255/190) and a sim clock advanced by hand."""

    def __init__(self, **kwargs: object) -> None:
        self.now = 100.0
        self.v = ArduCopterVehicle(1, (10.0, 20.0), HOME, Limits(), self.now, **kwargs)  # type: ignore[arg-type]
        self.gcs = MavlinkCodec(255, 190)
        self.rx = MavlinkCodec(1, 1)
        self.out: list[mavlink.MAVLink_message] = []

    def send(self, msg: mavlink.MAVLink_message, codec: MavlinkCodec | None = None) -> list:
        (decoded,) = self.rx.feed((codec or self.gcs).encode(msg))
        replies = [m for m, _ in self.v.handle(decoded, self.now)]
        self.out.extend(replies)
        return replies

    def command(self, cmd: int, *params: float) -> int:
        p = [*params, *([0.0] * (7 - len(params)))]
        replies = self.send(M.MAVLink_command_long_message(1, 1, cmd, 0, *p))
        (ack,) = [m for m in replies if m.get_type() == "COMMAND_ACK"]
        assert ack.command == cmd
        return int(ack.result)

    def mode(self, number: int) -> int:
        return self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number)

    def arm(self) -> int:
        return self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def takeoff(self, altitude: float) -> int:
        return self.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, altitude)

    def gcs_heartbeat(self, codec: MavlinkCodec | None = None) -> None:
        self.send(
            M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3), codec
        )

    def param_set(self, name: str, value: float) -> list:
        return self.send(
            M.MAVLink_param_set_message(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
        )

    def advance(self, seconds: float, heartbeat: bool = False) -> None:
        for i in range(int(round(seconds / PHYSICS_DT))):
            self.now += PHYSICS_DT
            if heartbeat and i % 50 == 0:
                self.gcs_heartbeat()
            self.out.extend(self.v.tick(self.now))

    def until(self, predicate: object, limit: float, heartbeat: bool = False) -> float:
        """Advance until ``predicate()`` holds (at most ``limit`` sim s); the sim s it took."""
        start = self.now
        while not predicate():  # type: ignore[operator]
            assert self.now - start < limit, f"not within {limit} s: {self.v.truth()}"
            self.advance(0.1, heartbeat)
        return self.now - start

    def texts(self) -> list[str]:
        return [m.text for m in self.out if m.get_type() == "STATUSTEXT"]

    def heartbeat(self) -> mavlink.MAVLink_message:
        return self.v.message(M.MAVLINK_MSG_ID_HEARTBEAT)

    def ready(self) -> None:
        self.advance(POSITION_DELAY + 0.1)

    def airborne(self, altitude: float = 10.0) -> None:
        self.ready()
        assert self.mode(GUIDED) == ACCEPTED and self.arm() == ACCEPTED
        assert self.takeoff(altitude) == ACCEPTED
        self.until(lambda: abs(self.v.truth().up - altitude) < 0.1, 30.0)


def test_mode_numbers_are_pymavlinks_arducopter_table() -> None:
    acm = mavutil.mode_mapping_acm
    for number, name in acm.items():
        if name in ardupilot.MODES:
            assert ardupilot.MODES[name] == number
            assert ardupilot.mode_name(number) == name
    assert ardupilot.custom_mode_for("SMART_RTL") == 21 and ardupilot.mode_name(99) == "UNKNOWN(99)"


def test_heartbeat_is_arducopters_from_boot_to_flight() -> None:
    b = Bench()
    hb = b.heartbeat()
    assert (hb.type, hb.autopilot) == (M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert hb.custom_mode == ardupilot.MODES["STABILIZE"]  # INITIAL_MODE 0
    assert (hb.base_mode, hb.system_status) == (0x51, M.MAV_STATE_STANDBY)
    assert mavutil.mode_string_v10(hb) == "STABILIZE"
    b.airborne()
    hb = b.heartbeat()
    assert (hb.custom_mode, hb.base_mode, hb.system_status) == (GUIDED, 0xD9, M.MAV_STATE_ACTIVE)


def test_only_heartbeats_until_streams_are_asked_for_and_no_position_before_the_estimate() -> None:
    b = Bench()
    b.advance(1.0)
    assert {m.get_type() for m in b.out} <= {"HEARTBEAT", "MISSION_CURRENT", "STATUSTEXT"}
    b.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_ALL, 4, 1))
    b.out.clear()
    b.advance(0.5)
    kinds = {m.get_type() for m in b.out}
    assert {"SYS_STATUS", "ATTITUDE", "AHRS", "AHRS2", "BATTERY_STATUS", "MEMINFO"} <= kinds
    assert "LOCAL_POSITION_NED" not in kinds and "GLOBAL_POSITION_INT" not in kinds
    assert b.command(M.MAV_CMD_GET_HOME_POSITION) == FAILED
    lpn = M.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    assert b.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, 1e5, math.nan) == M.MAV_RESULT_DENIED
    assert b.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, 1e5, 0.0) == ACCEPTED
    b.advance(POSITION_DELAY)
    assert "EKF3 IMU0 is using GPS" in b.texts()
    assert {"LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"} <= {m.get_type() for m in b.out}
    assert b.command(M.MAV_CMD_GET_HOME_POSITION) == ACCEPTED
    b.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_ALL, 0, 0))
    b.advance(1.5)
    b.out.clear()
    b.advance(1.5)
    assert {m.get_type() for m in b.out} <= {"HEARTBEAT"}


def test_arming_is_refused_without_a_position_and_in_modes_that_cannot_arm() -> None:
    b = Bench()
    assert b.mode(GUIDED) == ACCEPTED  # disarmed: no position check on a mode change
    assert b.arm() == FAILED and "PreArm: Need Position Estimate" in b.texts()
    assert b.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 2989) == FAILED  # mandatory, even forced
    b.ready()
    for mode in ("LAND", "RTL", "BRAKE"):
        assert b.mode(ardupilot.MODES[mode]) == ACCEPTED
        b.out.clear()
        assert b.arm() == FAILED and b.texts() == ["Arm: Mode not armable"]
    assert b.mode(ardupilot.MODES["AUTO"]) == FAILED  # AUTO is not simulated: init fails
    assert "Mode change to AUTO failed: init failed" in b.texts()
    assert b.mode(ardupilot.MODES["STABILIZE"]) == ACCEPTED and b.arm() == ACCEPTED
    assert b.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 7) == M.MAV_RESULT_UNSUPPORTED


def test_takeoff_needs_arming_a_takeoff_mode_and_the_ground() -> None:
    b = Bench()
    b.ready()
    assert b.mode(GUIDED) == ACCEPTED
    assert b.takeoff(10.0) == FAILED  # disarmed
    assert b.mode(ardupilot.MODES["STABILIZE"]) == ACCEPTED and b.arm() == ACCEPTED
    assert b.takeoff(10.0) == FAILED  # STABILIZE has no user takeoff
    assert b.mode(GUIDED) == ACCEPTED
    assert b.takeoff(0.0) == FAILED  # not above the current altitude
    assert b.takeoff(10.0) == ACCEPTED
    b.until(lambda: b.v.truth().up > 9.9, 30.0)
    assert b.v.truth().mode == "GUIDED" and b.takeoff(20.0) == FAILED  # not landed


def test_takeoff_as_command_int_needs_the_relative_altitude_frame() -> None:
    b = Bench()
    b.ready()
    assert b.mode(GUIDED) == ACCEPTED and b.arm() == ACCEPTED

    def takeoff_int(frame: int) -> int:
        msg = M.MAVLink_command_int_message(1, 1, frame, 22, 0, 0, 0, 0, 0, 0, 0, 0, 12.0)
        (ack,) = [m for m in b.send(msg) if m.get_type() == "COMMAND_ACK"]
        return int(ack.result)

    assert takeoff_int(M.MAV_FRAME_GLOBAL) == M.MAV_RESULT_DENIED
    assert takeoff_int(M.MAV_FRAME_GLOBAL_RELATIVE_ALT) == ACCEPTED
    b.until(lambda: b.v.truth().up > 11.9, 30.0)


def test_auto_disarm_after_disarm_delay_on_the_ground() -> None:
    b = Bench()
    b.ready()
    assert b.mode(GUIDED) == ACCEPTED and b.arm() == ACCEPTED
    took = b.until(lambda: not b.v.armed, 15.0)
    assert 10.0 - 0.1 <= took <= 10.0 + 0.2  # DISARM_DELAY, 10 s
    assert "Disarming motors" in b.texts()
    b.param_set("DISARM_DELAY", 0)
    assert b.arm() == ACCEPTED
    b.advance(20.0)
    assert b.v.armed


def test_guided_holds_the_last_position_target_and_stops_a_stale_velocity() -> None:
    b = Bench()
    b.airborne()
    target = (30.0, -10.0, -15.0)
    b.send(
        M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, POS_MASK, *target, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )
    b.until(
        lambda: math.dist((b.v.state.north, b.v.state.east, b.v.state.down), target) < 0.05, 60.0
    )
    b.advance(60.0)  # no stream, no failsafe: GUIDED holds it
    s = b.v.state
    assert b.v.mode == "GUIDED" and math.dist((s.north, s.east, s.down), target) < 0.05
    b.send(
        M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, VEL_MASK, 0, 0, 0, 2.0, 0, 0, 0, 0, 0, 0, 0
        )
    )
    b.advance(2.0)
    assert b.v.state.v_north > 1.5
    b.advance(3.0)  # GUID_TIMEOUT (3 s) after the last velocity target: it stops
    b.advance(4.0)
    assert abs(b.v.state.v_north) < 0.05 and b.v.mode == "GUIDED"
    assert b.mode(LOITER) == ACCEPTED
    here = b.v.state.north
    b.send(
        M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, POS_MASK, here + 20, 0, -15, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )
    b.advance(5.0)
    assert abs(b.v.state.north - here) < 0.5  # ignored outside GUIDED


def test_global_target_above_home_in_guided() -> None:
    b = Bench()
    b.airborne()
    g = b.v.build.to_geodetic(b.v.state.north + 25.0, b.v.state.east, 0.0)
    msg = M.MAVLink_set_position_target_global_int_message(
        0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POS_MASK,
        round(g.latitude * 1e7), round(g.longitude * 1e7), 12.0, 0, 0, 0, 0, 0, 0, 0, 0,
    )  # fmt: skip
    north = b.v.state.north
    b.send(msg)
    b.until(
        lambda: abs(b.v.state.north - north - 25.0) < 0.1 and abs(b.v.truth().up - 12.0) < 0.1, 60.0
    )


def test_a_mission_item_with_current_2_is_a_guided_fly_to() -> None:
    b = Bench()
    b.airborne()
    g = b.v.build.to_geodetic(b.v.state.north - 15.0, b.v.state.east + 5.0, 0.0)
    lat, lon = round(g.latitude * 1e7), round(g.longitude * 1e7)

    def fly_to() -> int:
        frame = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        item = M.MAVLink_mission_item_int_message(
            1, 1, 0, frame, 16, 2, 1, 0, 0, 0, 0, lat, lon, 8.0, 0
        )
        (ack,) = b.send(item)
        return int(ack.type)

    north = b.v.state.north
    assert fly_to() == M.MAV_MISSION_ACCEPTED
    b.until(
        lambda: abs(b.v.state.north - north + 15.0) < 0.1 and abs(b.v.truth().up - 8.0) < 0.1, 60.0
    )
    assert b.mode(LOITER) == ACCEPTED and fly_to() == M.MAV_MISSION_ERROR  # GUIDED only


def test_land_disarms_at_touchdown_and_set_mode_message_needs_no_ack() -> None:
    b = Bench()
    b.airborne()
    replies = b.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LAND))
    assert not [m for m in replies if m.get_type() == "COMMAND_ACK"] and b.v.mode == "LAND"
    b.until(lambda: not b.v.armed, 60.0)
    assert b.v.truth().landed and b.v.mode == "LAND"
    assert (
        b.v.message(M.MAVLink_extended_sys_state_message.id).landed_state
        == M.MAV_LANDED_STATE_ON_GROUND
    )


def test_rtl_climbs_to_rtl_alt_returns_and_lands() -> None:
    b = Bench()
    b.airborne(5.0)
    b.send(
        M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, POS_MASK, 30, 30, -5, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )
    b.until(lambda: math.hypot(b.v.state.north - 30, b.v.state.east - 30) < 0.1, 60.0)
    assert b.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == ACCEPTED
    peak = 0.0
    while b.v.armed:
        b.advance(0.2)
        peak = max(peak, b.v.truth().up)
        if b.v.rtl_phase == "return":
            assert abs(b.v.truth().up - 15.0) < 0.3  # RTL_ALT 1500 cm
        assert b.now < 300
    s = b.v.state
    assert abs(peak - 15.0) < 0.3 and math.hypot(s.north, s.east) < 0.5 and b.v.mode == "RTL"


def test_gcs_failsafe_counts_only_heartbeats_from_sysid_mygcs() -> None:
    b = Bench()
    b.param_set("FS_GCS_ENABLE", 1)  # RTL
    b.airborne()
    other = MavlinkCodec(200, 190)
    b.gcs_heartbeat()
    for _ in range(70):  # 7 s of heartbeats from a GCS that is not SYSID_MYGCS (255)
        b.gcs_heartbeat(other)
        b.advance(0.1)
    assert b.v.mode == "RTL" and "GCS Failsafe" in b.texts()
    assert b.heartbeat().system_status == M.MAV_STATE_CRITICAL
    b.gcs_heartbeat()
    assert "GCS Failsafe Cleared" in b.texts() and b.heartbeat().system_status == M.MAV_STATE_ACTIVE


def test_gcs_failsafe_waits_for_fs_gcs_timeout_and_lands_with_action_5() -> None:
    b = Bench()
    b.param_set("FS_GCS_ENABLE", 5)
    b.airborne()
    b.gcs_heartbeat()
    took = b.until(lambda: b.v.mode == "LAND", 10.0)
    assert 5.0 - 0.2 <= took <= 5.0 + 0.3  # FS_GCS_TIMEOUT


def test_battery_failsafe_returns_at_low_and_lands_at_critical() -> None:
    b = Bench()
    b.airborne()
    volts = b.v.battery.state.voltage
    b.param_set("BATT_LOW_VOLT", volts + 1.0)
    took = b.until(lambda: b.v.mode == "RTL", 15.0)
    assert 10.0 - 0.2 <= took <= 10.0 + 0.3  # BATT_LOW_TIMER
    assert any(t.startswith("Battery 1 is low") for t in b.texts())
    b.param_set("BATT_CRT_VOLT", volts + 0.5)
    b.until(lambda: b.v.mode == "LAND", 15.0)
    assert any(t.startswith("Battery 1 is critical") for t in b.texts())
    assert (
        b.v.message(M.MAVLINK_MSG_ID_BATTERY_STATUS).charge_state
        == M.MAV_BATTERY_CHARGE_STATE_CRITICAL
    )


def test_params_are_plain_floats_with_their_own_type() -> None:
    b = Bench()
    replies = b.send(M.MAVLink_param_request_read_message(1, 1, b"RTL_ALT", -1))
    (value,) = replies
    assert (value.param_value, value.param_type) == (1500.0, M.MAV_PARAM_TYPE_INT32)
    (value,) = [m for m in b.param_set("RTL_ALT", 2000.4) if m.get_type() == "PARAM_VALUE"]
    assert (value.param_value, value.param_type) == (2000.0, M.MAV_PARAM_TYPE_INT32)
    assert b.param_set("NO_SUCH_PARAM", 1.0) == []  # ArduPilot answers nothing
    names = {
        m.param_id
        for m in b.send(M.MAVLink_param_request_list_message(1, 1))
        if m.get_type() == "PARAM_VALUE"
    }
    wanted = {"WPNAV_SPEED", "RTL_ALT", "BATT_LOW_VOLT", "FS_GCS_ENABLE", "FENCE_ENABLE"}
    assert wanted | {"DISARM_DELAY", "SYSID_THISMAV", "FRAME_CLASS"} <= names
    assert any(t.startswith("ArduCopter V") for t in b.texts())  # the banner


def test_mission_item_0_is_home_and_counted() -> None:
    b = Bench()
    b.ready()
    b.send(M.MAVLink_mission_request_list_message(1, 1, 0))
    (count,) = [m for m in b.out if m.get_type() == "MISSION_COUNT"]
    assert count.count == 1  # home alone
    (upload,) = b.send(M.MAVLink_mission_count_message(1, 1, 3, 0))
    assert upload.seq == 0
    for seq in range(3):  # a placeholder at 0, then two waypoints
        item = M.MAVLink_mission_item_int_message(
            1, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 16, 0, 1, 0, 0, 0, 0,
            0 if seq == 0 else 454070000 + seq, 0 if seq == 0 else 118770000, 10.0, 0,
        )  # fmt: skip
        (reply,) = b.send(item)
    assert reply.get_type() == "MISSION_ACK" and reply.type == M.MAV_MISSION_ACCEPTED
    (home,) = b.send(M.MAVLink_mission_request_int_message(1, 1, 0, 0))
    assert (home.x, home.y) == (round(HOME.latitude * 1e7), round(HOME.longitude * 1e7))
    assert home.frame == M.MAV_FRAME_GLOBAL and abs(home.z - HOME.altitude) < 1e-3
    (first,) = b.send(M.MAVLink_mission_request_int_message(1, 1, 1, 0))
    assert first.x == 454070001
    assert b.v.message(M.MAVLINK_MSG_ID_MISSION_CURRENT).total == 2  # without home


@pytest.mark.parametrize(
    ("value", "error"),
    [
        (["px4"], "vehicles.autopilots must have 2 entries"),
        (["px4", "betaflight"], 'entries must be one of "px4", "ardupilot", got \'betaflight\''),
        (3, "must be one of"),
    ],
)
def test_mission_file_autopilots_are_checked(value: object, error: str) -> None:
    with pytest.raises(ConfigError, match="vehicles.autopilots") as info:
        load_mission(example_path("paper.toml"), {"vehicles": {"count": 2, "autopilots": value}})
    assert error.split(" must")[-1].split(", got")[0] in str(info.value)
    assert "\n" not in str(info.value)


def test_mission_file_autopilots_flow_into_the_simulator() -> None:
    both = {"vehicles": {"count": 2, "autopilots": ["ardupilot", "px4"]}}
    cfg = sim_config(load_mission(example_path("paper.toml"), both), sensor=False)
    assert [v.autopilot for v in cfg.vehicles] == ["ardupilot", "px4"]
    one = {"vehicles": {"count": 3, "autopilots": "ardupilot"}}
    cfg = sim_config(load_mission(example_path("paper.toml"), one), sensor=False)
    assert [v.autopilot for v in cfg.vehicles] == ["ardupilot"] * 3
