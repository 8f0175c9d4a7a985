"""The simulator's PX4 parameter set: what QGroundControl's setup pages read, over MAVSDK and pymavlink."""

from __future__ import annotations

import asyncio
import math
import os
import subprocess
import sys
import time

import pytest
from pymavlink import mavutil

from ecfleet.fleet.mavlink.codec import MavlinkCodec, mavlink
from ecfleet.fleet.mavlink.frames import Geodetic, MissionFrame
from ecfleet.fleet.sim.battery import DEFAULT_BATTERY, battery_params
from ecfleet.fleet.sim.messages import ParamTable, default_params
from ecfleet.fleet.sim.physics import Limits
from ecfleet.fleet.sim.px4_params import AIRFRAME, px4_setup_params
from ecfleet.fleet.sim.vehicle import PHYSICS_DT, Vehicle

from support.ports import free_udp_port

WAIT = 30.0  # real seconds, bound of each wait (never reached when things work)
NAN = math.nan
HOME = Geodetic(45.4064, 11.8768, 30.0)
INT, REAL = mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_REAL32
# What QGroundControl's PX4 Airframe, Sensors, Radio, Flight Modes, Power and Safety pages read.
SETUP_PAGES = {
    "SYS_AUTOSTART": INT,
    "SYS_AUTOCONFIG": INT,
    "CAL_ACC0_ID": INT,
    "CAL_GYRO0_ID": INT,
    "CAL_MAG0_ID": INT,
    "CAL_BARO0_ID": INT,
    "RC_MAP_ROLL": INT,
    "RC_MAP_PITCH": INT,
    "RC_MAP_YAW": INT,
    "RC_MAP_THROTTLE": INT,
    "RC_MAP_FLTMODE": INT,
    "COM_RC_IN_MODE": INT,
    "MPC_XY_CRUISE": REAL,
    "MPC_XY_VEL_MAX": REAL,
    "MPC_Z_VEL_MAX_UP": REAL,
    "MIS_TAKEOFF_ALT": REAL,
    "RTL_RETURN_ALT": REAL,
    "NAV_DLL_ACT": INT,
    "COM_DL_LOSS_T": INT,
    "GF_ACTION": INT,
    "GF_MAX_HOR_DIST": REAL,
    "GF_MAX_VER_DIST": REAL,
    "BAT1_N_CELLS": INT,
    "BAT1_CAPACITY": REAL,
    "SENS_BOARD_ROT": INT,
    "MAV_TYPE": INT,
    "SYS_HITL": INT,
    "CBRK_SUPPLY_CHK": INT,
    "CBRK_USB_CHK": INT,
    "CBRK_IO_SAFETY": INT,
    "SDLOG_MODE": INT,
    "COM_ARM_WO_GPS": INT,
    **{f"COM_FLTMODE{i}": INT for i in range(1, 7)},
}


def _table(limits: Limits | None = None) -> dict[str, tuple[float, int]]:
    limits = limits or Limits()
    return px4_setup_params(limits) | default_params(1, limits) | battery_params(DEFAULT_BATTERY)


class Bench:
    """A sans-I/O vehicle, a GCS codec (255/190) and a sim clock advanced by hand."""

    def __init__(self) -> None:
        self.now = 100.0
        self.v = Vehicle(1, (0.0, 0.0), HOME, Limits(), self.now)
        self.gcs = MavlinkCodec(255, 190)
        self.rx = MavlinkCodec(1, 1)
        self.back = MavlinkCodec(255, 190)

    def send(self, msg: mavlink.MAVLink_message) -> list[mavlink.MAVLink_message]:
        """Deliver ``msg`` to the vehicle; its replies, decoded by the ground station's codec."""
        (decoded,) = self.rx.feed(self.gcs.encode(msg))
        tx = MavlinkCodec(1, 1)
        return [
            r for m, _ in self.v.handle(decoded, self.now) for r in self.back.feed(tx.encode(m))
        ]

    def command(self, cmd: int, *params: float) -> int:
        p = [*params, *([NAN] * (7 - len(params)))]
        replies = self.send(mavlink.MAVLink_command_long_message(1, 1, cmd, 0, *p))
        (ack,) = [m for m in replies if m.get_type() == "COMMAND_ACK"]
        return int(ack.result)

    def set_param(self, name: str, value: float) -> None:
        (echo,) = self.send(mavlink.MAVLink_param_set_message(1, 1, name.encode(), value, REAL))
        assert echo.param_id == name and echo.param_value == pytest.approx(value)

    def top_speed(self, seconds: float) -> float:
        """Fly ``seconds`` at 50 Hz; the fastest horizontal speed on the way, m/s."""
        top = 0.0
        for _ in range(int(round(seconds / PHYSICS_DT))):
            self.now += PHYSICS_DT
            self.v.tick(self.now)
            top = max(top, math.hypot(self.v.state.v_north, self.v.state.v_east))
        return top

    def airborne(self) -> None:
        assert self.command(400, 1) == mavlink.MAV_RESULT_ACCEPTED
        assert self.command(22, *[NAN] * 6, HOME.altitude + 5.0) == mavlink.MAV_RESULT_ACCEPTED
        self.top_speed(6.0)
        assert self.v.mode == "HOLD" and not self.v.state.on_ground

    def goto(self, north: float, east: float) -> int:
        """DO_REPOSITION to a point ``north``/``east`` of home at 5 m."""
        g = MissionFrame(HOME).to_geodetic(north, east, -5.0)
        return self.command(192, -1, 1, 0, NAN, g.latitude, g.longitude, g.altitude)


def test_the_table_holds_what_the_setup_pages_read_with_px4_types() -> None:
    table = _table()
    assert 150 <= len(table) <= 400
    for name, kind in SETUP_PAGES.items():
        assert table[name][1] == kind, name
    assert all(len(name) <= 16 for name in table)  # PARAM_VALUE.param_id is char[16]
    assert {kind for _, kind in table.values()} == {INT, REAL}
    assert table["SYS_AUTOSTART"][0] == AIRFRAME == 4001
    assert table["MAV_TYPE"][0] == mavlink.MAV_TYPE_QUADROTOR
    for sensor in ("ACC0", "GYRO0", "MAG0", "BARO0"):  # calibrated: a device id is stored
        assert table[f"CAL_{sensor}_ID"][0] > 0
    mapped = [table[f"RC_MAP_{axis}"][0] for axis in ("ROLL", "PITCH", "YAW", "THROTTLE")]
    assert sorted(mapped) == [1, 2, 3, 4]
    for value, kind in table.values():
        assert math.isfinite(value) and (kind == REAL or value == int(value))
    # the simulator's own parameters keep their values: the setup table repeats none of them
    sim_owned = default_params(1, Limits()) | battery_params(DEFAULT_BATTERY)
    assert not set(px4_setup_params(Limits())) & set(sim_owned)


def test_cruise_speed_follows_the_speed_limit_and_never_exceeds_it() -> None:
    for limits in (Limits(), Limits(max_speed=6.0)):
        table = _table(limits)
        assert table["MPC_XY_CRUISE"][0] == table["MPC_XY_VEL_MAX"][0] == limits.max_speed


def test_a_full_parameter_list_has_one_consistent_count_and_every_index() -> None:
    b = Bench()
    values = b.send(mavlink.MAVLink_param_request_list_message(1, 1))
    n = len(_table())
    assert len(values) == n
    assert {v.param_count for v in values} == {n}
    assert sorted(v.param_index for v in values) == list(range(n))
    assert len({v.param_id for v in values}) == n
    by_name = {v.param_id: v for v in values}
    autostart = by_name["SYS_AUTOSTART"]
    assert autostart.param_type == INT
    assert ParamTable.decode(autostart.param_value, INT) == AIRFRAME
    # a read by index names the same parameter as the list did
    (read,) = b.send(mavlink.MAVLink_param_request_read_message(1, 1, b"", autostart.param_index))
    assert read.param_id == "SYS_AUTOSTART" and read.param_index == autostart.param_index


def test_mpc_xy_cruise_is_the_speed_of_a_reposition_not_of_offboard() -> None:
    b = Bench()
    b.airborne()
    b.set_param("MPC_XY_CRUISE", 3.0)
    assert b.goto(60.0, 0.0) == mavlink.MAV_RESULT_ACCEPTED
    assert b.top_speed(8.0) == pytest.approx(3.0, abs=0.05)
    # DO_CHANGE_SPEED sets the cruise speed of the autonomous modes (PX4), up to MPC_XY_VEL_MAX
    assert b.command(178, 1, 6.0) == mavlink.MAV_RESULT_ACCEPTED
    assert b.top_speed(4.0) == pytest.approx(6.0, abs=0.05)
    assert b.command(178, 1, -2.0) == mavlink.MAV_RESULT_ACCEPTED  # back to MPC_XY_CRUISE
    assert b.goto(0.0, 0.0) == mavlink.MAV_RESULT_ACCEPTED
    b.top_speed(3.0)  # braking from 6 m/s and turning back
    assert b.top_speed(5.0) == pytest.approx(3.0, abs=0.05)
    # offboard flies up to MPC_XY_VEL_MAX whatever the cruise speed
    far = mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x0DF8, 80.0, 0.0, -5.0, 0, 0, 0, 0, 0, 0, 0, 0
    )
    b.send(far)
    assert b.command(176, 129, 6, 0) == mavlink.MAV_RESULT_ACCEPTED
    top = 0.0
    for i in range(int(round(6.0 / PHYSICS_DT))):
        if i % 5 == 0:
            b.send(far)
        top = max(top, b.top_speed(PHYSICS_DT))
    assert top > 5.0 and top <= b.v.params["MPC_XY_VEL_MAX"] + 1e-6


# --------------------------------------------------------------------------- ecfleet sim, real UDP
def _start_sim(port: int) -> subprocess.Popen[str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "ecfleet.missions.cli", "sim", "--vehicles", "1"]
        + ["--base-port", str(port), "--gcs-port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert proc.stdout is not None
    while not (line := proc.stdout.readline()).startswith("ready"):
        assert line, f"ecfleet sim exited early: {proc.communicate(timeout=WAIT)[1]}"
    return proc


def _stop(proc: subprocess.Popen[str]) -> None:
    proc.terminate()
    _, err = proc.communicate(timeout=WAIT)
    assert proc.returncode == 0, err


@pytest.mark.slow  # ecfleet sim as a process, real UDP
def test_pymavlink_downloads_every_parameter_from_ecfleet_sim() -> None:
    port = free_udp_port()
    conn = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
    )
    proc = _start_sim(port)
    try:
        assert conn.wait_heartbeat(timeout=WAIT) is not None
        conn.mav.param_request_list_send(1, 1)
        seen: dict[int, tuple[str, int]] = {}
        counts: set[int] = set()
        deadline = time.monotonic() + WAIT
        while time.monotonic() < deadline and (not counts or len(seen) < max(counts)):
            msg = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=1.0)
            if (
                msg is None
            ):  # a datagram lost on a loaded host: ask for what is missing, as QGC does
                for index in set(range(max(counts, default=0))) - set(seen):
                    conn.mav.param_request_read_send(1, 1, b"", index)
                continue
            counts.add(msg.param_count)
            seen[msg.param_index] = (msg.param_id, msg.param_type)
    finally:
        conn.close()
        _stop(proc)
    n = len(_table())
    assert counts == {n}
    assert sorted(seen) == list(range(n))
    names = dict(seen.values())
    assert len(names) == n and names["SYS_AUTOSTART"] == INT and names["MPC_XY_CRUISE"] == REAL


@pytest.mark.slow  # MAVSDK's server process against ecfleet sim over real UDP
def test_mavsdk_reads_the_setup_parameters_from_ecfleet_sim() -> None:
    pytest.importorskip("mavsdk")
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.param import ParamAsync

    port = free_udp_port()
    proc = _start_sim(port)

    async def main() -> None:
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as gcs:
            await gcs.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await gcs.first_autopilot(timeout_s=WAIT)
            assert system is not None
            params = ParamAsync(system)
            async with asyncio.timeout(WAIT):
                cruise = await params.get_param_float("MPC_XY_CRUISE")
                vel_max = await params.get_param_float("MPC_XY_VEL_MAX")
                assert 0 < cruise <= vel_max
                assert await params.get_param_int("SYS_AUTOSTART") == AIRFRAME
                assert await params.get_param_int("CAL_ACC0_ID") > 0

    try:
        asyncio.run(main())
    finally:
        _stop(proc)
