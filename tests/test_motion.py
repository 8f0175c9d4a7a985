"""The fleet's reference motion: limits obeyed, goals reached, separation and the fence never broken."""

from __future__ import annotations

import numpy as np
import pytest

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.sampling import sample_separated, start_formation
from ecfleet.fleet.sim.physics import KinematicCommand, KinematicState, Limits, step
from ecfleet.missions.ec.motion import FleetMotion, MotionLimits, fence_of, rollout

LIMITS = MotionLimits(max_speed=10.0, max_accel=4.0, separation=5.0)
DT = 0.05


def _pairwise_min(positions: np.ndarray) -> float:
    """Smallest distance between two references over a trajectory (T, N, 2)."""
    d = np.linalg.norm(positions[:, :, None] - positions[:, None, :], axis=-1)
    n = positions.shape[1]
    d[:, np.arange(n), np.arange(n)] = np.inf
    return float(d.min())


def test_one_vehicle_reaches_its_goal_within_the_limits() -> None:
    tr = rollout(np.zeros((1, 2)), np.zeros((1, 2)), np.array([[60.0, 0.0]]), 0.0, 30.0, DT, LIMITS)
    speed = np.linalg.norm(tr.velocities, axis=2)
    accel = np.linalg.norm(np.diff(tr.velocities, axis=0), axis=2) / DT
    assert speed.max() <= LIMITS.max_speed + 1e-9
    assert accel.max() <= LIMITS.accel + 1e-6
    np.testing.assert_allclose(tr.positions[-1, 0], [60.0, 0.0], atol=1e-9)
    # Time-optimal to within the braking margin: 60 m at 10 m/s and 3.6 m/s^2 takes 8.8 s.
    assert tr.times[np.argmax(np.linalg.norm(tr.positions[:, 0] - [60.0, 0.0], axis=1) < 0.1)] < 9.5


def test_a_head_on_swap_keeps_the_separation_and_completes() -> None:
    p = np.array([[0.0, 0.0], [0.0, 40.0]])
    tr = rollout(p, np.zeros_like(p), p[::-1].copy(), 0.0, 30.0, DT, LIMITS)
    assert _pairwise_min(tr.positions) >= LIMITS.separation - 1e-9
    np.testing.assert_allclose(tr.positions[-1], p[::-1], atol=0.1)  # right-hand rule: no deadlock


@pytest.mark.parametrize("count", [2, 8, 24])
def test_random_goals_never_break_the_separation_or_the_fence(
    count: int, rng: np.random.Generator
) -> None:
    domain = Domain.square(100.0)
    fence = fence_of(domain.vertices)
    start = start_formation(domain, count, 6.0)
    goals = sample_separated(domain, count, rng, 6.0)
    v = rng.normal(0.0, 3.0, start.shape)
    tr = rollout(start, v, goals, 0.0, 40.0, DT, LIMITS, fence=fence)
    assert _pairwise_min(tr.positions) >= LIMITS.separation - 1e-9
    inside = fence.normals @ tr.positions.reshape(-1, 2).T - fence.offsets[:, None]
    assert inside.max() <= 1e-9
    assert np.linalg.norm(tr.velocities[-1], axis=1).max() == 0.0  # the tail stops the fleet


def test_the_stopping_tail_ends_at_rest(rng: np.random.Generator) -> None:
    p = rng.uniform(0, 100, (4, 2)) * np.array([[1.0, 0.0]]) + np.arange(4)[:, None] * [0.0, 20.0]
    v = np.tile([10.0, 0.0], (4, 1))
    tr = rollout(p, v, p + [500.0, 0.0], 0.0, 1.0, DT, LIMITS)
    assert np.all(tr.velocities[-1] == 0.0)
    # Braking from 10 m/s at 3.6 m/s^2 takes ~2.8 s: the tail is no longer than it needs.
    assert tr.times[-1] - 1.0 < 3.5


def test_replans_are_continuous_and_anchor_a_vehicle_that_did_not_follow() -> None:
    motion = FleetMotion(LIMITS, 1.0, DT)
    p = np.array([[0.0, 0.0], [0.0, 30.0]])
    first = motion.replan([1, 2], p + [50.0, 0.0], 0.0, p, np.zeros_like(p))
    ref_p, ref_v = first.at(0.5)
    measured = ref_p.copy()
    measured[1] += [10.0, 0.0]  # vehicle 2 is 10 m off its reference
    second = motion.replan([1, 2], p + [50.0, 0.0], 0.5, measured, ref_v)
    np.testing.assert_allclose(second.positions[0, 0], ref_p[0])  # continuous
    np.testing.assert_allclose(second.positions[0, 1], measured[1])  # anchored at the vehicle


def test_the_simulated_vehicle_tracks_a_reference_closely() -> None:
    """The simulator's position loop with velocity feed-forward follows a feasible reference."""
    p = np.array([[0.0, 0.0]])
    tr = rollout(p, np.zeros_like(p), np.array([[80.0, 40.0]]), 0.0, 20.0, DT, LIMITS)
    state = KinematicState(0.0, 0.0, -10.0, on_ground=False)
    worst = 0.0
    for k in range(len(tr.times) - 1):
        mid = tr.at(tr.times[k] + 0.5 * DT)
        (n, e), (vn, ve) = mid[0][0], mid[1][0]
        cmd = KinematicCommand("position", n, e, -10.0, vn, ve, 0.0)
        for _ in range(5):
            state = step(state, cmd, DT / 5, Limits(10.0, 4.0, 3.0, 2.0))
        worst = max(
            worst,
            float(
                np.hypot(
                    state.north - tr.positions[k + 1, 0, 0], state.east - tr.positions[k + 1, 0, 1]
                )
            ),
        )
    assert worst < 0.6


def test_start_formation_is_separated_and_inside(rng: np.random.Generator) -> None:
    for domain in (
        Domain.square(100.0),
        Domain.from_vertices([[0, 0], [20, 0], [20, 200], [0, 200]]),
    ):
        for count in (1, 8, 40):
            pts = start_formation(domain, count, 6.0)
            assert pts.shape == (count, 2)
            assert np.all(domain.contains(pts))
            if count > 1:
                d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(count) * 1e9
                assert d.min() >= 6.0 - 1e-9
