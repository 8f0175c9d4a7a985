"""The vehicle's own geofence: the fence list over the mission protocol, the geometry, PX4's breach handling."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest
from pymavlink import mavutil

from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.codec import MavlinkCodec, mavlink
from ecfleet.fleet.mavlink.frames import Geodetic, MissionFrame
from ecfleet.fleet.sim.fence_breach import BREACH_TEXT, HOME_OUTSIDE_TEXT
from ecfleet.fleet.sim.geofence import FenceGeometry, check_fence
from ecfleet.fleet.sim.messages import ParamTable
from ecfleet.fleet.sim.mission import MissionItem, MissionServer
from ecfleet.fleet.sim.physics import KinematicCommand
from ecfleet.fleet.sim.simulator import FleetSimulator
from ecfleet.missions.run.sim_setup import example_sim_config

from support.ports import free_udp_base
from support.vehicle_bench import GCS, HOME, VehicleBench

M = mavlink
FRAME = MissionFrame(HOME)
FENCE = M.MAV_MISSION_TYPE_FENCE
INC = M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
EXC = M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
CINC = M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
CEXC = M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
WAIT = 30.0  # real seconds, bound of each MAVSDK phase (never reached when things work)


def fence_item(
    seq: int, command: int, north: float, east: float, param1: float
) -> mavlink.MAVLink_message:
    """A fence MISSION_ITEM_INT at a point of the vehicle's local frame (metres from home)."""
    g = FRAME.to_geodetic(north, east, 0.0)
    x, y = round(g.latitude * 1e7), round(g.longitude * 1e7)
    frame = M.MAV_FRAME_GLOBAL_INT
    return M.MAVLink_mission_item_int_message(
        1, 1, seq, frame, command, 0, 1, param1, 0, 0, 0, x, y, 0.0, FENCE
    )


def polygon(
    command: int, corners: list[tuple[float, float]], first: int = 0
) -> list[mavlink.MAVLink_message]:
    return [fence_item(first + i, command, n, e, len(corners)) for i, (n, e) in enumerate(corners)]


def area_fence() -> list[mavlink.MAVLink_message]:
    """A 40 m square around home, a 4 m square hole at (10, 10), a 3 m circle hole at (-10, 0)."""
    square = [(-20.0, -20.0), (-20.0, 20.0), (20.0, 20.0), (20.0, -20.0)]
    hole = [(8.0, 8.0), (8.0, 12.0), (12.0, 12.0), (12.0, 8.0)]
    items = polygon(INC, square) + polygon(EXC, hole, 4)
    items.append(fence_item(8, CEXC, -10.0, 0.0, 3.0))
    items.append(fence_item(9, M.MAV_CMD_NAV_FENCE_RETURN_POINT, 0.0, 0.0, 0.0))
    return items


class Peer:
    """A ground station's codec in front of a sans-I/O mission server (or a whole vehicle)."""

    def __init__(self, handle) -> None:
        self.handle = handle
        self.gcs = MavlinkCodec(*GCS)
        self.rx = MavlinkCodec(1, 1)

    def send(self, msg: mavlink.MAVLink_message) -> list[mavlink.MAVLink_message]:
        (decoded,) = self.rx.feed(self.gcs.encode(msg))
        return self.handle(decoded)

    def upload(self, items: list[mavlink.MAVLink_message], kind: int = FENCE) -> int:
        (reply,) = self.send(M.MAVLink_mission_count_message(1, 1, len(items), kind))
        while reply.get_type() != "MISSION_ACK":
            assert reply.get_type() == "MISSION_REQUEST_INT" and reply.mission_type == kind
            (reply,) = self.send(items[reply.seq])
        assert reply.mission_type == kind
        return reply.type

    def download(self, kind: int = FENCE) -> list[mavlink.MAVLink_message]:
        (count,) = self.send(M.MAVLink_mission_request_list_message(1, 1, kind))
        assert count.mission_type == kind
        items = []
        for seq in range(count.count):
            (item,) = self.send(M.MAVLink_mission_request_int_message(1, 1, seq, kind))
            assert (item.get_type(), item.seq, item.mission_type) == ("MISSION_ITEM_INT", seq, kind)
            items.append(item)
        return items


def _fields(m: mavlink.MAVLink_message) -> tuple:
    return (m.frame, m.command, m.param1, m.x, m.y)


# --------------------------------------------------------------------------- the protocol
def test_the_mission_server_stores_downloads_and_clears_a_fence_beside_the_mission() -> None:
    server = MissionServer()
    peer = Peer(lambda msg: server.handle(msg, 0.0))
    items = area_fence()
    assert peer.upload(items) == M.MAV_MISSION_ACCEPTED
    assert len(server.fence) == len(items) and server.count == 0  # the mission is untouched
    assert [_fields(m) for m in peer.download()] == [_fields(m) for m in items]
    assert peer.download(M.MAV_MISSION_TYPE_MISSION) == []
    revision = server.fence_revision
    (ack,) = peer.send(M.MAVLink_mission_clear_all_message(1, 1, FENCE))
    assert (ack.type, ack.mission_type) == (M.MAV_MISSION_ACCEPTED, FENCE)
    assert server.fence == () and server.fence_revision == revision + 1
    assert peer.upload(items) == M.MAV_MISSION_ACCEPTED
    assert peer.upload([]) == M.MAV_MISSION_ACCEPTED  # count 0 clears too
    assert server.fence == ()


@pytest.mark.parametrize(
    ("items", "result"),
    [
        (polygon(INC, [(0, 0), (0, 10)]), M.MAV_MISSION_ERROR),  # PX4: too few vertices
        (polygon(INC, [(0, 0), (0, 10), (10, 10)])[:2], M.MAV_MISSION_ERROR),  # cut short
        (  # a vertex count that disagrees with its polygon's
            [*polygon(INC, [(0, 0), (0, 10), (10, 10)])[:2], fence_item(2, INC, 5, 5, 4)],
            M.MAV_MISSION_ERROR,
        ),
        (  # an exclusion vertex inside an inclusion polygon
            [*polygon(INC, [(0, 0), (0, 10), (10, 10)])[:2], fence_item(2, EXC, 5, 5, 3)],
            M.MAV_MISSION_ERROR,
        ),
        ([fence_item(0, CINC, 0, 0, 0.0)], M.MAV_MISSION_INVALID_PARAM1),  # no radius
        ([fence_item(0, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0.0)], M.MAV_MISSION_UNSUPPORTED),
    ],
    ids=["two-vertices", "cut-short", "count-mismatch", "command-mismatch", "radius", "waypoint"],
)
def test_an_invalid_fence_is_refused_and_the_stored_one_kept(
    items: list[mavlink.MAVLink_message], result: int
) -> None:
    server = MissionServer()
    peer = Peer(lambda msg: server.handle(msg, 0.0))
    good = area_fence()
    assert peer.upload(good) == M.MAV_MISSION_ACCEPTED
    assert peer.upload(items) == result
    assert [_fields(m) for m in peer.download()] == [_fields(m) for m in good]


def test_a_fence_item_in_a_local_frame_is_refused() -> None:
    server = MissionServer()
    peer = Peer(lambda msg: server.handle(msg, 0.0))
    items = polygon(INC, [(0, 0), (0, 10), (10, 10)])
    items[1].frame = M.MAV_FRAME_LOCAL_NED
    assert peer.upload(items) == M.MAV_MISSION_UNSUPPORTED_FRAME


# --------------------------------------------------------------------------- the geometry
def _geometry(messages: list[mavlink.MAVLink_message]) -> FenceGeometry:
    items = [MissionItem.from_message(m) for m in messages]
    assert check_fence(items) == M.MAV_MISSION_ACCEPTED

    def to_local(lat: float, lon: float) -> tuple[float, float]:
        n, e, _ = FRAME.from_geodetic(Geodetic(lat, lon, HOME.altitude))
        return n, e

    return FenceGeometry(items, to_local)


def test_the_containment_test_follows_inclusion_and_exclusion_areas() -> None:
    g = _geometry(area_fence())
    assert len(g.areas) == 3  # the return point is no area
    assert g.contains(0.0, 0.0) and g.contains(19.5, -19.5)
    assert not g.contains(20.5, 0.0) and not g.contains(0.0, -25.0)  # out of the square
    assert not g.contains(10.0, 10.0) and g.contains(10.0, 13.0)  # the square hole
    assert not g.contains(-10.0, 2.5) and g.contains(-10.0, 3.5)  # the circular hole
    circle = _geometry([fence_item(0, CINC, 5.0, 5.0, 10.0)])
    assert circle.contains(5.0, 14.5) and not circle.contains(5.0, 15.5)
    assert circle.contains(12.0, 12.0) and not circle.contains(13.0, 13.0)  # 9.9 m, 11.3 m
    assert _geometry([]).empty and _geometry([]).contains(1e4, 1e4)


def test_points_drawn_at_random_agree_with_the_distance_to_the_areas(
    rng: np.random.Generator,
) -> None:
    g = _geometry(area_fence())
    points = rng.uniform(-30.0, 30.0, size=(400, 2))
    for n, e in points:
        in_square = abs(n) < 20 and abs(e) < 20
        in_hole = 8 < n < 12 and 8 < e < 12
        in_circle = math.hypot(n + 10.0, e) < 3.0
        near_edge = (
            min(abs(abs(n) - 20), abs(abs(e) - 20)) < 0.05
            or abs(math.hypot(n + 10.0, e) - 3.0) < 0.05
        )
        if not near_edge:
            assert g.contains(n, e) == (in_square and not in_hole and not in_circle), (n, e)


# --------------------------------------------------------------------------- breach handling
class Bench(VehicleBench):
    """A vehicle with a fence, flown by an offboard-like position target, on a hand-driven clock."""

    def __init__(self) -> None:
        super().__init__(limit=120.0)
        self.peer = Peer(self.handle)

    def set_param(self, name: str, value: int) -> None:
        """PARAM_SET of an INT32 parameter as PX4's ground stations send it (bytewise)."""
        encoded = ParamTable.encode(value, M.MAV_PARAM_TYPE_INT32)
        self.peer.send(M.MAVLink_param_set_message(1, 1, name.encode(), encoded, 6))
        assert self.v.params[name] == value

    def take_off(self) -> None:
        assert self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert self.command(M.MAV_CMD_NAV_TAKEOFF) == M.MAV_RESULT_ACCEPTED
        self.fly_until(lambda: self.v.mode == "HOLD" and self.v.truth().up > 2.0)

    def fly_to(self, north: float, east: float) -> None:
        """Fly OFFBOARD towards a local point (the ground station's setpoints, in effect)."""
        self.v.offboard = KinematicCommand("position", north, east, -2.5)
        self.v.last_setpoint = math.inf  # never stale: the bench is its own ground station
        self.v.enter_mode("OFFBOARD")

    def texts(self) -> list[str]:
        return [m.text for m in self.heard if m.get_type() == "STATUSTEXT"]

    def sys_status(self) -> mavlink.MAVLink_message:
        return self.v.message(M.MAVLINK_MSG_ID_SYS_STATUS)


GEOFENCE = M.MAV_SYS_STATUS_GEOFENCE


@pytest.mark.parametrize(
    ("action", "mode"), [(2, "HOLD"), (3, "RTL"), (5, "LAND"), (1, "OFFBOARD")]
)
def test_a_vehicle_flown_out_of_its_fence_reports_counts_and_acts(action: int, mode: str) -> None:
    b = Bench()
    assert b.v.params["GF_ACTION"] == 2  # PX4's default: hold mode
    b.set_param("GF_ACTION", action)
    assert not b.sys_status().onboard_control_sensors_enabled & GEOFENCE
    assert b.peer.upload(area_fence()) == M.MAV_MISSION_ACCEPTED
    status = b.sys_status()
    assert status.onboard_control_sensors_enabled & GEOFENCE
    assert status.onboard_control_sensors_health & GEOFENCE
    b.take_off()
    b.fly_to(0.0, 15.0)  # inside: nothing happens
    b.fly_until(lambda: b.v.state.east > 14.0)
    assert b.v.geofence.breaches == 0 and BREACH_TEXT not in b.texts()
    b.fly_to(0.0, 40.0)  # out across the east edge at 20 m
    b.fly_until(lambda: b.v.geofence.breaches > 0)
    assert b.v.geofence.breaches == 1 and b.v.geofence.breached
    assert b.texts().count(BREACH_TEXT) == 1
    assert not b.sys_status().onboard_control_sensors_health & GEOFENCE
    assert b.v.mode == mode and b.v.failsafe == (action != 1)
    assert 20.0 <= b.v.state.east < 21.0  # caught at the edge
    b.advance(2.0)
    assert b.v.geofence.breaches == 1  # one breach, counted once while outside
    if action == 3:  # back home: inside again, healthy again
        b.fly_until(lambda: not b.v.geofence.breached)
        assert b.sys_status().onboard_control_sensors_health & GEOFENCE


@pytest.mark.parametrize("action", [2, 3])
def test_a_vehicle_landing_across_its_fence_keeps_landing(action: int) -> None:
    """Hold and return are less severe than land (PX4's ordering): the breach does not stop a landing."""
    b = Bench()
    b.set_param("GF_ACTION", action)
    assert b.peer.upload(area_fence()) == M.MAV_MISSION_ACCEPTED
    b.take_off()
    b.fly_to(0.0, 60.0)  # toward the east edge at 20 m, fast
    b.fly_until(lambda: b.v.state.east > 17.0)
    assert b.v.geofence.breaches == 0 and math.hypot(b.v.state.v_north, b.v.state.v_east) > 2.0
    assert b.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED  # brakes across the edge
    b.fly_until(lambda: b.v.geofence.breaches > 0)
    assert b.v.mode == "LAND" and BREACH_TEXT in b.texts()
    b.fly_until(lambda: not b.v.armed)
    assert b.v.state.on_ground and b.v.geofence.breaches == 1


def test_a_vehicle_flown_into_an_exclusion_polygon_breaches_and_holds() -> None:
    """A no-fly zone inside the area: PX4's default action (hold) where the vehicle crosses in."""
    b = Bench()
    assert b.peer.upload(area_fence()) == M.MAV_MISSION_ACCEPTED
    b.take_off()
    b.fly_to(5.0, 10.0)  # beside the square hole (8..12, 8..12): nothing happens
    b.fly_until(lambda: b.v.state.north > 4.5)
    assert b.v.geofence.breaches == 0 and BREACH_TEXT not in b.texts()
    b.fly_to(10.0, 10.0)  # north into the hole, its south edge at 8 m
    b.fly_until(lambda: b.v.geofence.breaches > 0)
    assert b.v.geofence.breaches == 1 and b.v.geofence.breached
    assert b.texts().count(BREACH_TEXT) == 1
    assert not b.sys_status().onboard_control_sensors_health & GEOFENCE
    assert b.v.mode == "HOLD" and b.v.failsafe
    assert 8.0 <= b.v.state.north < 9.0  # caught at the hole's edge
    b.advance(2.0)
    assert b.v.geofence.breaches == 1


def test_terminate_disarms_and_none_only_counts() -> None:
    b = Bench()
    b.set_param("GF_ACTION", 4)
    assert b.peer.upload(area_fence()) == M.MAV_MISSION_ACCEPTED
    b.take_off()
    b.fly_to(10.0, 10.0)  # into the square hole
    b.fly_until(lambda: b.v.geofence.breaches > 0)
    assert not b.v.armed and BREACH_TEXT in b.texts()
    quiet = Bench()
    quiet.set_param("GF_ACTION", 0)
    assert quiet.peer.upload(area_fence()) == M.MAV_MISSION_ACCEPTED
    quiet.take_off()
    quiet.fly_to(0.0, 40.0)
    quiet.fly_until(lambda: quiet.v.geofence.breaches > 0)
    assert quiet.v.mode == "OFFBOARD" and BREACH_TEXT not in quiet.texts()


def test_the_fence_survives_mode_changes_and_missions() -> None:
    b = Bench()
    assert b.peer.upload(area_fence()) == M.MAV_MISSION_ACCEPTED
    b.take_off()
    for mode in ("OFFBOARD", "HOLD", "RTL"):
        b.v.enter_mode(mode)
        b.advance(0.2)
    assert b.peer.upload([], M.MAV_MISSION_TYPE_MISSION) == M.MAV_MISSION_ACCEPTED
    assert len(b.v.mission.fence) == len(area_fence())
    b.fly_to(0.0, 40.0)
    b.fly_until(lambda: b.v.geofence.breaches > 0)
    assert b.v.mode == "HOLD"


def test_an_area_without_home_is_discarded_as_px4_does() -> None:
    b = Bench()
    away = polygon(INC, [(100.0, 100.0), (100.0, 110.0), (110.0, 110.0)])
    hole = [fence_item(3, CEXC, 0.0, 30.0, 3.0)]  # home is outside it: kept
    assert b.peer.upload(away + hole) == M.MAV_MISSION_ACCEPTED  # stored as uploaded
    assert len(b.v.mission.fence) == 4
    b.take_off()
    assert HOME_OUTSIDE_TEXT in b.texts() and b.v.geofence.breaches == 0
    assert b.v.geofence.geometry is not None and len(b.v.geofence.geometry.areas) == 1
    b.fly_to(0.0, 30.0)  # into the circle: still a breach
    b.fly_until(lambda: b.v.geofence.breaches > 0)
    assert b.v.mode == "HOLD"


def test_on_the_ground_an_outside_vehicle_is_no_breach() -> None:
    b = Bench()
    far = polygon(INC, [(100.0, 100.0), (100.0, 110.0), (110.0, 110.0)])
    assert b.peer.upload(far) == M.MAV_MISSION_ACCEPTED
    b.advance(1.0)
    assert b.v.geofence.breaches == 0 and b.sys_status().onboard_control_sensors_health & GEOFENCE


# --------------------------------------------------------------------------- MAVSDK
@pytest.mark.slow  # MAVSDK's own server process, over real UDP
def test_mavsdk_geofence_plugin_uploads_a_fence_the_vehicle_keeps(
    rng: np.random.Generator,
) -> None:
    pytest.importorskip("mavsdk")
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.geofence import (
        Circle,
        FenceType,
        GeofenceAsync,
        GeofenceData,
        Point,
        Polygon,
    )

    cfg = example_sim_config(n_vehicles=1, base_port=free_udp_base(1, rng))
    (port,) = [v.port for v in cfg.vehicles]
    home = None
    corners = [(-20.0, -20.0), (-20.0, 20.0), (20.0, 20.0), (20.0, -20.0)]
    hole = [(-15.0, -15.0), (-15.0, -8.0), (-8.0, -8.0)]  # a triangular no-fly zone
    kept: list[FenceGeometry] = []  # the fence the vehicle stored

    def local(latitude: float, longitude: float) -> tuple[float, float]:
        assert home is not None
        n, e, _ = MissionFrame(home).from_geodetic(Geodetic(latitude, longitude, home.altitude))
        return n, e

    def point(frame: MissionFrame, north: float, east: float) -> Point:
        g = frame.to_geodetic(north, east, 0.0)
        return Point(g.latitude, g.longitude)

    async def receive(conn, kind: str) -> mavlink.MAVLink_message:
        async with asyncio.timeout(WAIT):
            # pymavlink is polled without blocking the simulator's loop
            while (msg := conn.recv_match(type=kind, blocking=False)) is None:  # noqa: ASYNC110
                await asyncio.sleep(0.01)
        return msg

    async def download() -> list[mavlink.MAVLink_message]:
        """MISSION_REQUEST_LIST mission_type=1, then every item, with pymavlink."""
        conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
        )
        try:
            await receive(conn, "HEARTBEAT")
            conn.mav.mission_request_list_send(1, 1, FENCE)
            count = await receive(conn, "MISSION_COUNT")
            items = []
            for seq in range(count.count):
                conn.mav.mission_request_int_send(1, 1, seq, FENCE)
                items.append(await receive(conn, "MISSION_ITEM_INT"))
            conn.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED, FENCE)
            return items
        finally:
            conn.close()

    async def main() -> list[mavlink.MAVLink_message]:
        nonlocal home
        async with FleetSimulator(cfg, clock=ScaledClock(1.0), rng=rng) as sim:
            await sim.wait_ready()
            home = sim.vehicle(1).build.home
            frame = MissionFrame(home)
            gcs = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
            async with gcs:
                await gcs.add_any_connection(f"udpin://127.0.0.1:{port}")
                system = await gcs.first_autopilot(timeout_s=WAIT)
                assert system is not None
                inclusion = Polygon([point(frame, n, e) for n, e in corners], FenceType.INCLUSION)
                no_fly = Polygon([point(frame, n, e) for n, e in hole], FenceType.EXCLUSION)
                exclusion = Circle(point(frame, 5.0, 5.0), 4.0, FenceType.EXCLUSION)
                async with asyncio.timeout(WAIT):
                    data = GeofenceData([inclusion, no_fly], [exclusion])
                    await GeofenceAsync(system).upload_geofence(data)
            await sim.wait_until(lambda: len(sim.vehicle(1).mission.fence) == 8)
            kept.append(FenceGeometry(sim.vehicle(1).mission.fence, local))
            return await download()

    items = asyncio.run(main())
    assert home is not None
    frame = MissionFrame(home)
    assert [(m.seq, m.mission_type) for m in items] == [(i, FENCE) for i in range(8)]
    assert [m.command for m in items] == [INC] * 4 + [EXC] * 3 + [CEXC]
    assert [m.param1 for m in items] == [4.0] * 4 + [3.0] * 3 + [4.0]  # counts; radius, m
    wanted = [*corners, *hole, (5.0, 5.0)]
    # The vehicle keeps all three areas: inside the square, out of the triangle and the circle.
    (geometry,) = kept
    assert [a.inclusion for a in geometry.areas] == [True, False, False]
    probes = [(0.0, 10.0), (-13.0, -10.0), (5.0, 5.0), (25.0, 0.0)]
    assert [geometry.contains(n, e) for n, e in probes] == [True, False, False, False]
    for m, (n, e) in zip(items, wanted, strict=True):
        assert m.frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT)
        got = frame.from_geodetic(Geodetic(m.x * 1e-7, m.y * 1e-7, home.altitude))
        assert math.dist(got[:2], (n, e)) < 0.05  # the 1e-7 degree encoding, ~1 cm
