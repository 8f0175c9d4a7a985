"""bench/separation.py: the closest approach read back from a mission log's telemetry."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

import separation

from ecfleet.fleet.mavlink.frames import Geodetic
from ecfleet.missions.examples import example_path
from ecfleet.missions.files.config import load_mission
from ecfleet.missions.run.inmemory import fly_in_memory


def test_the_logged_telemetry_gives_the_summarys_closest_approach(
    tmp_path: Path, seed: int
) -> None:
    overrides = {"vehicles": {"count": 4}, "planner": {"max_iterations": 6}}
    spec = load_mission(example_path("paper.toml"), overrides)
    flight = fly_in_memory(spec, tmp_path, seed)
    assert flight.error is None
    summary = flight.summary
    logged = separation.logged_separation(
        Path(summary["log_path"]), Geodetic(*spec.origin), 4.0 * spec.flight.separation
    )
    assert logged["telemetry_records"] > 0
    # The ground station's monitor saw the same telemetry as it arrived (pairs up to 0.25 s
    # apart; the log's snapshots are 0.1 s buckets), so the two agree to the distance flown
    # in a bucket at the vehicles' speed near their closest approach.
    assert logged["closest_m"] == pytest.approx(summary["min_separation_m"], abs=0.5)
    assert logged["closest_m"] >= 0.8 * spec.flight.separation
    # One altitude band: every vehicle at the mission altitude (10 m), none above it.
    assert logged["highest_m"] == pytest.approx(spec.flight.altitude, abs=0.5)
