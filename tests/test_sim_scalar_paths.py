"""The one-point paths the simulator uses at 50 Hz agree with the array paths they stand in for."""

from __future__ import annotations

import numpy as np
import pytest

from ecfleet.coverage.fields import GaussianBumps, paper_field
from ecfleet.fleet.mavlink.frames import Geodetic, MissionFrame


def test_scalar_geodetic_agrees_with_the_array_path_within_10_km(rng: np.random.Generator) -> None:
    origin = Geodetic(float(rng.uniform(-80, 80)), float(rng.uniform(-179, 179)), 30.0)
    frame = MissionFrame(origin)
    ned = rng.uniform(-10_000.0, 10_000.0, size=(200, 3))
    ned[:, 2] = rng.uniform(-500.0, 50.0, size=200)
    lat, lon, alt = frame.to_geodetic_many(ned)
    for i, (n, e, d) in enumerate(ned):
        g = frame.to_geodetic(float(n), float(e), float(d))
        assert abs(g.latitude - lat[i]) < 1e-9 and abs(g.longitude - lon[i]) < 1e-9
        assert abs(g.altitude - alt[i]) < 1e-6


def test_bumps_at_one_point_equal_the_array_evaluation(rng: np.random.Generator) -> None:
    k = int(rng.integers(1, 6))
    field = GaussianBumps(
        centres=rng.uniform(-50.0, 150.0, size=(k, 2)),
        amplitudes=rng.uniform(-5.0, 20.0, size=k),
        widths=rng.uniform(10.0, 500.0, size=k),
    )
    for x, y in rng.uniform(-100.0, 200.0, size=(50, 2)):
        assert field.at(float(x), float(y)) == pytest.approx(
            float(field(np.array([x, y]))[0]), rel=1e-12, abs=1e-12
        )
    scaled = paper_field().scaled(100.0, origin=(10.0, -5.0))
    assert scaled.at(30.0, 15.0) == pytest.approx(paper_field().at(0.2, 0.2), rel=1e-12)
