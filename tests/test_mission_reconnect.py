"""Whole missions through lossy links and a vehicle restart, in memory on virtual time."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ecfleet.fleet.mavlink.transport import Faults
from ecfleet.fleet.sim.simulator import FleetSimulator
from ecfleet.logs.reader import MissionLogReader
from ecfleet.missions.examples import example_path
from ecfleet.missions.files.config import MissionSpec, load_mission
from ecfleet.missions.run.inmemory import MemoryFlight, fly_in_memory


def mission(count: int, **planner: Any) -> MissionSpec:
    """The shipped example with ``count`` vehicles, flown low; a high threshold ends it early."""
    table = {"name": "maxvar", "threshold": 0.9, "max_iterations": 80} | planner
    overrides = {
        "vehicles": {"count": count},
        "planner": table,
        "mission": {"altitude": 4.0, "altitude_step": 1.0},
    }
    return load_mission(example_path("paper.toml"), overrides)


def all_down(flight: MemoryFlight) -> bool:
    s = flight.summary
    return (
        s["vehicles_not_down"] == []
        and all(st["state"] == "landed" for st in s["vehicles"].values())
        and all(t.landed and not t.armed for t in flight.truth.values())
    )


@pytest.mark.slow  # a whole mission through heavy loss
def test_a_mission_through_20_percent_loss_each_way_completes(tmp_path: Path, seed: int) -> None:
    # The default planner: replanned every plan_period while the vehicles fly the streamed
    # reference tracks, so a lost setpoint or telemetry message never stalls an iteration.
    spec = mission(3, name="info", max_iterations=600)
    flight = fly_in_memory(spec, tmp_path, seed, Faults(loss=0.2))
    assert flight.error is None, flight.error
    assert flight.summary["completed"] and flight.summary["vehicles_lost"] == []
    assert all_down(flight)
    # Every round planned in flight, a plan_period apart (flight_time is logged only then).
    with MissionLogReader(Path(flight.summary["log_path"])) as reader:
        times = [m.data["flight_time"] for m in reader.messages("/ec/iteration")]
    assert len(times) == flight.summary["iterations_total"] > 1
    assert min(np.diff(times)) >= spec.planner.plan_period - 1e-3
    # The loss was real, both ways: about a fifth of each direction's datagrams dropped.
    for direction in (flight.sent, flight.received):
        assert direction["seen"] > 1000
        assert 0.15 < direction["dropped"] / direction["seen"] < 0.25, direction
    assert "vehicle_lost" not in flight.events


def test_take_off_through_40_percent_loss_gets_every_command_through(
    tmp_path: Path, seed: int
) -> None:
    flight = fly_in_memory(mission(3, max_iterations=1), tmp_path, seed, Faults(loss=0.4))
    assert flight.error is None, flight.error
    assert flight.summary["iterations_total"] == 1  # launched, formation, one iteration, landed
    assert flight.summary["vehicles_lost"] == [] and all_down(flight)
    assert flight.retries > 0  # without retransmissions a 40 % link stops the take-off


def test_a_restarted_vehicle_is_noticed_and_rejoins(tmp_path: Path, seed: int) -> None:
    restarted: dict[str, float] = {}

    async def restart_vehicle_2(sim: FleetSimulator) -> None:
        while sim.vehicle(2).mode != "OFFBOARD":
            await sim.clock.sleep(0.5)
        await sim.clock.sleep(3.0)
        sim.silence(2, True)  # the autopilot goes down for 2 s, then boots afresh
        await sim.clock.sleep(2.0)
        sim.restart(2)
        sim.silence(2, False)
        restarted["at"] = sim.clock.now()

    flight = fly_in_memory(mission(3), tmp_path, seed, scenario=restart_vehicle_2)
    assert "at" in restarted
    assert flight.error is None, flight.error
    assert flight.summary["completed"] and all_down(flight)
    assert "vehicle_rebooted" in flight.events and "vehicle_restarted" in flight.events
    # Either back in the partition, or dropped and accounted for: never stuck, never lost track.
    assert "vehicle_rejoined" in flight.events or "vehicle_dropped" in flight.events
    if "vehicle_rejoined" in flight.events:
        assert flight.summary["vehicles_lost"] == []
