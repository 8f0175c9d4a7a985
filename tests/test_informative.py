"""The info planner's exploration step: goals chosen for variance removed per second of flight."""

from __future__ import annotations

import numpy as np

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.missions.ec.informative import ExplorationSettings, choose_goals, due

SETTINGS = ExplorationSettings(
    max_speed=10.0, accel=3.6, length_scale=10.0, horizon=50.0, plan_period=0.25
)


def _grid() -> QuadratureGrid:
    return QuadratureGrid.from_domain(Domain.square(100.0), 5.0)


def _choose(
    x: np.ndarray,
    variance: np.ndarray,
    *,
    v: np.ndarray | None = None,
    sites: np.ndarray | None = None,
    a: float = 1.0,
) -> np.ndarray:
    """New goals for every vehicle at rest (or at ``v``) at ``x``, the goals where they are."""
    return choose_goals(
        np.arange(x.shape[0]),
        x,
        np.zeros_like(x) if v is None else v,
        x.copy(),
        _grid().points,
        variance,
        np.zeros((0, 2)),
        np.zeros(0),
        1.0,
        x.copy() if sites is None else sites,
        a,
        SETTINGS,
    )


def test_a_vehicle_heads_for_the_unexplored_half() -> None:
    grid = _grid()
    variance = np.where(grid.points[:, 1] > 50.0, 1.0, 0.0)  # east half unexplored
    x = np.array([[50.0, 40.0]])
    goals = _choose(x, variance)
    assert goals[0, 1] > 50.0


def test_vehicles_with_nothing_within_the_horizon_head_for_the_variance_beyond_it() -> None:
    """Two vehicles in a read-out corner; the only unread ground is the far corner, 130 m away."""
    grid = _grid()
    far = np.linalg.norm(grid.points - 100.0, axis=1) < 15.0
    variance = np.where(far, 1.0, 0.0)
    x = np.array([[5.0, 5.0], [5.0, 15.0]])
    goals = _choose(x, variance)
    assert np.all(np.linalg.norm(goals - 100.0, axis=1) < 15.0)
    # Nothing unread anywhere: each vehicle goes to its coverage site.
    sites = np.array([[30.0, 30.0], [60.0, 60.0]])
    done = _choose(x, np.zeros(len(grid)), sites=sites)
    assert np.array_equal(done, sites)


def test_two_vehicles_spread_instead_of_sharing_one_region() -> None:
    grid = _grid()
    variance = np.ones(len(grid))
    x = np.array([[50.0, 48.0], [50.0, 52.0]])
    goals = _choose(x, variance)
    # The second sees the first's path as claimed: their legs point apart.
    legs = goals - x
    cos = legs[0] @ legs[1] / (np.linalg.norm(legs[0]) * np.linalg.norm(legs[1]))
    assert cos < 0.5


def test_goals_stay_within_the_horizon_and_on_grid_points(rng: np.random.Generator) -> None:
    grid = _grid()
    variance = rng.random(len(grid))
    x = rng.uniform(10, 90, (5, 2))
    v = rng.normal(0, 5, (5, 2))
    goals = _choose(x, variance, v=v, a=0.8)
    assert np.all(np.linalg.norm(goals - x, axis=1) <= SETTINGS.horizon + 1e-9)
    assert all(np.any(np.all(grid.points == g, axis=1)) for g in goals)


def test_due_fires_before_the_vehicle_must_brake() -> None:
    x = np.zeros((3, 2))
    v = np.array([[10.0, 0.0], [10.0, 0.0], [0.0, 0.0]])
    goals = np.array([[100.0, 0.0], [15.0, 0.0], [2.0, 0.0]])
    # 10 m/s needs ~13.9 m to stop at 3.6 m/s^2: 15 m to go is due, 100 m is not.
    assert due(x, v, goals, SETTINGS).tolist() == [False, True, True]
