"""The ground station flies ArduCopter and PX4 vehicles: the autopilot from the heartbeat, one mission."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from ecfleet.fleet.gcs.autopilot import ARDUPILOT, PX4, autopilot_of, is_homing, is_position_control
from ecfleet.fleet.gcs.state import VehicleState
from ecfleet.fleet.mavlink import ardupilot, px4
from ecfleet.fleet.mavlink.codec import mavlink
from ecfleet.fleet.mavlink.frames import Geodetic, MissionFrame
from ecfleet.fleet.sim.simulator import FleetSimulator
from ecfleet.logs.reader import MissionLogReader
from ecfleet.missions.examples import example_path
from ecfleet.missions.files.config import load_mission
from ecfleet.missions.run.inmemory import fly_in_memory

from support.cli import run_cli
from support.harness import fly, short_mission

M = mavlink
ORIGIN = Geodetic(45.4064, 11.8768, 30.0)


def _heartbeat(autopilot: int, custom_mode: int) -> mavlink.MAVLink_message:
    msg = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, autopilot, 0x51, custom_mode, 3, 3)
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    return M.MAVLink(None).parse_buffer(msg.pack(mav))[0]


def test_the_autopilot_and_its_modes_come_from_the_heartbeat() -> None:
    state = VehicleState(1, MissionFrame(ORIGIN))
    state.feed(_heartbeat(M.MAV_AUTOPILOT_ARDUPILOTMEGA, ardupilot.MODES["GUIDED"]), 0.0)
    assert state.autopilot is ARDUPILOT and state.mode == "GUIDED"
    # The same number is another mode on another autopilot: 4 is PX4's AUTO main mode, sub 0.
    state.feed(_heartbeat(M.MAV_AUTOPILOT_PX4, px4.custom_mode_for("OFFBOARD")), 1.0)
    assert state.autopilot is PX4 and state.mode == "OFFBOARD"
    assert autopilot_of(M.MAV_AUTOPILOT_GENERIC) is PX4  # as before: PX4's encodings


def test_each_autopilot_encodes_its_commands() -> None:
    base = float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_SAFETY_ARMED)
    assert ARDUPILOT.set_mode_params("GUIDED", True) == [base, 4.0, 0.0]
    assert ARDUPILOT.set_mode_params("LOITER", False) == [1.0, 5.0, 0.0]
    assert PX4.set_mode_params("HOLD", True) == [base, 4.0, 3.0]
    assert ARDUPILOT.takeoff_params(30.0, 10.0) == [0.0] * 6 + [10.0]  # above home
    px4_takeoff = PX4.takeoff_params(30.0, 10.0)
    assert px4_takeoff[6] == 40.0 and all(math.isnan(p) for p in px4_takeoff[:6])  # AMSL
    assert (ARDUPILOT.offboard, ARDUPILOT.hold, ARDUPILOT.arm_mode) == (
        "GUIDED",
        "LOITER",
        "GUIDED",
    )
    assert not ARDUPILOT.prestream and PX4.prestream
    assert ARDUPILOT.interval_params(32, 1e5)[2] == 0.0  # ArduPilot: param3 must be 0
    asked = {msg_id for msg_id, interval in ARDUPILOT.stream_requests(10.0) if interval > 0}
    assert {M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_BATTERY_STATUS} <= asked
    assert all(is_position_control(m) for m in ("OFFBOARD", "GUIDED"))
    assert all(is_homing(m) for m in ("RTL", "LAND", "SMART_RTL")) and not is_homing("LOITER")


@pytest.mark.parametrize("end_action", ["land", "rtl"])
def test_a_mixed_fleet_flies_one_mission_in_memory_and_every_vehicle_lands(
    tmp_path: Path, seed: int, end_action: str
) -> None:
    flavours = ["px4", "ardupilot", "ardupilot", "px4"]
    overrides = short_mission()
    overrides["vehicles"] = {"count": 4, "autopilots": flavours}
    overrides["mission"] = {"end_action": end_action}
    spec = load_mission(example_path("paper.toml"), overrides)
    flight = fly(spec, tmp_path / "out", seed)
    summary = flight.summary
    assert flight.error is None, flight.error
    assert summary["completed"] and summary["iterations_total"] >= 1
    assert summary["vehicles_lost"] == [] and summary["vehicles_not_down"] == []
    for v, t in flight.truth.items():
        assert t.landed and not t.armed, (v, t)
    assert [flight.sim.vehicle(v).autopilot for v in (1, 2, 3, 4)] == flavours
    log = Path(summary["log_path"])
    with MissionLogReader(log) as reader:
        assert reader.autopilots() == dict(enumerate(flavours, start=1))
        modes = {
            v: {m.data["mode"] for m in reader.messages(f"/vehicle/{v}/telemetry")} for v in (1, 2)
        }
    assert "OFFBOARD" in modes[1] and "GUIDED" not in modes[1]
    assert "GUIDED" in modes[2] and "OFFBOARD" not in modes[2]
    assert ("LAND" if end_action == "land" else "RTL") in modes[2]
    rc, out, _ = run_cli("log", "info", str(log))
    assert rc == 0 and "vehicles   1 (px4), 2 (ardupilot), 3 (ardupilot), 4 (px4)" in out


def test_a_restarted_arducopter_is_asked_for_its_streams_again_and_rejoins(
    tmp_path: Path, seed: int
) -> None:
    """A rebooted ArduCopter streams only HEARTBEAT: the link asks again and sees the new boot."""
    restarted: dict[str, float] = {}
    overrides = {
        "vehicles": {"count": 3, "autopilots": ["px4", "ardupilot", "px4"]},
        "planner": {"name": "maxvar", "threshold": 0.9, "max_iterations": 80},
        "mission": {"altitude": 4.0, "altitude_step": 1.0},
    }
    spec = load_mission(example_path("paper.toml"), overrides)

    async def restart_vehicle_2(sim: FleetSimulator) -> None:
        while not (sim.vehicle(2).armed and sim.vehicle(2).guided is not None):  # type: ignore[attr-defined]
            await sim.clock.sleep(0.5)
        await sim.clock.sleep(3.0)
        sim.silence(2, True)  # the autopilot goes down for 2 s, then boots afresh
        await sim.clock.sleep(2.0)
        sim.restart(2)
        sim.silence(2, False)
        restarted["at"] = sim.clock.now()

    flight = fly_in_memory(spec, tmp_path, seed, scenario=restart_vehicle_2)
    assert "at" in restarted
    assert flight.error is None, flight.error
    assert flight.summary["completed"] and flight.summary["vehicles_not_down"] == []
    assert all(t.landed and not t.armed for t in flight.truth.values())
    assert "vehicle_rebooted" in flight.events and "vehicle_restarted" in flight.events
    assert "vehicle_rejoined" in flight.events or "vehicle_dropped" in flight.events
    if "vehicle_rejoined" in flight.events:
        assert flight.summary["vehicles_lost"] == []
