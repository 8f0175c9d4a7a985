"""PX4 behaviours at the edges a ground station meets: an altitude-only reposition, an empty pack, the fence bits."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest
from pymavlink import mavutil

from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.codec import MavlinkCodec, mavlink
from ecfleet.fleet.mavlink.frames import Geodetic, MissionFrame
from ecfleet.fleet.sim.battery import EMERGENCY, BatteryModel
from ecfleet.fleet.sim.physics import Limits
from ecfleet.fleet.sim.simulator import FleetSimulator
from ecfleet.fleet.sim.vehicle import PHYSICS_DT, Vehicle
from ecfleet.missions.run.sim_setup import example_sim_config

from support.ports import free_udp_base

NAN = math.nan
HOME = Geodetic(45.4064, 11.8768, 30.0)
UNCHANGED = 2**31 - 1  # INT32_MAX: COMMAND_INT's "no latitude / longitude" (QGC, MAVSDK)
WAIT = 20.0  # real seconds, bound of each wait (never reached when things work)
GEOFENCE = mavlink.MAV_SYS_STATUS_GEOFENCE


class Bench:
    """One vehicle, a GCS codec (255/190) and a sim clock advanced by hand."""

    def __init__(self, charge: float = 1.0, capacity_wh: float = 150.0) -> None:
        self.now = 0.0
        model = BatteryModel(capacity_wh=capacity_wh)
        self.v = Vehicle(1, (0.0, 0.0), HOME, Limits(), self.now, battery=model, charge=charge)
        self.gcs, self.rx = MavlinkCodec(255, 190), MavlinkCodec(1, 1)
        self.out: list[mavlink.MAVLink_message] = []

    def send(self, msg: mavlink.MAVLink_message) -> list[mavlink.MAVLink_message]:
        (decoded,) = self.rx.feed(self.gcs.encode(msg))
        return [m for m, _ in self.v.handle(decoded, self.now)]

    def ack(self, replies: list[mavlink.MAVLink_message]) -> int:
        return next(int(m.result) for m in replies if m.get_type() == "COMMAND_ACK")

    def command(self, cmd: int, *params: float) -> int:
        p = [*params, *([NAN] * (7 - len(params)))]
        return self.ack(self.send(mavlink.MAVLink_command_long_message(1, 1, cmd, 0, *p)))

    def reposition_int(self, frame: int, x: int, y: int, z: float, speed: float = -1) -> int:
        msg = mavlink.MAVLink_command_int_message(
            1, 1, frame, mavlink.MAV_CMD_DO_REPOSITION, 0, 0, speed, 1, 0, NAN, x, y, z
        )
        return self.ack(self.send(msg))

    def set_param(self, name: str, value: float, kind: int = mavlink.MAV_PARAM_TYPE_REAL32) -> None:
        if kind == mavlink.MAV_PARAM_TYPE_INT32:
            value = float(np.array([int(value)], dtype=np.int32).view(np.float32)[0])
        msg = mavlink.MAVLink_param_set_message(1, 1, name.encode(), value, kind)
        (echo,) = self.send(msg)
        assert echo.param_id == name

    def advance(self, seconds: float) -> None:
        for _ in range(int(round(seconds / PHYSICS_DT))):
            self.now += PHYSICS_DT
            self.out.extend(self.v.tick(self.now))

    def airborne(self, up: float = 5.0) -> None:
        assert self.command(400, 1) == mavlink.MAV_RESULT_ACCEPTED
        assert self.command(22, *[NAN] * 6, HOME.altitude + up) == mavlink.MAV_RESULT_ACCEPTED
        self.advance(6.0)
        assert self.v.mode == "HOLD" and not self.v.state.on_ground

    def texts(self) -> list[str]:
        return [m.text for m in self.out if m.get_type() == "STATUSTEXT"]


# --------------------------------------------------------------------------- DO_REPOSITION
def test_an_altitude_only_reposition_keeps_the_horizontal_target() -> None:
    b = Bench()
    b.airborne()
    goal = MissionFrame(HOME).to_geodetic(30.0, -20.0, -5.0)
    lat, lon = round(goal.latitude * 1e7), round(goal.longitude * 1e7)
    rel = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert b.reposition_int(rel, lat, lon, 5.0) == mavlink.MAV_RESULT_ACCEPTED
    b.advance(2.0)  # on the way, well short of the goal
    s = b.v.state
    assert 0.0 < s.north < 25.0
    # QGC's "change altitude" / MAVSDK: lat and lon INT32_MAX, only the altitude given
    assert b.reposition_int(rel, UNCHANGED, UNCHANGED, 12.0) == mavlink.MAV_RESULT_ACCEPTED
    assert b.v.target[:2] == pytest.approx((30.0, -20.0), abs=0.01)  # the horizontal target stays
    assert b.v.target[2] == pytest.approx(-12.0, abs=0.01)
    b.advance(20.0)
    s = b.v.state
    assert (s.north, s.east, s.down) == pytest.approx((30.0, -20.0, -12.0), abs=0.3)


def test_an_altitude_only_reposition_in_hold_keeps_the_position_and_amsl_is_amsl() -> None:
    b = Bench()
    b.airborne()
    here = b.v.state
    absolute = mavlink.MAV_FRAME_GLOBAL_INT
    amsl = HOME.altitude + 9.0
    assert b.reposition_int(absolute, UNCHANGED, UNCHANGED, amsl) == mavlink.MAV_RESULT_ACCEPTED
    b.advance(8.0)
    s = b.v.state
    assert (s.north, s.east) == pytest.approx((here.north, here.east), abs=0.3)
    assert s.down == pytest.approx(-9.0, abs=0.2)
    # the same with COMMAND_LONG's NaN latitude / longitude
    assert b.command(192, -1, 1, 0, NAN, NAN, NAN, HOME.altitude + 6.0) == 0
    assert b.v.target == pytest.approx((here.north, here.east, -6.0), abs=0.3)
    b.advance(1.0)  # descending
    # nothing given at all: a pause where the vehicle can stop (PX4)
    assert b.reposition_int(absolute, UNCHANGED, UNCHANGED, NAN) == mavlink.MAV_RESULT_ACCEPTED
    s = b.v.state
    assert -9.0 < b.v.target[2] < -6.0 and b.v.target[2] > s.down  # stops short, going down
    b.advance(5.0)
    assert b.v.state.down == pytest.approx(b.v.target[2], abs=0.1)


def test_a_nan_sent_as_an_integer_latitude_is_denied_as_px4_does() -> None:
    b = Bench()
    b.airborne()
    nan_bits = 0x7FF80000  # a float NaN cast to int by mistake (PX4 mavlink_receiver)
    rel = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert b.reposition_int(rel, nan_bits, nan_bits, 8.0) == mavlink.MAV_RESULT_DENIED
    # one axis unchanged and the other given is not a position either
    assert b.reposition_int(rel, UNCHANGED, 118768000, 8.0) == mavlink.MAV_RESULT_DENIED


# --------------------------------------------------------------------------- empty battery
def test_with_com_low_bat_act_0_the_vehicle_warns_then_lands_when_the_pack_is_empty() -> None:
    b = Bench(charge=0.09, capacity_wh=20.0)  # about 18 s of hover
    b.set_param("COM_LOW_BAT_ACT", 0, mavlink.MAV_PARAM_TYPE_INT32)  # PX4's default: warn only
    b.airborne()
    modes: set[str] = set()
    for _ in range(3000):  # bounded: 300 s of vehicle time
        b.advance(0.1)
        modes.add(b.v.mode)
        if not b.v.armed:
            break
    texts = b.texts()
    assert any(t.startswith("Dangerously low battery") for t in texts)  # EMERGENCY: warned
    assert "RTL" not in modes  # action 0 never returns
    assert any(t.startswith("Battery depleted") for t in texts)
    assert b.v.battery.level == EMERGENCY and b.v.battery.state.remaining == 0.0
    assert not b.v.armed and b.v.truth().landed  # down, not hovering on an empty pack
    # at EMERGENCY, before empty, it still hovered (PX4 only warns with action 0)
    emergency = next(i for i, t in enumerate(texts) if t.startswith("Dangerously low"))
    depleted = next(i for i, t in enumerate(texts) if t.startswith("Battery depleted"))
    assert emergency < depleted


def test_an_empty_pack_ends_a_return_with_a_landing_where_it_is() -> None:
    b = Bench(charge=0.3, capacity_wh=5.0)  # about 12 s of flight
    b.set_param("COM_LOW_BAT_ACT", 1, mavlink.MAV_PARAM_TYPE_INT32)  # return, even at emergency
    b.set_param("BAT_CRIT_THR", 0.01)  # return late, so that the pack empties on the way home
    b.set_param("BAT_EMERGEN_THR", 0.005)
    b.airborne()
    assert b.command(192, -1, 1, 0, NAN, *_far()) == mavlink.MAV_RESULT_ACCEPTED
    before = ""
    for _ in range(30_000):  # bounded: 600 s of vehicle time
        before = b.v.mode
        b.advance(PHYSICS_DT)
        if b.v.battery.state.remaining == 0.0:
            break
    assert before == "RTL"  # returning when the pack ran out
    s = b.v.state
    assert b.v.mode == "LAND" and b.v.failsafe and math.hypot(s.north, s.east) > 20.0
    b.advance(30.0)
    assert b.v.truth().landed and not b.v.armed


def _far() -> tuple[float, float, float]:
    g = MissionFrame(HOME).to_geodetic(400.0, 0.0, -5.0)
    return g.latitude, g.longitude, g.altitude


# --------------------------------------------------------------------------- SYS_STATUS
def test_sys_status_reports_a_present_healthy_fence_not_a_breach() -> None:
    b = Bench()
    b.advance(2.0)
    (status, *_) = [m for m in b.out if m.get_type() == "SYS_STATUS"]
    assert status.onboard_control_sensors_present & GEOFENCE
    assert status.onboard_control_sensors_health & GEOFENCE
    assert not status.onboard_control_sensors_enabled & GEOFENCE  # no fence stored yet


@pytest.mark.slow  # pymavlink over real UDP
def test_pymavlink_reads_the_fence_bit_healthy_over_udp(rng: np.random.Generator) -> None:
    cfg = example_sim_config(n_vehicles=1, base_port=free_udp_base(1, rng))
    (port,) = [v.port for v in cfg.vehicles]

    async def main() -> mavlink.MAVLink_message:
        conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
        )
        try:
            async with FleetSimulator(cfg, clock=ScaledClock(1.0), rng=rng) as sim:
                await sim.wait_ready()
                async with asyncio.timeout(WAIT):
                    # pymavlink is polled without blocking the simulator's loop
                    while (msg := conn.recv_match(type="SYS_STATUS", blocking=False)) is None:  # noqa: ASYNC110
                        await asyncio.sleep(0.01)
                return msg
        finally:
            conn.close()

    status = asyncio.run(main())
    bits = mavutil.mavlink.MAV_SYS_STATUS_GEOFENCE  # what MAVProxy's fence module reads
    assert status.onboard_control_sensors_present & bits == bits
    assert status.onboard_control_sensors_health & bits == bits
