"""The simulator's mission protocol and mission mode: the sans-I/O vehicle against GCS frames, MAVSDK over UDP."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavwp

from ecfleet.fleet.mavlink import px4
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.codec import mavlink
from ecfleet.fleet.mavlink.frames import MissionFrame
from ecfleet.fleet.sim.mission import RETRY_INTERVAL, TRANSFER_TIMEOUT
from ecfleet.fleet.sim.physics import Limits
from ecfleet.fleet.sim.simulator import FleetSimulator
from ecfleet.missions.run.sim_setup import example_sim_config

from support.ports import free_udp_base
from support.vehicle_bench import GCS, HOME, VehicleBench

M = mavlink
NAN = math.nan
REL = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
WAIT = 30.0  # real seconds, bound of each MAVSDK phase (never reached when things work)


class Bench(VehicleBench):
    """The shared vehicle bench, with a ground station's side of the mission protocol."""

    def upload(self, items: list[mavlink.MAVLink_message], mission_type: int = 0) -> int:
        """Upload the way a ground station does, answering each request; the MISSION_ACK result."""
        reply = self.send(M.MAVLink_mission_count_message(1, 1, len(items), mission_type))
        while True:
            (msg,) = reply
            if msg.get_type() == "MISSION_ACK":
                return msg.type
            assert msg.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST")
            assert (msg.target_system, msg.target_component) == GCS
            reply = self.send(items[msg.seq])

    def download(self) -> list[mavlink.MAVLink_message]:
        (count,) = self.send(M.MAVLink_mission_request_list_message(1, 1, 0))
        items = []
        for seq in range(count.count):
            (item,) = self.send(M.MAVLink_mission_request_int_message(1, 1, seq, 0))
            items.append(item)
        self.send(M.MAVLink_mission_ack_message(1, 1, M.MAV_MISSION_ACCEPTED, 0))
        return items


def item(
    seq: int,
    command: int,
    north: float = 0.0,
    east: float = 0.0,
    alt: float = 0.0,
    *params: float,
    frame: int = REL,
) -> mavlink.MAVLink_message:
    """A MISSION_ITEM_INT at a point of the vehicle's local frame (metres from home)."""
    p = [*params, *([0.0] * (4 - len(params)))]
    if command > M.MAV_CMD_NAV_LAST:
        frame, x, y = M.MAV_FRAME_MISSION, 0, 0
    else:
        g = MissionFrame(HOME).to_geodetic(north, east, 0.0)
        x, y = round(g.latitude * 1e7), round(g.longitude * 1e7)
    if frame == M.MAV_FRAME_GLOBAL_INT:
        alt += HOME.altitude
    return M.MAVLink_mission_item_int_message(1, 1, seq, frame, command, 0, 1, *p, x, y, alt, 0)


def square() -> list[mavlink.MAVLink_message]:
    """Takeoff, speed 4 m/s, two waypoints (one in AMSL), a 2 s hold, land at the last point."""
    return [
        item(0, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 6.0),
        item(1, M.MAV_CMD_DO_CHANGE_SPEED, 0, 0, 0, 1, 4.0, -1),
        item(2, M.MAV_CMD_NAV_WAYPOINT, 30, 0, 6.0, 0, 1.0),
        item(3, M.MAV_CMD_NAV_WAYPOINT, 30, 20, 8.0, 2.0, 1.0, frame=M.MAV_FRAME_GLOBAL_INT),
        item(4, M.MAV_CMD_NAV_LAND, 30, 20),
    ]


def _fields(m: mavlink.MAVLink_message) -> tuple:
    return (m.frame, m.command, m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z)


def test_upload_is_driven_by_the_vehicle_and_downloads_back_the_same_items() -> None:
    b = Bench()
    items = square()
    assert b.upload(items) == M.MAV_MISSION_ACCEPTED
    back = b.download()
    assert [_fields(m) for m in back] == [_fields(m) for m in items]
    assert [m.current for m in back] == [1, 0, 0, 0, 0]
    # The legacy request gets a float MISSION_ITEM in degrees.
    (legacy,) = b.send(M.MAVLink_mission_request_message(1, 1, 2, 0))
    assert legacy.get_type() == "MISSION_ITEM"
    assert legacy.x == pytest.approx(items[2].x * 1e-7, abs=1e-9)
    (bad,) = b.send(M.MAVLink_mission_request_int_message(1, 1, 5, 0))
    assert bad.type == M.MAV_MISSION_INVALID_SEQUENCE
    # The last item again (our ACK was lost): acknowledged again, nothing changes.
    (again,) = b.send(items[4])
    assert again.type == M.MAV_MISSION_ACCEPTED and b.v.mission.count == 5


def test_out_of_sequence_item_ends_the_upload_and_keeps_the_old_mission() -> None:
    b = Bench()
    old = square()
    assert b.upload(old) == M.MAV_MISSION_ACCEPTED
    new = [item(i, M.MAV_CMD_NAV_WAYPOINT, 5.0 * i, 0, 5.0) for i in range(3)]
    (req,) = b.send(M.MAVLink_mission_count_message(1, 1, 3, 0))
    assert req.seq == 0
    (req,) = b.send(new[0])
    assert req.seq == 1
    (ack,) = b.send(new[2])
    assert ack.get_type() == "MISSION_ACK" and ack.type == M.MAV_MISSION_INVALID_SEQUENCE
    assert b.v.mission.count == 5
    (ack,) = b.send(new[1])  # the transfer is over: a stray item is an error
    assert ack.type == M.MAV_MISSION_ERROR


def test_a_dropped_item_is_requested_again_and_a_silent_upload_times_out() -> None:
    b = Bench()
    items = square()
    (req,) = b.send(M.MAVLink_mission_count_message(1, 1, len(items), 0))
    (req,) = b.send(items[0])
    assert req.seq == 1
    # items[1] is lost on the way: the vehicle asks again for seq 1 only.
    out = b.advance(RETRY_INTERVAL + 0.2)
    again = [m for m in out if m.get_type() == "MISSION_REQUEST_INT"]
    assert again and {m.seq for m in again} == {1}
    assert b.send(items[0]) == []  # a late repeat of an item already stored is ignored
    for m in items[1:-1]:
        (req,) = b.send(m)
    (ack,) = b.send(items[-1])
    assert ack.type == M.MAV_MISSION_ACCEPTED and b.v.mission.count == len(items)
    # An upload whose sender goes quiet is abandoned with a notice; the stored mission stays.
    b.send(M.MAVLink_mission_count_message(1, 1, 3, 0))
    out = b.advance(TRANSFER_TIMEOUT + 1.0)
    assert any(m.get_type() == "STATUSTEXT" and "timed out" in str(m.text) for m in out)
    later = b.advance(2.0 * RETRY_INTERVAL)
    assert not [m for m in later if m.get_type() == "MISSION_REQUEST_INT"]
    assert b.v.mission.count == len(items)


def test_clear_count_zero_set_current_and_start_without_a_mission() -> None:
    b = Bench()
    assert b.command(M.MAV_CMD_MISSION_START, 0, 0) == M.MAV_RESULT_DENIED
    main, sub = px4.MODES["MISSION"]
    flags = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert b.command(M.MAV_CMD_DO_SET_MODE, flags, main, sub) == M.MAV_RESULT_DENIED
    assert b.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, 0) == M.MAV_RESULT_FAILED
    assert b.v.mode == "HOLD"
    assert b.upload(square()) == M.MAV_MISSION_ACCEPTED
    assert b.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, 3) == M.MAV_RESULT_ACCEPTED
    current = b.heard_of("MISSION_CURRENT")[-1]
    assert (current.seq, current.total) == (3, 5)
    assert current.mission_state == M.MISSION_STATE_NOT_STARTED
    assert b.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, 5) == M.MAV_RESULT_FAILED
    for first in (5.0, -2.0, NAN):  # the first item must be -1 (keep) or an item
        assert b.command(M.MAV_CMD_MISSION_START, first, 0) == M.MAV_RESULT_DENIED
    assert b.v.mode == "HOLD" and not b.v.armed
    b.send(M.MAVLink_mission_set_current_message(1, 1, 2))
    b.advance(0.1)
    assert b.heard_of("MISSION_CURRENT")[-1].seq == 2
    (ack,) = b.send(M.MAVLink_mission_clear_all_message(1, 1, 0))
    assert ack.type == M.MAV_MISSION_ACCEPTED and b.v.mission.count == 0
    assert b.upload(square()) == M.MAV_MISSION_ACCEPTED
    assert b.upload([]) == M.MAV_MISSION_ACCEPTED  # count 0 clears
    assert b.v.mission.count == 0
    b.advance(0.1)
    assert b.heard_of("MISSION_CURRENT")[-1].mission_state == M.MISSION_STATE_NO_MISSION


def test_rally_is_empty_and_not_advertised_the_fence_is_advertised() -> None:
    b = Bench()
    rally = M.MAV_MISSION_TYPE_RALLY
    (ack,) = b.send(M.MAVLink_mission_clear_all_message(1, 1, rally))
    assert (ack.type, ack.mission_type) == (M.MAV_MISSION_ACCEPTED, rally)
    (count,) = b.send(M.MAVLink_mission_request_list_message(1, 1, rally))
    assert (count.count, count.mission_type) == (0, rally)
    assert b.upload([], rally) == M.MAV_MISSION_ACCEPTED
    (ack,) = b.send(M.MAVLink_mission_count_message(1, 1, 4, rally))
    assert (ack.type, ack.mission_type) == (M.MAV_MISSION_UNSUPPORTED, rally)
    caps = b.v.message(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION).capabilities
    assert caps & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert caps & M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE  # stored: tests/test_sim_geofence.py
    assert not caps & M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY


def test_items_the_mission_mode_cannot_fly_are_refused_at_upload() -> None:
    b = Bench()
    terrain = item(0, M.MAV_CMD_NAV_WAYPOINT, 5, 0, 5.0, frame=M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)
    assert b.upload([terrain]) == M.MAV_MISSION_UNSUPPORTED_FRAME
    spline = item(0, M.MAV_CMD_NAV_SPLINE_WAYPOINT, 5, 0, 5.0)
    assert b.upload([spline]) == M.MAV_MISSION_UNSUPPORTED
    wp = item(0, M.MAV_CMD_NAV_WAYPOINT, 5, 0, 5.0)
    wp.x = 95 * 10**7
    assert b.upload([wp]) == M.MAV_MISSION_INVALID_PARAM5_X
    assert b.v.mission.count == 0


def _local(b: Bench) -> tuple[float, float, float]:
    s = b.v.state
    return s.north, s.east, -s.down


def test_mission_mode_flies_takeoff_speed_waypoints_hold_and_land() -> None:
    b = Bench()
    assert b.upload(square()) == M.MAV_MISSION_ACCEPTED
    assert b.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert b.command(M.MAV_CMD_MISSION_START, 0, 0) == M.MAV_RESULT_ACCEPTED
    assert b.v.mode == "MISSION"
    b.fly_until(lambda: b.v.mission.current == 2)  # takeoff done, speed applied
    assert _local(b)[2] == pytest.approx(6.0, abs=0.8)
    top = 0.0
    while not any(m.seq == 3 for m in b.heard_of("MISSION_ITEM_REACHED")):
        b.advance(0.1)
        top = max(top, math.hypot(b.v.state.v_north, b.v.state.v_east))
    assert top == pytest.approx(4.0, abs=0.05)  # DO_CHANGE_SPEED, not the 10 m/s limit
    reached = b.now
    b.fly_until(lambda: b.v.mission.current == 4)
    assert b.now - reached >= 2.0 - 0.1  # the 2 s hold before the landing item
    b.fly_until(lambda: not b.v.armed)
    n, e, up = _local(b)
    assert math.dist((n, e), (30, 20)) < 1.0 and up == 0.0
    assert [m.seq for m in b.heard_of("MISSION_ITEM_REACHED")] == [0, 2, 3, 4]
    states = [m.mission_state for m in b.heard_of("MISSION_CURRENT")]
    assert states[-1] == M.MISSION_STATE_COMPLETE and M.MISSION_STATE_ACTIVE in states
    assert b.v.limits.max_speed == Limits().max_speed  # restored once the mission ended


def test_mission_from_the_ground_climbs_first_then_holds_after_the_last_waypoint() -> None:
    b = Bench()
    b.v.params.set("NAV_ACC_RAD", 2.0, M.MAV_PARAM_TYPE_REAL32)
    wps = [
        item(0, M.MAV_CMD_NAV_WAYPOINT, 15, 0, 4.0),
        item(1, M.MAV_CMD_NAV_WAYPOINT, 15, 15, 4.0),
    ]
    assert b.upload(wps) == M.MAV_MISSION_ACCEPTED
    main, sub = px4.MODES["MISSION"]
    flags = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert b.command(M.MAV_CMD_DO_SET_MODE, flags, main, sub) == M.MAV_RESULT_ACCEPTED
    b.advance(1.0)
    assert b.v.state.on_ground  # disarmed: waits in mission mode
    b.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    b.fly_until(lambda: _local(b)[2] > 3.0)
    assert math.hypot(*_local(b)[:2]) < 0.1  # vertical climb before the first leg
    b.fly_until(lambda: b.v.mode == "HOLD")
    assert [m.seq for m in b.heard_of("MISSION_ITEM_REACHED")] == [0, 1]
    assert math.dist(_local(b)[:2], (15, 15)) < 2.5 and b.v.armed
    b.advance(3.0)
    assert math.dist(_local(b)[:2], (15, 15)) < 2.5  # holds there
    assert b.heard_of("MISSION_CURRENT")[-1].mission_state == M.MISSION_STATE_COMPLETE


def test_mavproxy_style_wp_file_loads_flies_and_saves(tmp_path: Path) -> None:
    """pymavlink's mavwp loader (what MAVProxy's ``wp load`` uses): float MISSION_ITEMs."""
    g = MissionFrame(HOME).to_geodetic(12.0, -8.0, 0.0)
    plan = tmp_path / "plan.txt"
    plan.write_text(
        "QGC WPL 110\n"
        "0\t1\t3\t22\t0\t0\t0\t0\t0\t0\t5\t1\n"
        f"1\t0\t3\t16\t0\t1\t0\t0\t{g.latitude:.8f}\t{g.longitude:.8f}\t5\t1\n"
        "2\t0\t3\t20\t0\t0\t0\t0\t0\t0\t0\t1\n"
    )
    loader = mavwp.MAVWPLoader(target_system=1, target_component=1)
    assert loader.load(str(plan)) == 3
    b = Bench()
    b.v.params.set("RTL_RETURN_ALT", 5.0, M.MAV_PARAM_TYPE_REAL32)
    assert b.upload([loader.wp(i) for i in range(loader.count())]) == M.MAV_MISSION_ACCEPTED
    requests = [
        m.get_type() for m in b.heard_of("MISSION_REQUEST_INT") + b.heard_of("MISSION_REQUEST")
    ]
    assert requests.count("MISSION_REQUEST") == 2  # answered in kind once legacy items arrive
    b.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert b.command(M.MAV_CMD_MISSION_START, 0, 0) == M.MAV_RESULT_ACCEPTED
    b.fly_until(lambda: b.v.mode == "RTL")
    b.fly_until(lambda: not b.v.armed)
    assert math.hypot(*_local(b)[:2]) < 0.5 and b.v.state.on_ground
    saved = mavwp.MAVWPLoader()
    for seq in range(b.v.mission.count):
        (m,) = b.send(M.MAVLink_mission_request_message(1, 1, seq, 0))
        saved.add(m)
    saved.save(str(tmp_path / "back.txt"))
    back = mavwp.MAVWPLoader()
    assert back.load(str(tmp_path / "back.txt")) == 3
    for i in range(3):
        want, got = _fields(loader.wp(i)), _fields(back.wp(i))
        # MISSION_ITEM carries float32 degrees: 4e-6 deg (0.4 m) is its resolution at 45 deg.
        assert want[:6] == got[:6] and got[6:] == pytest.approx(want[6:], abs=4e-6)


async def _first(stream, predicate, timeout: float = WAIT):
    """First value of a MAVSDK stream satisfying ``predicate``."""
    async with asyncio.timeout(timeout):
        async for value in stream:
            if predicate(value):
                return value
    raise AssertionError("stream ended")


@pytest.mark.slow  # MAVSDK over real UDP
def test_mavsdk_uploads_downloads_and_flies_a_mission_then_returns_to_launch(
    rng: np.random.Generator,
) -> None:
    pytest.importorskip("mavsdk")
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission import MissionAsync, MissionItem, MissionPlan
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    port = free_udp_base(1, rng)
    cfg = example_sim_config(n_vehicles=1, base_port=port)
    legs = [(6.0, 0.0), (6.0, 6.0), (0.0, 6.0)]  # local metres from home

    async def main() -> None:
        # Speedup 2: MAVSDK's timers run on real time, the flight takes half of it.
        async with (
            FleetSimulator(cfg, clock=ScaledClock(2.0), rng=rng) as sim,
            Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as gcs,
        ):
            await sim.wait_ready()
            home = sim.home(1)
            frame = MissionFrame(home)
            await gcs.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await gcs.first_autopilot(timeout_s=WAIT)
            mission, telemetry = MissionAsync(system), TelemetryAsync(system)
            await ParamAsync(system).set_param_float("RTL_RETURN_ALT", 5.0)
            points = [frame.to_geodetic(n, e, 0.0) for n, e in legs]
            items = [
                MissionItem(
                    latitude_deg=g.latitude,
                    longitude_deg=g.longitude,
                    relative_altitude_m=5.0,
                    speed_m_s=6.0,
                    is_fly_through=False,
                    acceptance_radius_m=1.0,
                )
                for g in points
            ]
            await mission.set_return_to_launch_after_mission(True)
            await mission.upload_mission(MissionPlan(mission_items=items))
            back = (await mission.download_mission()).mission_items
            assert len(back) == 3
            for got, want in zip(back, points, strict=True):
                assert got.latitude_deg == pytest.approx(want.latitude, abs=2e-7)
                assert got.longitude_deg == pytest.approx(want.longitude, abs=2e-7)
                assert got.relative_altitude_m == pytest.approx(5.0)
            assert await mission.get_return_to_launch_after_mission()
            await _first(telemetry.subscribe_health_all_ok(), bool)
            await ActionAsync(system).arm()
            await mission.start_mission()
            progress = await _first(
                mission.subscribe_mission_progress(), lambda p: p.current == p.total
            )
            assert progress.total == 3 and await mission.is_mission_finished()
            await _first(telemetry.subscribe_armed(), lambda armed: not armed)
            assert not await _first(telemetry.subscribe_in_air(), lambda air: True)
            t = sim.truth(1)
            spawn = cfg.vehicles[0]
            assert t.landed and not t.armed and sim.errors == 0
            assert math.dist((t.north, t.east), (spawn.start_north, spawn.start_east)) < 0.5

    asyncio.run(main())


def test_relative_altitudes_are_above_the_home_set_by_do_set_home() -> None:
    b = Bench()
    b.v.params.set("NAV_ACC_RAD", 1.0, M.MAV_PARAM_TYPE_REAL32)
    raised = HOME.altitude + 3.0
    assert (
        b.command(M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, HOME.latitude, HOME.longitude, raised)
        == M.MAV_RESULT_ACCEPTED
    )
    assert b.upload([item(0, M.MAV_CMD_NAV_WAYPOINT, 10, 0, 5.0)]) == M.MAV_MISSION_ACCEPTED
    assert b.command(M.MAV_CMD_MISSION_START, 0, 0) == M.MAV_RESULT_ACCEPTED
    assert b.v.armed and b.v.mode == "MISSION"  # PX4 arms on MISSION_START
    b.fly_until(lambda: b.v.mode == "HOLD")
    assert _local(b)[2] == pytest.approx(8.0, abs=0.8)  # 5 m above the raised home
