"""Kinematic quadrotor model: a pure step function tracking position or velocity setpoints."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

__all__ = [
    "GRAVITY",
    "KinematicCommand",
    "KinematicState",
    "Limits",
    "stopping_point",
    "step",
]

GRAVITY = 9.80665  # m/s^2, free fall of a vehicle disarmed in the air

# Gains of the tracking law (see :func:`_approach_speed`).
_POSITION_GAIN = 1.5  # 1/s, speed per metre of error close to the target
_BRAKE_FRACTION = 0.4  # fraction of max_accel the braking profile plans with
_LAND_SLOW_HEIGHT = 2.0  # m, below this height the landing descent slows down
_LAND_SLOW_SPEED = 0.7  # m/s, PX4 MPC_LAND_SPEED
_YAW_RATE = math.radians(90.0)  # rad/s
_EPS = 1e-9
_PASS_BAND = 0.05  # m, distance from a position target where _no_pass may clamp the step


@dataclass(frozen=True, slots=True)
class Limits:
    """Kinematic limits of one vehicle.

    Attributes
    ----------
    max_speed : float
        Maximum horizontal speed, m/s.
    max_accel : float
        Maximum acceleration (horizontal vector and vertical), m/s^2.
    max_climb : float
        Maximum climb rate, m/s.
    max_descent : float
        Maximum descent rate, m/s.
    takeoff_altitude : float
        Default takeoff altitude above home (PX4 MIS_TAKEOFF_ALT), m.
    """

    max_speed: float = 10.0
    max_accel: float = 4.0
    max_climb: float = 3.0
    max_descent: float = 2.0
    takeoff_altitude: float = 2.5


class KinematicState(NamedTuple):
    """Position and velocity of one vehicle in its local NED frame (an immutable value).

    A named tuple rather than a frozen dataclass: the simulator makes one per vehicle per
    physics step (50 Hz), and a tuple is several times cheaper to build.

    Attributes
    ----------
    north, east, down : float
        Position, m (``down`` = 0 is the ground, negative is up).
    v_north, v_east, v_down : float
        Velocity, m/s.
    yaw : float
        Heading, rad clockwise from north.
    on_ground : bool
        True while resting on the ground.
    """

    north: float = 0.0
    east: float = 0.0
    down: float = 0.0
    v_north: float = 0.0
    v_east: float = 0.0
    v_down: float = 0.0
    yaw: float = 0.0
    on_ground: bool = True


class KinematicCommand(NamedTuple):
    """What the flight controller asks of the vehicle for the next step (an immutable value).

    Attributes
    ----------
    kind : str
        ``"idle"`` (motors off: rest on the ground or fall), ``"position"`` (track
        ``north, east, down``, with ``v_north, v_east, v_down`` as velocity feed-forward),
        ``"velocity"`` (track ``v_north, v_east, v_down``) or ``"land"`` (hold
        ``north, east`` and descend until on the ground).
    north, east, down : float
        Position target, m (local NED).
    v_north, v_east, v_down : float
        Velocity target, m/s (local NED); for ``"position"`` the feed-forward of a moving
        target (PX4 adds it to the position loop's output: 0 holds the target).
    yaw : float
        Heading target, rad; NaN keeps the current heading.
    """

    kind: str = "idle"
    north: float = 0.0
    east: float = 0.0
    down: float = 0.0
    v_north: float = 0.0
    v_east: float = 0.0
    v_down: float = 0.0
    yaw: float = math.nan


def _approach_speed(distance: float, v_max: float, accel: float) -> float:
    """Speed to command at ``distance`` from the target so that the vehicle stops on it.

    ``min(v_max, k d, sqrt(2 b d))`` with ``b = 0.4 a``: the braking profile asks for at
    most ``2 b = 0.8 a`` (at the crossover with the linear part), below the acceleration
    limit, so the accel-limited velocity follows it and does not overshoot.
    """
    brake = _BRAKE_FRACTION * accel
    return min(v_max, _POSITION_GAIN * distance, math.sqrt(2.0 * brake * distance))


def _toward(n: float, e: float, n_t: float, e_t: float, dv_max: float) -> tuple[float, float]:
    """Move the 2-vector ``(n, e)`` toward ``(n_t, e_t)`` by at most ``dv_max`` (Euclidean)."""
    dn, de = n_t - n, e_t - e
    norm = math.hypot(dn, de)
    if norm <= dv_max:
        return n_t, e_t
    s = dv_max / norm
    return n + s * dn, e + s * de


def _horizontal_velocity_target(
    state: KinematicState, command: KinematicCommand, limits: Limits
) -> tuple[float, float]:
    if command.kind == "velocity":
        vn, ve = command.v_north, command.v_east
        speed = math.hypot(vn, ve)
        if speed > limits.max_speed:
            vn, ve = vn * limits.max_speed / speed, ve * limits.max_speed / speed
        return vn, ve
    dn, de = command.north - state.north, command.east - state.east
    d = math.hypot(dn, de)
    ff_n, ff_e = command.v_north, command.v_east
    if d < _EPS:
        return _capped(ff_n, ff_e, limits.max_speed)
    speed = _approach_speed(d, limits.max_speed, limits.max_accel)
    if not (ff_n or ff_e):
        return speed * dn / d, speed * de / d
    # A moving target (PX4's position controller): velocity setpoint = feed-forward +
    # position-loop correction, capped at the speed limit.
    return _capped(ff_n + speed * dn / d, ff_e + speed * de / d, limits.max_speed)


def _capped(vn: float, ve: float, v_max: float) -> tuple[float, float]:
    """The horizontal velocity ``(vn, ve)`` scaled down to at most ``v_max``."""
    speed = math.hypot(vn, ve)
    if speed <= v_max:
        return vn, ve
    return vn * v_max / speed, ve * v_max / speed


def _vertical_velocity_target(
    state: KinematicState, command: KinematicCommand, limits: Limits
) -> float:
    if command.kind == "velocity":
        return min(max(command.v_down, -limits.max_climb), limits.max_descent)
    if command.kind == "land":
        height = -state.down
        return _LAND_SLOW_SPEED if height < _LAND_SLOW_HEIGHT else limits.max_descent
    err = command.down - state.down
    up = err < 0
    v_max = limits.max_climb if up else limits.max_descent
    speed = _approach_speed(abs(err), v_max, limits.max_accel)
    target = command.v_down + (-speed if up else speed)
    return min(max(target, -limits.max_climb), limits.max_descent)


def _step_yaw(yaw: float, target: float, dt: float) -> float:
    if math.isnan(target):
        return yaw
    diff = (target - yaw + math.pi) % (2.0 * math.pi) - math.pi
    limit = _YAW_RATE * dt
    if abs(diff) <= limit:
        return target
    return yaw + math.copysign(limit, diff)


def _is_at_rest(state: KinematicState, command: KinematicCommand) -> bool:
    """True when the step would change nothing (saves work for parked vehicles)."""
    still = state.v_north == 0.0 and state.v_east == 0.0 and state.v_down == 0.0
    if not still:
        return False
    if command.kind == "idle":
        return state.on_ground
    if command.kind == "position":
        return (
            not (command.v_north or command.v_east or command.v_down)
            and state.north == command.north
            and state.east == command.east
            and state.down == command.down
            and (math.isnan(command.yaw) or state.yaw == command.yaw)
        )
    return False


# Over 60 lines: one physics step in the order PX4's position controller applies it (docstring included);
# the helpers above hold each sub-step.
def step(
    state: KinematicState, command: KinematicCommand, dt: float, limits: Limits
) -> KinematicState:
    """Advance one vehicle by ``dt`` seconds.

    The velocity is steered toward a target velocity with the acceleration capped at
    ``max_accel`` (horizontal vector and vertical separately) and the horizontal speed,
    climb and descent rates capped by ``limits``. Position tracking commands a speed
    proportional to the error, capped so the vehicle can still stop within
    ``max_accel`` (``v <= sqrt(2 a d)``), so it converges without overshoot.

    Parameters
    ----------
    state : KinematicState
        State at the start of the step.
    command : KinematicCommand
        Setpoint held during the step.
    dt : float
        Step length, s (the simulator uses 0.02).
    limits : Limits
        Kinematic limits.

    Returns
    -------
    KinematicState
        State at the end of the step.
    """
    if dt <= 0 or _is_at_rest(state, command):
        return state
    kind = command.kind
    if kind == "idle":
        return _fall(state, dt)
    north, east, down, v_north, v_east, v_down, yaw, on_ground = state
    climbing = kind != "land" and (
        (kind == "velocity" and command.v_down < 0) or (kind == "position" and command.down < -0.01)
    )
    if on_ground and not climbing:
        # Resting on the ground: a quadrotor does not slide.
        new_yaw = _step_yaw(yaw, command.yaw, dt)
        if v_north or v_east or v_down or new_yaw != yaw:
            return KinematicState(north, east, down, 0.0, 0.0, 0.0, new_yaw, on_ground)
        return state
    dv = limits.max_accel * dt
    vn_t, ve_t = _horizontal_velocity_target(state, command, limits)
    vn, ve = _toward(v_north, v_east, vn_t, ve_t, dv)
    vd_t = _vertical_velocity_target(state, command, limits)
    vd = v_down + max(-dv, min(dv, vd_t - v_down))
    vd = min(max(vd, -limits.max_climb), limits.max_descent)
    n = north + 0.5 * (v_north + vn) * dt
    e = east + 0.5 * (v_east + ve) * dt
    d = down + 0.5 * (v_down + vd) * dt
    moving = command.v_north or command.v_east or command.v_down
    if kind == "position" and not moving:
        # Never step past a target the velocity already points at (discretisation guard;
        # it only acts within _PASS_BAND of the target, where most steps never are).
        if abs(n - command.north) < _PASS_BAND:
            n, vn = _no_pass(north, n, command.north, vn)
        if abs(e - command.east) < _PASS_BAND:
            e, ve = _no_pass(east, e, command.east, ve)
        if abs(d - command.down) < _PASS_BAND:
            d, vd = _no_pass(down, d, command.down, vd)
    if d >= 0.0:
        return KinematicState(n, e, 0.0, 0.0, 0.0, 0.0, _step_yaw(yaw, command.yaw, dt), True)
    return KinematicState(n, e, d, vn, ve, vd, _step_yaw(yaw, command.yaw, dt), False)


def _no_pass(before: float, after: float, target: float, v: float) -> tuple[float, float]:
    """Clamp one axis on the target if the step crossed it while the velocity is small."""
    crossed = (before - target) * (after - target) < 0.0
    if crossed and abs(after - target) < _PASS_BAND:
        return target, 0.0 if abs(v) < 0.5 else v
    if abs(after - target) < 1e-4 and abs(v) < 1e-3:
        return target, 0.0
    return after, v


def _fall(state: KinematicState, dt: float) -> KinematicState:
    """Motors off: rest on the ground, or fall under gravity keeping horizontal speed."""
    if state.on_ground:
        return state._replace(v_north=0.0, v_east=0.0, v_down=0.0)
    vd = state.v_down + GRAVITY * dt
    down = state.down + 0.5 * (state.v_down + vd) * dt
    north = state.north + state.v_north * dt
    east = state.east + state.v_east * dt
    if down >= 0.0:
        return KinematicState(north, east, 0.0, 0.0, 0.0, 0.0, state.yaw, True)
    return KinematicState(north, east, down, state.v_north, state.v_east, vd, state.yaw, False)


def stopping_point(state: KinematicState, limits: Limits) -> tuple[float, float, float]:
    """Where the vehicle comes to rest braking at ``max_accel``: ``p + v |v| / (2 a)`` per axis group.

    Returns
    -------
    tuple of float
        ``(north, east, down)``, m; ``down`` is clamped to the ground (<= 0).
    """
    a = 2.0 * _BRAKE_FRACTION * limits.max_accel
    speed = math.hypot(state.v_north, state.v_east)
    north = state.north + state.v_north * speed / (2.0 * a)
    east = state.east + state.v_east * speed / (2.0 * a)
    down = min(0.0, state.down + state.v_down * abs(state.v_down) / (2.0 * a))
    return north, east, down
