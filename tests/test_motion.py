"""The fleet's reference motion: limits obeyed, goals reached, separation and the fence never broken."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.paths import PathPlanner, path_length
from ecfleet.coverage.sampling import sample_separated, start_formation
from ecfleet.fleet.sim.physics import KinematicCommand, KinematicState, Limits, step
from ecfleet.missions.ec.motion import FleetMotion, MotionLimits, area_motion, fence_of, rollout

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


# --------------------------------------------------------------------------- non-convex areas
def _l_with_two_holes() -> Domain:
    outline = [[0, 0], [100, 0], [100, 50], [50, 50], [50, 100], [0, 100]]
    holes = [[[10, 10], [25, 10], [25, 25], [10, 25]], [[20, 60], [30, 60], [30, 80], [20, 80]]]
    return Domain.from_vertices(outline, holes=holes)


def _assert_inside(domain: Domain, positions: np.ndarray) -> None:
    """Every sample (T, N, 2) in the closed area, and every step between two samples too."""
    flat = positions.reshape(-1, 2)
    assert domain.distance_outside(flat).max() <= 1e-9
    steps = domain.covers_segments(positions[:-1].reshape(-1, 2), positions[1:].reshape(-1, 2))
    assert steps.all()


@pytest.mark.parametrize("separation", [0.0, 5.0])
def test_references_on_a_holed_area_follow_their_paths_and_never_leave_it(
    separation: float, rng: np.random.Generator
) -> None:
    domain = _l_with_two_holes()
    limits = MotionLimits(10.0, 4.0, separation)
    motion = area_motion(limits, 60.0, DT, domain, clearance=2.0)
    assert motion.fence is None and motion.paths is not None
    start = sample_separated(domain, 12, rng, 8.0)
    goals = sample_separated(domain, 12, rng, 8.0)
    tr = rollout(start, np.zeros_like(start), goals, 0.0, 60.0, DT, limits, paths=motion.paths)
    _assert_inside(domain, tr.positions)
    speed = np.linalg.norm(tr.velocities, axis=2)
    assert speed.max() <= limits.max_speed + 1e-9
    assert np.all(tr.velocities[-1] == 0.0)
    if separation:
        assert _pairwise_min(tr.positions) >= separation - 1e-9
    else:  # alone, each reference reaches its goal along its path
        np.testing.assert_allclose(tr.positions[-1], goals, atol=1e-6)
        flown = np.linalg.norm(np.diff(tr.positions, axis=0), axis=2).sum(axis=0)
        shortest = [path_length(r) for r in motion.paths.paths(start, goals)]
        # Corner cuts shorten a path by little; braking and turning never lengthen it much.
        np.testing.assert_array_less(flown, np.array(shortest) * 1.02 + 0.5)


def test_a_reference_passing_beside_a_corner_is_not_braked_for_it() -> None:
    """At 10 m/s 7 m below a hole's corner, heading past it: the corner is nearer than the wall
    it flies along but no obstacle, so the reference keeps within its acceleration."""
    domain = _l_with_two_holes()
    limits = MotionLimits(10.0, 4.0)
    motion = area_motion(limits, 20.0, DT, domain, clearance=2.0)
    start, velocity = np.array([[7.26, 31.42]]), np.array([[0.32, -9.99]])
    tr = rollout(start, velocity, np.array([[5.0, 5.0]]), 0.0, 20.0, DT, limits, paths=motion.paths)
    _assert_inside(domain, tr.positions)
    accel = np.linalg.norm(np.diff(tr.velocities, axis=0), axis=2) / DT
    assert accel.max() <= limits.accel + 1e-9  # it was braked at 64 m/s^2 for one step
    np.testing.assert_allclose(tr.positions[-1], [[5.0, 5.0]], atol=1e-6)


@pytest.mark.parametrize(
    ("start", "goal"),
    [((84.5, 8.0), (82.0, 3.3)), ((86.0, 30.0), (84.0, 25.0)), ((84.5, 40.0), (80.0, 38.0))],
)
def test_a_reference_whose_goal_moved_behind_it_brakes_for_the_wall_within_its_acceleration(
    start: tuple[float, float], goal: tuple[float, float]
) -> None:
    """At 10 m/s north, 14-16 m short of the L's north wall, its goal a few metres behind it
    (a replan at the Phase II switch): the wall beyond the goal is braked for in time, at no
    more than the planned acceleration (it was met late and braked for at 22-41 m/s^2, and
    the vehicle following the reference went 1.8 m past the wall)."""
    domain = _l_with_two_holes()
    limits = MotionLimits(10.0, 4.0)
    motion = area_motion(limits, 20.0, DT, domain, clearance=2.0)
    p, v = np.array([start]), np.array([[10.0, -0.2]])
    tr = rollout(p, v, np.array([goal]), 0.0, 20.0, DT, limits, paths=motion.paths)
    _assert_inside(domain, tr.positions)
    accel = np.linalg.norm(np.diff(tr.velocities, axis=0), axis=2) / DT
    assert accel.max() <= limits.accel + 1e-9
    np.testing.assert_allclose(tr.positions[-1], [goal], atol=1e-6)


def test_a_reference_turned_back_in_a_corner_brakes_for_both_walls_within_the_vehicles_limit() -> (
    None
):
    """At 9 m/s into the L's corner (50, 100), its goal far behind it: braking for the east
    wall leaves it sliding north at the north wall, which it brakes for too, in time (it was
    met only when the slide reached it, and the reference was stopped on it at 45 m/s^2).
    Both walls at once may take up to sqrt(2) x the planned 0.9 x 4 m/s^2: within the
    vehicle's 4 m/s^2 here."""
    domain = _l_with_two_holes()
    limits = MotionLimits(10.0, 4.0)
    motion = area_motion(limits, 30.0, DT, domain, clearance=2.0)
    p, v, goal = np.array([[38.3, 96.15]]), np.array([[8.17, 3.93]]), np.array([[5.0, 40.0]])
    tr = rollout(p, v, goal, 0.0, 30.0, DT, limits, paths=motion.paths)
    _assert_inside(domain, tr.positions)
    accel = np.linalg.norm(np.diff(tr.velocities, axis=0), axis=2) / DT
    assert accel.max() <= limits.max_accel
    np.testing.assert_allclose(tr.positions[-1], goal, atol=1e-6)


def test_a_path_round_a_hole_is_flown_without_stopping_at_its_corners() -> None:
    domain = Domain.from_vertices(
        [[0, 0], [200, 0], [200, 200], [0, 200]],
        holes=[[[80, 80], [120, 80], [120, 120], [80, 120]]],
    )
    limits = MotionLimits(10.0, 4.0)
    planner = area_motion(limits, 60.0, DT, domain, clearance=4.0).paths
    assert planner is not None
    start, goal = np.array([[100.0, 20.0]]), np.array([[100.0, 180.0]])
    (route,) = planner.paths(start, goal)
    assert route.shape[0] == 4  # two corners of the hole
    tr = rollout(start, np.zeros_like(start), goal, 0.0, 60.0, DT, limits, paths=planner)
    _assert_inside(domain, tr.positions)
    walls = shapely.distance(domain.polygon.boundary, shapely.points(tr.positions[:, 0]))
    assert walls.min() >= 2.0 - 1e-6  # the corners are cut by at most half the clearance
    near = np.linalg.norm(tr.positions[:, 0, None] - route[None, 1:3], axis=2).min(axis=1) < 5.0
    assert np.linalg.norm(tr.velocities[near, 0], axis=1).min() > 1.0  # turned, not stopped
    np.testing.assert_allclose(tr.positions[-1, 0], goal[0], atol=1e-6)


def test_a_convex_area_flies_exactly_as_with_its_fence(rng: np.random.Generator) -> None:
    domain = Domain.square(100.0)
    motion = area_motion(LIMITS, 20.0, DT, domain, clearance=2.0)
    assert motion.paths is None and motion.fence is not None
    start = start_formation(domain, 6, 6.0)
    goals = sample_separated(domain, 6, rng, 6.0)
    fenced = rollout(start, np.zeros_like(start), goals, 0.0, 20.0, DT, LIMITS, fence=motion.fence)
    planner = PathPlanner(domain, 2.0)
    both = rollout(
        start, np.zeros_like(start), goals, 0.0, 20.0, DT, LIMITS, fence=motion.fence, paths=planner
    )
    np.testing.assert_array_equal(fenced.positions, both.positions)


def test_replans_on_a_holed_area_start_a_vehicle_measured_outside_on_the_area() -> None:
    domain = _l_with_two_holes()
    motion = area_motion(LIMITS, 30.0, DT, domain, clearance=2.0)
    p = np.array([[5.0, 40.0], [15.0, 5.0]])
    motion.replan([1, 2], np.array([[40.0, 90.0], [90.0, 40.0]]), 0.0, p, np.zeros_like(p))
    measured = np.array([[12.0, 17.0], [60.0, 60.0]])  # in a hole; in the cut-away quarter
    tr = motion.replan([1, 2], np.array([[5.0, 5.0], [5.0, 95.0]]), 5.0, measured, np.ones((2, 2)))
    _assert_inside(domain, tr.positions)
    np.testing.assert_allclose(tr.positions[0], domain.nearest(measured))


def test_a_reference_at_rest_whose_way_is_capped_by_a_neighbour_sets_off_for_its_goal() -> None:
    """A Phase II leg from rest, 16 m north-north-east past a hole's corner, with a vehicle
    at rest 30 m away to the north-east: the neighbour's buffer turns the wanted velocity
    9 degrees off the waypoint, so the first step from rest is at right angles to the way to
    it. The reference sets off for its goal (it was braked as if moving away, every other
    step, and stood still at 0.09 m/s for the 500 iterations of a bench run)."""
    outline = [[0, 0], [120, 0], [120, 50], [50, 50], [50, 120], [0, 120]]
    holes = [[[15, 15], [35, 15], [35, 35], [15, 35]], [[75, 15], [95, 15], [95, 35], [75, 35]]]
    domain = Domain.from_vertices(outline, holes=holes)
    limits = MotionLimits(10.0, 4.0, separation=6.0)
    motion = area_motion(limits, 4.0, DT, domain, clearance=1.0)
    p = np.array([[89.42, 10.16], [104.32, 35.79]])
    goals = np.array([[104.32, 15.99], [104.32, 35.79]])
    tr = rollout(p, np.zeros_like(p), goals, 0.0, 4.0, DT, limits, paths=motion.paths)
    _assert_inside(domain, tr.positions)
    flown = np.linalg.norm(tr.positions[-1, 0] - p[0])
    assert flown > 0.5 * np.linalg.norm(goals[0] - p[0])
    assert np.linalg.norm(tr.positions[-1, 0] - goals[0]) < np.linalg.norm(p[0] - goals[0]) - 8.0
