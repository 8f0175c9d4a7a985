"""Properties of the kinematic step: convergence without overshoot, limits respected, landing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ecfleet.fleet.sim.physics import KinematicCommand, KinematicState, Limits, step, stopping_point

DT = 0.02
TOL = 1e-9


def _fly(
    state: KinematicState, command: KinematicCommand, limits: Limits, seconds: float
) -> list[KinematicState]:
    states = [state]
    for _ in range(int(round(seconds / DT))):
        states.append(step(states[-1], command, DT, limits))
    return states


def _random_limits(rng: np.random.Generator) -> Limits:
    return Limits(
        max_speed=float(rng.uniform(1.0, 15.0)),
        max_accel=float(rng.uniform(1.0, 8.0)),
        max_climb=float(rng.uniform(0.5, 5.0)),
        max_descent=float(rng.uniform(0.5, 4.0)),
    )


def _assert_within_limits(states: list[KinematicState], limits: Limits) -> None:
    for a, b in zip(states, states[1:], strict=False):
        assert math.hypot(b.v_north, b.v_east) <= limits.max_speed + TOL
        assert -limits.max_climb - TOL <= b.v_down <= limits.max_descent + TOL
        dv_h = math.hypot(b.v_north - a.v_north, b.v_east - a.v_east)
        if not b.on_ground:  # touching down stops the vehicle at once
            assert dv_h <= limits.max_accel * DT + TOL
            assert abs(b.v_down - a.v_down) <= limits.max_accel * DT + TOL
        assert b.down <= 0.0


@pytest.mark.parametrize("trial", range(6))
def test_position_tracking_converges_without_overshoot(
    rng: np.random.Generator, trial: int
) -> None:
    limits = _random_limits(rng)
    start = KinematicState(*rng.uniform(-20, 20, 2), -float(rng.uniform(2, 10)), on_ground=False)
    target = np.array([*rng.uniform(-60, 60, 2), -rng.uniform(1, 20)])
    command = KinematicCommand("position", *target)
    states = _fly(start, command, limits, 120.0)
    _assert_within_limits(states, limits)
    end = states[-1]
    assert np.allclose([end.north, end.east, end.down], target, atol=1e-3)
    # Overshoot: the signed progress past the target along the start->target line stays tiny.
    p0 = np.array([start.north, start.east, start.down])
    axis = (target - p0) / np.linalg.norm(target - p0)
    progress = np.array([[s.north, s.east, s.down] for s in states]) @ axis - target @ axis
    assert progress.max() <= 0.2
    # And each axis approaches its target from one side only (no oscillation).
    track = np.array([[s.north, s.east, s.down] for s in states]) - target
    assert np.all(np.sign(track[1:]) * np.sign(track[0]) >= 0)


def test_takeoff_from_ground_climbs_within_limits(rng: np.random.Generator) -> None:
    limits = _random_limits(rng)
    altitude = float(rng.uniform(2, 30))
    states = _fly(KinematicState(), KinematicCommand("position", 0.0, 0.0, -altitude), limits, 60.0)
    _assert_within_limits(states, limits)
    assert states[-1].down == pytest.approx(-altitude, abs=1e-3)
    assert not states[-1].on_ground
    assert min(s.down for s in states) >= -altitude - 0.2


def test_landing_ends_on_the_ground_at_rest(rng: np.random.Generator) -> None:
    limits = _random_limits(rng)
    # Drifting at 1.1 m/s (north and a little west), or 0.9 x a lower drawn speed limit: a
    # state within the limits, slow enough to stop before it touches down from 3 m.
    speed = min(math.sqrt(1.25), 0.9 * limits.max_speed)
    v_north, v_east = np.array([2.0, -1.0]) / math.sqrt(5.0) * speed
    altitude = float(rng.uniform(3, 40))
    moving = KinematicState(
        5.0, -3.0, -altitude, float(v_north), float(v_east), 0.0, on_ground=False
    )
    stop = stopping_point(moving, limits)
    states = _fly(moving, KinematicCommand("land", stop[0], stop[1]), limits, 120.0)
    _assert_within_limits(states, limits)
    end = states[-1]
    assert end.on_ground and end.down == 0.0
    assert (end.v_north, end.v_east, end.v_down) == (0.0, 0.0, 0.0)
    assert math.hypot(end.north - stop[0], end.east - stop[1]) < 0.2


def test_hold_at_stopping_point_does_not_turn_back(rng: np.random.Generator) -> None:
    limits = Limits()
    speed = float(rng.uniform(1.0, limits.max_speed))
    heading = float(rng.uniform(0, 2 * math.pi))
    moving = KinematicState(
        0.0, 0.0, -10.0, speed * math.cos(heading), speed * math.sin(heading), 0.0, on_ground=False
    )
    stop = stopping_point(moving, limits)
    states = _fly(moving, KinematicCommand("position", *stop), limits, 60.0)
    _assert_within_limits(states, limits)
    along = np.array([[s.north, s.east] for s in states]) @ np.array(
        [math.cos(heading), math.sin(heading)]
    )
    assert np.all(np.diff(along) >= -1e-9)  # monotone progress along the initial heading
    assert np.allclose([states[-1].north, states[-1].east], stop[:2], atol=1e-3)


def test_velocity_command_is_capped(rng: np.random.Generator) -> None:
    limits = _random_limits(rng)
    command = KinematicCommand("velocity", v_north=100.0, v_east=-100.0, v_down=-100.0)
    states = _fly(KinematicState(down=-5.0, on_ground=False), command, limits, 20.0)
    _assert_within_limits(states, limits)
    end = states[-1]
    assert math.hypot(end.v_north, end.v_east) == pytest.approx(limits.max_speed)
    assert end.v_down == pytest.approx(-limits.max_climb)


def test_idle_on_ground_is_a_fixed_point_and_idle_in_air_falls() -> None:
    limits = Limits()
    parked = KinematicState(3.0, 4.0, 0.0)
    assert step(parked, KinematicCommand("idle"), DT, limits) == parked
    states = _fly(
        KinematicState(down=-20.0, on_ground=False), KinematicCommand("idle"), limits, 5.0
    )
    assert states[-1].on_ground and states[-1].down == 0.0


def test_ground_blocks_horizontal_motion_without_climb() -> None:
    limits = Limits()
    parked = KinematicState()
    after = _fly(parked, KinematicCommand("position", 30.0, 30.0, 0.0), limits, 2.0)[-1]
    assert (after.north, after.east, after.on_ground) == (0.0, 0.0, True)
