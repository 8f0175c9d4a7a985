"""Low batteries in a whole mission: the runner, the fleet link and the simulator in memory.

One vehicle boots with a nearly empty pack; PX4's failsafe (or the mission's reserve) sends
it home, the others re-cover its cell and finish, and the log shows why.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ecfleet.errors import ConfigError
from ecfleet.logs.reader import MissionLogReader
from ecfleet.missions.ec.reference import best_known
from ecfleet.missions.examples import example_path
from ecfleet.missions.files.config import MissionSpec, load_mission, parse_mission
from ecfleet.missions.run import sim_setup
from ecfleet.missions.run.inmemory import fly_in_memory

LOW = 3  # the vehicle that boots with little charge


def _log(summary: dict[str, Any]) -> dict[str, list[dict[str, Any]]]:
    topics = ("/events", "/ec/iteration", f"/vehicle/{LOW}/battery", "/vehicle/1/battery")
    with MissionLogReader(Path(summary["log_path"])) as reader:
        return {t: [m.data for m in reader.messages(t)] for t in topics}


def _spec(charge: float, planner: dict[str, Any], flight: dict[str, Any]) -> MissionSpec:
    """The shipped example with 4 vehicles, vehicle LOW booting at ``charge``."""
    overrides: dict[str, Any] = {
        "vehicles": {"count": 4},
        "planner": {"name": "maxvar", "threshold": 0.6, "max_iterations": 80} | planner,
        "mission": flight,
        "sim": {"battery": {"per_vehicle": [{"vehicle": LOW, "charge": charge}]}},
    }
    return load_mission(example_path("paper.toml"), overrides)


def _starts(rng: np.random.Generator) -> list[tuple[float, float]]:
    """Four spawn points inside the example's 100 m square, at least 8 m apart."""
    pts: list[np.ndarray] = []
    while len(pts) < 4:
        p = rng.uniform(10.0, 90.0, size=2)
        if all(np.linalg.norm(p - q) >= 8.0 for q in pts):
            pts.append(p)
    return [(float(n), float(e)) for n, e in pts]


def _fly_low(
    tmp_path: Path,
    seed: int,
    charge: float,
    planner: dict[str, Any] | None = None,
    **flight: Any,
) -> Any:
    """Fly the mission in memory on virtual time; (summary, error, final truth per vehicle)."""
    spec = _spec(charge, planner or {}, flight)
    spec = dataclasses.replace(
        spec,
        vehicles=dataclasses.replace(
            spec.vehicles, starts=tuple(_starts(np.random.default_rng(seed)))
        ),
    )
    flight = fly_in_memory(spec, tmp_path / "out", seed, reference=best_known)
    return flight.summary, flight.error, flight.truth


def _assert_left_and_recovered(
    summary: dict[str, Any],
    error: BaseException | None,
    truth: dict[int, Any],
    kind: str,
    completed: bool = True,
) -> dict[str, list[dict[str, Any]]]:
    assert error is None, error
    assert summary["completed"] is completed and summary["vehicles_not_down"] == []
    assert all(t.landed and not t.armed for t in truth.values())
    assert summary["vehicles"][str(LOW)]["state"] == "landed"
    log = _log(summary)
    events = log["/events"]
    left = [e for e in events if e["name"] == kind and e["vehicle"] == LOW]
    assert len(left) == 1, [e for e in events if e["vehicle"] == LOW]
    # The partition is re-made without the vehicle from the next iteration on.
    dropped_at = next(
        i for i, e in enumerate(events) if e["name"] == "vehicle_dropped" and e["vehicle"] == LOW
    )
    t_drop = events[dropped_at]["timestamp"]
    iterations = log["/ec/iteration"]
    before = [it for it in iterations if it["timestamp"]["sec"] < t_drop["sec"]]
    after = [it for it in iterations if it["timestamp"]["sec"] > t_drop["sec"] + 1]
    assert before and LOW in before[-1]["vehicles"]
    assert after and all(it["vehicles"] == [1, 2, 4] for it in after)
    # Battery records per vehicle: the low one drains, the full ones stay far above it.
    low = [b["remaining"] for b in log[f"/vehicle/{LOW}/battery"]]
    full = [b["remaining"] for b in log["/vehicle/1/battery"]]
    assert len(low) > 10 and low == sorted(low, reverse=True)
    assert min(full) > 0.5 > max(low)
    assert summary["battery"][str(LOW)] == pytest.approx(low[-1])
    return log


def test_battery_failsafe_sends_a_vehicle_home_and_the_others_finish(
    tmp_path: Path, seed: int
) -> None:
    # A high threshold: Phase II (and the end of the mission) comes in about 20 iterations.
    summary, error, truth = _fly_low(tmp_path, seed, charge=0.085, planner={"threshold": 0.8})
    log = _assert_left_and_recovered(summary, error, truth, "battery_failsafe")
    states = {b["charge_state"] for b in log[f"/vehicle/{LOW}/battery"]}
    assert "CRITICAL" in states
    texts = [e["message"] for e in log["/events"] if e["vehicle"] == LOW]
    assert any(t.startswith("Critical battery level") for t in texts)


def test_battery_reserve_sends_a_vehicle_home_before_the_failsafe(
    tmp_path: Path, seed: int
) -> None:
    # Eight iterations (about a minute of flight) are enough: the reserve is reached in the fourth.
    # A threshold four vehicles cannot reach in eight iterations: the mission stops short.
    summary, error, truth = _fly_low(
        tmp_path,
        seed,
        charge=0.3,
        planner={"max_iterations": 8, "threshold": 0.02},
        battery_reserve=0.28,
    )
    log = _assert_left_and_recovered(summary, error, truth, "battery_reserve", completed=False)
    # It went home on the controller's RTL, long before PX4's thresholds.
    assert min(b["remaining"] for b in log[f"/vehicle/{LOW}/battery"]) > 0.15
    assert not any(e["name"] == "battery_failsafe" for e in log["/events"])


@pytest.mark.parametrize(
    ("table", "field", "fix"),
    [
        ({"sim": {"battery": {"capacity_wh": 0}}}, "sim.battery.capacity_wh", "(0, 10000]"),
        ({"sim": {"battery": {"cells": 40}}}, "sim.battery.cells", "14"),
        ({"sim": {"battery": {"charge": 1.5}}}, "sim.battery.charge", "[0, 1]"),
        ({"sim": {"battery": {"volts": 3}}}, "sim.battery.volts", "known fields"),
        (
            {"sim": {"battery": {"per_vehicle": [{"vehicle": 9, "charge": 0.2}]}}},
            "sim.battery.per_vehicle[0].vehicle",
            "system ids [1, 2, 3, 4]",
        ),
        (
            {"sim": {"battery": {"per_vehicle": [{"vehicle": 2}]}}},
            "sim.battery.per_vehicle[0].charge",
            "missing",
        ),
        ({"sim": {"battery": 5}}, "sim.battery", "table"),
        ({"mission": {"battery_reserve": 1.2}}, "mission.battery_reserve", "[0, 0.9]"),
        ({"mission": {"battery_reserve": "20%"}}, "mission.battery_reserve", "number"),
    ],
)
def test_bad_battery_fields_give_one_line(table: dict[str, Any], field: str, fix: str) -> None:
    overrides: dict[str, Any] = {"vehicles": {"count": 4}} | table
    with pytest.raises(ConfigError) as info:
        load_mission(example_path("paper.toml"), overrides)
    text = str(info.value)
    assert "\n" not in text and field in text and fix in text, text


def test_battery_fields_survive_the_expanded_config() -> None:
    spec = _spec(0.2, {}, {"battery_reserve": 0.25})
    again = parse_mission(spec.to_dict(), "round-trip")
    assert again.sim.battery == spec.sim.battery and again.sim.battery.charge_of(LOW) == 0.2
    assert again.sim.battery.charge_of(1) == 1.0 and again.flight.battery_reserve == 0.25
    cfg = sim_setup.sim_config(again)
    assert [v.charge for v in cfg.vehicles] == [1.0, 1.0, 0.2, 1.0]
    assert cfg.battery == spec.sim.battery.model
