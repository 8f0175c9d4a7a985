"""Separation monitoring: closest approach in one altitude band, approaches reported once."""

from __future__ import annotations

import numpy as np
import pytest

from ecfleet.coverage.separation import SeparationMonitor, close_pairs


def test_close_pairs_matches_brute_force_within_the_band(rng: np.random.Generator) -> None:
    pts = rng.uniform(0, 50, (40, 2))
    heights = rng.choice([10.0, 10.3, 20.0], 40)
    pairs, d = close_pairs(pts, 8.0, heights)
    brute = {
        (i, j)
        for i in range(40)
        for j in range(i + 1, 40)
        if np.hypot(*(pts[i] - pts[j])) < 8.0 and abs(heights[i] - heights[j]) < 1.0
    }
    assert {tuple(p) for p in pairs.tolist()} == brute
    np.testing.assert_allclose(d, np.linalg.norm(pts[pairs[:, 0]] - pts[pairs[:, 1]], axis=1))


def test_monitor_keeps_the_closest_approach_and_reports_each_entry_once() -> None:
    m = SeparationMonitor(radius=5.0)
    out = []
    for t, gap in enumerate([10.0, 6.0, 4.0, 3.0, 4.5, 7.0, 4.0]):
        out += m.update(1, float(t), 0.0, 0.0, 10.0)
        out += m.update(2, float(t), 0.0, gap, 10.0)
    assert m.closest == 3.0 and m.closest_at is not None and m.closest_at.vehicles == (1, 2)
    assert [round(a.distance, 6) for a in out] == [4.0, 4.0]  # entered twice, reported twice


def test_monitor_ignores_stale_positions_and_other_altitudes() -> None:
    m = SeparationMonitor(radius=5.0, max_age=0.25)
    m.update(1, 0.0, 0.0, 0.0, 10.0)
    assert m.update(2, 1.0, 0.0, 1.0, 10.0) == []  # vehicle 1's position is a second old
    assert m.update(3, 1.0, 0.0, 1.0, 30.0) == []  # 20 m above vehicle 2
    assert m.closest == np.inf


def test_update_all_agrees_with_pairwise_updates(rng: np.random.Generator) -> None:
    a, b = SeparationMonitor(radius=6.0), SeparationMonitor(radius=6.0)
    seen_a, seen_b = [], []
    for t in range(20):
        pts = rng.uniform(0, 30, (6, 2))
        alt = np.full(6, 10.0)
        seen_a += a.update_all(float(t), list(range(6)), pts, alt)
        for i in range(6):
            seen_b += b.update(i, float(t), pts[i, 0], pts[i, 1], 10.0)
    # One distance, two roundings (a vector norm against math.hypot): equal to the last bits.
    assert a.closest == pytest.approx(b.closest, rel=1e-12, abs=0.0)
    assert a.closest_at is not None and b.closest_at is not None
    assert (a.closest_at.time, a.closest_at.vehicles) == (b.closest_at.time, b.closest_at.vehicles)
    assert {(x.time, x.vehicles) for x in seen_a} == {(x.time, x.vehicles) for x in seen_b}
