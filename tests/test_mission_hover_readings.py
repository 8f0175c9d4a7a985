"""Readings a vehicle takes while it hovers on the end of its leg, waiting for a slow plan."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import pytest

from ecfleet.logs.reader import MissionLogReader
from ecfleet.missions.examples import example_path
from ecfleet.missions.files.config import load_mission

from support import harness
from support.harness import fly, short_mission

T = TypeVar("T")
PLANNING_S = 30.0  # seconds of vehicle time each planning step takes on the slow ground station


async def _slow(fn: Callable[[], T]) -> T:
    """The mission's offload on a ground station that takes PLANNING_S to plan each step."""
    await asyncio.sleep(PLANNING_S)
    return fn()


def test_readings_taken_while_the_fleet_waits_for_a_slow_plan_stay_in_the_log_not_the_estimate(
    tmp_path: Path, seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    overrides = short_mission()
    overrides["planner"] |= {"name": "paper", "max_iterations": 6}
    overrides["mission"] = {"sampling": "continuous"}
    spec = load_mission(example_path("paper.toml"), overrides)
    assert spec.truth is not None and spec.planner.name == "paper"  # synchronous iterations
    quick = fly(spec, tmp_path / "quick", seed, reference=None)
    monkeypatch.setattr(harness, "inline", _slow)
    slow = fly(spec, tmp_path / "slow", seed, reference=None)
    for flight in (quick, slow):
        assert flight.error is None and flight.summary["vehicles_not_down"] == []
        assert flight.summary["readings"] == flight.summary["measurements"]
    iterations = slow.summary["iterations_total"]
    assert iterations >= 3
    # Hovering through each slow step, two vehicles read 2 x 5 Hz x 30 s = 300 more times:
    # the estimate gets the legs' readings, as on the quick ground station.
    hovered = 2 * spec.truth.sensor_rate_hz * PLANNING_S * (iterations - 1)
    assert slow.summary["measurements"] <= 1.5 * quick.summary["measurements"] + 20
    assert slow.summary["measurements"] < 0.5 * hovered
    # The log keeps every reading, the hovering ones too.
    with MissionLogReader(Path(slow.summary["log_path"])) as reader:
        logged = sum(1 for _ in reader.messages("/readings"))
        setpoints = [(m.log_time * 1e-9, m.data) for m in reader.messages("/setpoints")]
    assert logged >= slow.summary["measurements"] + 0.8 * hovered
    # Each leg starts when it is streamed: planned for the time the slow step began, it was
    # over by then, and every vehicle's setpoint jumped to its target (4.7-16.2 m at once).
    for vehicle in (1, 2):
        mine = [(t, s) for t, s in setpoints if s["vehicle"] == vehicle]
        for (t0, a), (t1, b) in zip(mine, mine[1:], strict=False):
            step = math.hypot(b["north"] - a["north"], b["east"] - a["east"])
            assert step <= spec.sim.max_speed * (t1 - t0) + 0.5, (vehicle, t0, step)
