"""Shortest in-area paths: around holes and reflex corners, inside the area, straight where they can be."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
import shapely

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.errors import GeometryError
from ecfleet.coverage.paths import PathPlanner, path_length

# An L (the north-east quarter of a 100 m square cut away) with two no-fly zones.
L_OUTLINE = [[0, 0], [100, 0], [100, 50], [50, 50], [50, 100], [0, 100]]
L_HOLES = [
    [[10, 10], [25, 10], [25, 25], [10, 25]],
    [[20, 60], [30, 60], [30, 80], [20, 80]],
]


def l_with_two_holes() -> Domain:
    return Domain.from_vertices(L_OUTLINE, holes=L_HOLES)


def inside_points(domain: Domain, rng: np.random.Generator, count: int) -> np.ndarray:
    lo, hi = np.array(domain.bounds[:2]), np.array(domain.bounds[2:])
    points = rng.uniform(lo, hi, (8 * count, 2))
    points = points[domain.contains(points)]
    assert points.shape[0] >= count
    return points[:count]


def test_the_shortest_path_around_a_square_hole_has_the_analytic_length() -> None:
    domain = Domain.from_vertices(
        [[0, 0], [100, 0], [100, 100], [0, 100]],
        holes=[[[40, 40], [60, 40], [60, 60], [40, 60]]],
    )
    c = 2.0
    route = PathPlanner(domain, c).path([50.0, 10.0], [50.0, 90.0])
    # Around two corners of the hole, each moved out by the clearance along its diagonal (a
    # mitre): 2 * |(50, 10) -> (38, 38)| + 24 (either side: the hole is symmetric).
    np.testing.assert_allclose(route[[0, -1]], [[50.0, 10.0], [50.0, 90.0]])
    assert route.shape == (4, 2)
    assert path_length(route) == pytest.approx(2.0 * math.hypot(12.0, 28.0) + 24.0, rel=1e-12)
    # Against the wall-grazing shortest path, longer by no more than the clearance's detour.
    grazing = 2.0 * math.hypot(10.0, 30.0) + 20.0
    assert grazing < path_length(route) <= grazing + 4.0 * c
    walls = shapely.distance(domain.polygon.boundary, shapely.points(route[1:-1]))
    assert np.all(walls >= c - 1e-9)
    # No clearance: the corners themselves, the wall-grazing length.
    assert path_length(PathPlanner(domain, 0.0).path([50, 10], [50, 90])) == pytest.approx(grazing)


def test_random_paths_on_an_l_with_two_holes_never_leave_it(rng: np.random.Generator) -> None:
    domain = l_with_two_holes()
    planner = PathPlanner(domain, 2.0)
    starts, goals = inside_points(domain, rng, 150), inside_points(domain, rng, 150)
    routes = planner.paths(starts, goals)
    turning = 0
    for a, b, route in zip(starts, goals, routes, strict=True):
        np.testing.assert_array_equal(route[0], a)
        np.testing.assert_array_equal(route[-1], b)
        assert np.all(domain.covers_segments(route[:-1], route[1:])), route
        assert path_length(route) >= math.dist(a, b) - 1e-9
        if route.shape[0] == 2:
            assert domain.covers_segments(a, b)[0]  # straight only where the line is inside
            continue
        turning += 1
        assert not domain.covers_segments(a, b)[0]  # else it would be straight
        # A vertex only where the path turns, and every turn is a wall's corner kept off it.
        e_in, e_out = np.diff(route, axis=0)[:-1], np.diff(route, axis=0)[1:]
        cross = e_in[:, 0] * e_out[:, 1] - e_in[:, 1] * e_out[:, 0]
        assert np.all(np.abs(cross) > 1e-9 * np.hypot(*e_in.T) * np.hypot(*e_out.T))
    assert turning > 10  # the holes and the corner were in the way of many pairs


def test_the_path_is_no_longer_than_around_the_holes_by_hand() -> None:
    domain = l_with_two_holes()
    planner = PathPlanner(domain, 0.0)
    # From the south arm's tip to the west arm's tip, the reflex corner (50, 50) in the way.
    route = planner.path([95.0, 45.0], [45.0, 95.0])
    np.testing.assert_allclose(route, [[95.0, 45.0], [50.0, 50.0], [45.0, 95.0]])


def test_legs_on_a_convex_domain_are_straight(rng: np.random.Generator) -> None:
    domain = Domain.from_vertices([[0, 0], [80, -10], [90, 60], [10, 70]])
    planner = PathPlanner(domain, 3.0)
    starts, goals = inside_points(domain, rng, 20), inside_points(domain, rng, 20)
    for a, b, route in zip(starts, goals, planner.paths(starts, goals), strict=True):
        np.testing.assert_array_equal(route, np.stack([a, b]))


def test_a_start_on_a_wall_or_just_outside_is_moved_onto_the_area() -> None:
    domain = l_with_two_holes()
    planner = PathPlanner(domain, 2.0)
    on_wall = planner.path([50.0, 75.0], [90.0, 40.0])  # on the L's inner wall
    assert np.all(domain.covers_segments(on_wall[:-1], on_wall[1:]))
    outside = planner.path([-0.5, 40.0], [25.5, 70.0])  # west of the area, into a hole's side
    np.testing.assert_allclose(outside[0], [0.0, 40.0])
    assert domain.contains(outside).all()
    assert np.all(domain.covers_segments(outside[:-1], outside[1:]))
    in_hole = planner.inside([[12.0, 17.5], [50.0, 75.0 + 1e-13]])
    assert domain.contains(in_hole).all()
    np.testing.assert_allclose(in_hole[0], [10.0, 17.5])


def test_a_gap_narrower_than_twice_the_clearance_is_still_flown_through() -> None:
    # A 3 m wide corridor between two rooms: no room for 2 m on either side.
    outline = [[0, 0], [20, 0], [20, 8], [40, 8], [40, 0], [60, 0], [60, 20], [40, 20]]
    outline += [[40, 11], [20, 11], [20, 20], [0, 20]]
    domain = Domain.from_vertices(outline)
    route = PathPlanner(domain, 2.0).path([10.0, 15.0], [50.0, 15.0])
    assert np.all(domain.covers_segments(route[:-1], route[1:]))
    assert path_length(route) < 60.0


def test_the_planner_pickles_and_plans_alike_after() -> None:
    planner = PathPlanner(l_with_two_holes(), 2.0)
    before = planner.path([5.0, 5.0], [40.0, 90.0])
    after = pickle.loads(pickle.dumps(planner)).path([5.0, 5.0], [40.0, 90.0])
    np.testing.assert_array_equal(before, after)


def test_a_bad_clearance_is_refused_in_one_line() -> None:
    with pytest.raises(GeometryError, match="'clearance' parameter of PathPlanner"):
        PathPlanner(l_with_two_holes(), -1.0)
