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


def test_a_vehicle_heads_for_the_unexplored_half() -> None:
    grid = _grid()
    variance = np.where(grid.points[:, 1] > 50.0, 1.0, 0.0)  # east half unexplored
    x = np.array([[50.0, 40.0]])
    goals = choose_goals(
        np.array([0]),
        x,
        np.zeros((1, 2)),
        x.copy(),
        grid.points,
        variance,
        np.zeros((0, 2)),
        np.zeros(0),
        1.0,
        x.copy(),
        1.0,
        SETTINGS,
    )
    assert goals[0, 1] > 50.0


def test_vehicles_with_nothing_within_the_horizon_head_for_the_variance_beyond_it() -> None:
    """Two vehicles in a read-out corner; the only unread ground is the far corner, 130 m away."""
    grid = _grid()
    far = np.linalg.norm(grid.points - 100.0, axis=1) < 15.0
    variance = np.where(far, 1.0, 0.0)
    x = np.array([[5.0, 5.0], [5.0, 15.0]])
    goals = choose_goals(
        np.array([0, 1]),
        x,
        np.zeros((2, 2)),
        x.copy(),
        grid.points,
        variance,
        np.zeros((0, 2)),
        np.zeros(0),
        1.0,
        x.copy(),
        1.0,
        SETTINGS,
    )
    assert np.all(np.linalg.norm(goals - 100.0, axis=1) < 15.0)
    # Nothing unread anywhere: each vehicle goes to its coverage site.
    sites = np.array([[30.0, 30.0], [60.0, 60.0]])
    done = choose_goals(
        np.array([0, 1]),
        x,
        np.zeros((2, 2)),
        x.copy(),
        grid.points,
        np.zeros(len(grid)),
        np.zeros((0, 2)),
        np.zeros(0),
        1.0,
        sites,
        1.0,
        SETTINGS,
    )
    assert np.array_equal(done, sites)


def test_two_vehicles_spread_instead_of_sharing_one_region() -> None:
    grid = _grid()
    variance = np.ones(len(grid))
    x = np.array([[50.0, 48.0], [50.0, 52.0]])
    goals = choose_goals(
        np.array([0, 1]),
        x,
        np.zeros((2, 2)),
        x.copy(),
        grid.points,
        variance,
        np.zeros((0, 2)),
        np.zeros(0),
        1.0,
        x.copy(),
        1.0,
        SETTINGS,
    )
    # The second sees the first's path as claimed: their legs point apart.
    legs = goals - x
    cos = legs[0] @ legs[1] / (np.linalg.norm(legs[0]) * np.linalg.norm(legs[1]))
    assert cos < 0.5


def test_goals_stay_within_the_horizon_and_on_grid_points(rng: np.random.Generator) -> None:
    grid = _grid()
    variance = rng.random(len(grid))
    x = rng.uniform(10, 90, (5, 2))
    v = rng.normal(0, 5, (5, 2))
    goals = choose_goals(
        np.arange(5),
        x,
        v,
        x.copy(),
        grid.points,
        variance,
        np.zeros((0, 2)),
        np.zeros(0),
        1.0,
        x.copy(),
        0.8,
        SETTINGS,
    )
    assert np.all(np.linalg.norm(goals - x, axis=1) <= SETTINGS.horizon + 1e-9)
    assert all(np.any(np.all(grid.points == g, axis=1)) for g in goals)


def test_due_fires_before_the_vehicle_must_brake() -> None:
    x = np.zeros((3, 2))
    v = np.array([[10.0, 0.0], [10.0, 0.0], [0.0, 0.0]])
    goals = np.array([[100.0, 0.0], [15.0, 0.0], [2.0, 0.0]])
    # 10 m/s needs ~13.9 m to stop at 3.6 m/s^2: 15 m to go is due, 100 m is not.
    assert due(x, v, goals, SETTINGS).tolist() == [False, True, True]
