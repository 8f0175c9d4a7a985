"""The fleet's reference motion: speed- and acceleration-limited paths to each vehicle's goal, kept apart.

Every vehicle follows a reference trajectory (position and velocity, mission frame, one altitude
band) that the ground station streams as position setpoints with velocity feed-forward. The
reference of each vehicle steers toward its goal at most ``max_speed``, changes its velocity by at
most ``max_accel`` per second and brakes so that it stops on the goal; a vehicle whose goal changes
before it arrives carries its speed into the new leg, so a fleet that is replanned ahead of its
arrivals never stops.

Separation (buffered Voronoi cells, Zhou, Wang, Bandyopadhyay and Schwager, RA-L 2017): at every
step each reference moves inside its own Voronoi cell of the fleet's reference positions, shrunk by
half the separation radius. Two such cells are disjoint and at least the radius apart, and each
step is a straight segment inside one cell, so two references are never closer than the radius
(provided they start that far apart). Only pairs that can meet within a step constrain each other
(the other half-planes are far from the reference), so a step costs O(N log N). The velocity
toward a neighbour's half-plane is limited to what can stop before it, so the constraint seldom
has to act on the position; a vehicle blocked head-on slides to its right (the paper's right-hand
rule), which breaks the symmetric deadlock of two vehicles swapping places.

Everything here is pure and vectorised over the fleet: :func:`rollout` is what ``ecfleet
simulate`` flies and what the mission streams, so both move the same way.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.paths import PathPlanner

__all__ = [
    "AT_REST",
    "SAMPLE_STEP",
    "SETTLE_TIME",
    "Fence",
    "FleetMotion",
    "MotionLimits",
    "Trajectory",
    "area_motion",
    "braking_distance",
    "fence_of",
    "rollout",
    "step",
]

# Sample step of the trajectories, s: the ground station's setpoint period (20 Hz), so the
# stream plays back a sample per setpoint.
SAMPLE_STEP = 0.05
# Seconds after its reference stops by which a vehicle has settled on it. ``ecfleet simulate``
# flies each leg this much longer, reading on the way; a mission feeds the estimate the readings
# taken up to then, and not those of a vehicle hovering there until its next leg.
SETTLE_TIME = 1.0
# A reference slower than this (m/s) has come to rest: its vehicle hovers there.
AT_REST = 0.1
# Fraction of max_accel the reference brakes and turns with: the vehicle's position loop keeps
# the rest to correct its tracking error.
_ACCEL_MARGIN = 0.9
# A reference this close to its goal (m), and slow enough to stop in one step, is put on it.
# References keep this multiple of the separation apart: the margin covers the vehicles'
# tracking error (a vehicle may lag or lead its reference by a metre in a turn at 10 m/s).
TRACKING_MARGIN = 1.2
_SNAP_DISTANCE = 0.05
# Below this fraction of its unconstrained speed a vehicle held by a neighbour turns right.
_BLOCKED = 0.2


@dataclass(frozen=True)
class MotionLimits:
    """What the references obey.

    Attributes
    ----------
    max_speed : float
        Horizontal speed limit, m/s (> 0).
    max_accel : float
        Horizontal acceleration limit, m/s^2 (> 0).
    separation : float
        Smallest horizontal distance between two references, m (0 turns separation off).
    """

    max_speed: float
    max_accel: float
    separation: float = 0.0

    @property
    def accel(self) -> float:
        """The acceleration the reference plans with, m/s^2 (a margin below the limit)."""
        return _ACCEL_MARGIN * self.max_accel


@dataclass(frozen=True, eq=False)
class Fence:
    """A convex area the references stay in: ``normals @ x <= offsets`` (one row per edge).

    Attributes
    ----------
    normals : array of shape (E, 2)
        Outward unit normals of the edges.
    offsets : array of shape (E,)
    """

    normals: NDArray[np.float64]
    offsets: NDArray[np.float64]


def fence_of(vertices: NDArray[np.float64]) -> Fence:
    """The :class:`Fence` of a convex polygon (vertices (k, 2), counter-clockwise in [north, east])."""
    v = np.asarray(vertices, dtype=np.float64)
    e = np.roll(v, -1, axis=0) - v
    n = np.column_stack([e[:, 1], -e[:, 0]])  # outward for counter-clockwise vertices
    n /= np.linalg.norm(n, axis=1)[:, None]
    return Fence(n, np.einsum("ij,ij->i", n, v))


# Half-planes of single references: owner (C,), outward unit normal (C, 2), offset (C,).
Walls = tuple[NDArray[np.intp], NDArray[np.float64], NDArray[np.float64]]


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Sampled reference trajectories of a fleet.

    Attributes
    ----------
    times : array of shape (T,)
        Sample times, s (the first is the start state).
    positions : array of shape (T, N, 2)
        Reference positions, [north, east] m.
    velocities : array of shape (T, N, 2)
        Reference velocities, m/s.
    """

    times: NDArray[np.float64]
    positions: NDArray[np.float64]
    velocities: NDArray[np.float64]

    def rest_time(self) -> float:
        """Time from which every reference is at rest (slower than :data:`AT_REST`), s.

        A neighbour-held reference may creep on at a few mm/s to the trajectory's end.
        """
        speed = np.sqrt(np.einsum("tnj,tnj->tn", self.velocities, self.velocities))
        moving = np.flatnonzero(speed.max(axis=1) > AT_REST)
        if not moving.size:
            return float(self.times[0])
        return float(self.times[min(int(moving[-1]) + 1, self.times.size - 1)])

    def at(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Positions and velocities (each (N, 2)) at time ``t``, linear between samples.

        Before the first sample: the first; after the last: the last position at rest.
        """
        times = self.times
        if t >= times[-1]:
            return self.positions[-1].copy(), np.zeros_like(self.velocities[-1])
        k = int(np.searchsorted(times, t, side="right")) - 1
        if k < 0:
            return self.positions[0].copy(), self.velocities[0].copy()
        f = (t - times[k]) / (times[k + 1] - times[k])
        p = self.positions[k] + f * (self.positions[k + 1] - self.positions[k])
        v = self.velocities[k] + f * (self.velocities[k + 1] - self.velocities[k])
        return p, v


def braking_distance(velocities: NDArray[np.float64], limits: MotionLimits) -> NDArray[np.float64]:
    """Distance each reference needs to stop, m, shape (N,), from velocities (N, 2)."""
    speed2 = np.einsum("ij,ij->i", velocities, velocities)
    return speed2 / (2.0 * limits.accel)


def step(
    p: NDArray[np.float64],
    v: NDArray[np.float64],
    goals: NDArray[np.float64],
    dt: float,
    limits: MotionLimits,
    fence: Fence | None = None,
    through: NDArray[np.float64] | None = None,
    walls: Walls | None = None,
    lead: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Advance every reference by ``dt`` seconds toward its goal.

    Parameters
    ----------
    p, v : arrays of shape (N, 2)
        Reference positions (m) and velocities (m/s); at least ``limits.separation`` apart.
    goals : array of shape (N, 2)
        Where each reference should come to rest.
    dt : float
        Step, s (> 0).
    limits : MotionLimits
    fence : Fence, optional
        A convex area every reference stays in (it brakes before an edge as before a
        neighbour's buffer).
    through : array of shape (N,), optional
        Speed each reference may still have on reaching its goal, m/s (a waypoint it turns
        at, see :func:`rollout`'s ``paths``); None: every reference stops on its goal.
        With ``lead`` (N,), m: the speed it may have ``lead`` short of its goal (where its
        turn begins).
    walls : (owner, normals, offsets), optional
        Half-planes of single references (``normals[c] @ p[owner[c]] <= offsets[c]``, the
        walls of a non-convex area it heads for), braked for as the fence's.

    Returns
    -------
    p, v : arrays of shape (N, 2)
        The new positions and velocities; still at least ``limits.separation`` apart.
    """
    accel = limits.accel
    delta = goals - p
    dist = np.sqrt(np.einsum("ij,ij->i", delta, delta))
    # The braking profile of these steps (each moves by its new velocity times dt): the largest
    # speed from which braking by accel * dt per step stops on the goal, about sqrt(2 a d).
    half = 0.5 * accel * dt
    if through is None:
        speed = np.minimum(limits.max_speed, np.sqrt(half * half + 2.0 * accel * dist) - half)
    else:
        ahead = dist if lead is None else np.maximum(dist - lead, 0.0)
        reach = half * half + 2.0 * accel * ahead + through * through
        speed = np.minimum(limits.max_speed, np.sqrt(reach) - half)
    unit = np.divide(delta, dist[:, None], out=np.zeros_like(delta), where=dist[:, None] > 0.0)
    wanted = unit * speed[:, None]
    pairs = _close_pairs(p, limits, dt) if limits.separation > 0.0 else None
    planes = _constraints(p, pairs, limits, fence, walls)
    if planes is not None:
        wanted = _yield(p, wanted, planes, limits, dt, v)
    change = wanted - v
    if through is None:
        norm = np.sqrt(np.einsum("ij,ij->i", change, change))
        scale = np.minimum(1.0, accel * dt / np.maximum(norm, 1e-300))
        new_v = v + change * scale[:, None]
    else:
        new_v = v + _turn_first(change, unit, accel * dt)
        # Moving away from its waypoint and against the velocity it wants (its goal moved
        # behind it), a reference brakes straight, then heads for it: it reverses no later
        # than by turning first, and it stays on the ray its walls are looked for along
        # (turning first swung one sideways into a wall it had not braked for, and the
        # vehicle following it went past it). A reference moving across the way to its
        # waypoint as it wants to (a slide round a neighbour's buffer, or the first step of a
        # turn from rest, at right angles to the waypoint) is not braked: braking it stopped
        # it every other step, and it stood still 16 m from its goal.
        away = (np.einsum("ij,ij->i", v, unit) < 0.0) & (np.einsum("ij,ij->i", v, wanted) < 0.0)
        if np.any(away):
            speed = np.sqrt(np.einsum("ij,ij->i", v[away], v[away]))
            new_v[away] = v[away] * (1.0 - np.minimum(1.0, accel * dt / speed))[:, None]
    if planes is not None:
        # The acceleration limit shares the braking with the turn: the approach to a plane
        # must still stay on its braking profile, whatever the turn asks. Along the in-area
        # paths of a non-convex area the braking comes first and the turn gets what is left.
        held = _yield(p, new_v, planes, limits, dt, v, turn=False)
        if through is not None:
            fitted = _braking_first(v, new_v, held, accel * dt, unit)
            # Fitting the turn back in can give speed back toward another plane (the second
            # wall of a corner): cap again.
            if fitted is not held:
                held = _yield(p, fitted, planes, limits, dt, v, turn=False)
        new_v = held
    new_p = p + new_v * dt
    if planes is not None:
        new_p, new_v = _inside(p, new_p, new_v, planes, dt)
    # Stopping from below accel * dt in one step stays within the acceleration limit.
    slow = np.einsum("ij,ij->i", v, v) <= (accel * dt) ** 2
    snap = (np.linalg.norm(goals - new_p, axis=1) < _SNAP_DISTANCE) & slow
    if pairs is not None and pairs.size:
        # Snap only where no neighbour constrains: the goal may sit inside a buffer.
        snap &= ~np.isin(np.arange(p.shape[0]), pairs)
    if fence is not None:
        # Nor onto a goal beyond the fence (the stopping tail's, of a reference braking along
        # an edge, lies just outside it).
        snap &= np.all(goals @ fence.normals.T <= fence.offsets, axis=1)
    if through is not None:
        snap &= through == 0.0  # a waypoint turned at is passed, not stopped on
    new_p[snap], new_v[snap] = goals[snap], 0.0
    return new_p, new_v


def _braking_first(
    v: NDArray[np.float64],
    free: NDArray[np.float64],
    held: NDArray[np.float64],
    budget: float,
    unit: NDArray[np.float64],
) -> NDArray[np.float64]:
    """New velocities (N, 2) that keep the planes' braking and fit the rest in ``budget``.

    ``free`` (N, 2) is the step's velocity within the acceleration limit from ``v``; ``held``
    is ``free`` with its approach to the half-planes capped. Where the cap added braking, the
    change ``held - v`` can exceed ``budget`` (m/s per step): a turn that spent the budget
    and a wall's braking on top asked for 4.5 m/s^2 (1.25 x the planned 0.9 x 4), more than
    the vehicle's 4 m/s^2, so it ran past its reference at the wall. The braking (the change
    along the direction the cap removed speed in) is kept whole and the rest of the change
    fitted in what is left, braking for the turn ahead first (:func:`_turn_first`; ``unit``
    (N, 2) is the direction to each waypoint). Braking alone beyond the budget is kept too:
    the planes come first.
    """
    extra = held - free
    size = np.sqrt(np.einsum("ij,ij->i", extra, extra))
    change = held - v
    over = (size > 0.0) & (np.einsum("ij,ij->i", change, change) > budget * budget)
    if not np.any(over):
        return held
    out = held.copy()
    u = extra[over] / size[over, None]
    c = change[over]
    along = np.einsum("ij,ij->i", c, u)
    keep = along[:, None] * u
    rest = c - keep
    left = np.sqrt(np.maximum(budget * budget - along * along, 0.0))
    out[over] = v[over] + keep + _turn_first(rest, unit[over], left)
    return out


def rollout(
    p: NDArray[np.float64],
    v: NDArray[np.float64],
    goals: NDArray[np.float64],
    t0: float,
    horizon: float,
    dt: float,
    limits: MotionLimits,
    *,
    fence: Fence | None = None,
    paths: PathPlanner | None = None,
    stop: bool = True,
    until_rest: bool = False,
) -> Trajectory:
    """Fly every reference toward its goal for ``horizon`` seconds, then (``stop``) bring it to rest.

    The stopping tail keeps the references apart too, so a trajectory that is not replaced in
    time ends with the fleet at rest, separated, wherever it was heading.

    On a non-convex domain (``paths``) each reference follows its shortest in-area path to its
    goal (:class:`~ecfleet.coverage.paths.PathPlanner`) from waypoint to waypoint: it turns at
    a waypoint at the speed that keeps its corner cut within half the waypoint's clearance,
    brakes for the turns ahead as for its goal, and moves on to the next waypoint once it is
    within its turn's reach of the waypoint or has passed it; one whose goal moved behind it
    stops straight before it heads back, braking for the walls on its way. A step that would
    leave the area (a reference pushed off its path by a neighbour) ends at the area instead,
    and the reference's path is planned again from where it is.

    Parameters
    ----------
    p, v : arrays of shape (N, 2)
        Start state at time ``t0`` (s).
    goals : array of shape (N, 2)
    horizon : float
        Seconds flown toward the goals (>= 0).
    dt : float
        Sample step, s (> 0).
    limits : MotionLimits
    fence : Fence, optional
        The area the references stay in (see :func:`step`).
    paths : PathPlanner, optional
        The in-area paths of a non-convex domain, which every reference stays in (then
        ``fence`` is not used); on a convex domain the legs are straight, as without it.
    stop : bool
        Append the braking tail (goals moved to each vehicle's stopping point).
    until_rest : bool
        End as soon as every reference is at rest (on its goal, or held by a neighbour).

    Returns
    -------
    Trajectory
        ``T = 1 + ceil(horizon / dt)`` samples, plus the tail's until every reference is at rest.
    """
    if paths is not None and not paths.domain.is_convex:
        return _rollout_paths(p, v, goals, t0, horizon, dt, limits, paths, stop, until_rest)
    aims = [goals]

    def advance(p: NDArray[np.float64], v: NDArray[np.float64]) -> tuple[Any, Any]:
        return step(p, v, aims[0], dt, limits, fence)

    def brake(p: NDArray[np.float64], v: NDArray[np.float64]) -> None:
        aims[0] = p + v * (np.linalg.norm(v, axis=1) / (2.0 * limits.accel))[:, None]

    tail = int(np.ceil(limits.max_speed / (limits.accel * dt))) + 2
    return _flown(advance, p, v, t0, horizon, dt, brake if stop else None, tail, until_rest)


def _flown(
    advance: Callable[[NDArray[np.float64], NDArray[np.float64]], tuple[Any, Any]],
    p: NDArray[np.float64],
    v: NDArray[np.float64],
    t0: float,
    horizon: float,
    dt: float,
    brake: Callable[[NDArray[np.float64], NDArray[np.float64]], None] | None,
    tail: int,
    until_rest: bool,
) -> Trajectory:
    """The samples of ``advance`` (one ``dt`` step) over ``horizon``, then its braking tail.

    ``brake(p, v)`` (None: no tail) turns ``advance`` toward stopping, for at most ``tail``
    more steps; a reference still moving after them (sliding along a buffer) is stopped
    where it is.
    """
    times, ps, vs = [t0], [p.copy()], [v.copy()]
    t = t0

    def sample(p: NDArray[np.float64], v: NDArray[np.float64]) -> None:
        nonlocal t
        t += dt
        times.append(t)
        ps.append(p)
        vs.append(v)

    for _ in range(int(np.ceil(horizon / dt - 1e-9))):
        p, v = advance(p, v)
        sample(p, v)
        if until_rest and not np.any(v):
            break
    if brake is not None:
        brake(p, v)
        for _ in range(tail):
            if not np.any(v):
                break
            p, v = advance(p, v)
            sample(p, v)
        if np.any(v):  # a reference still sliding along a buffer: stop it where it is
            times.append(t + dt)
            ps.append(p)
            vs.append(np.zeros_like(v))
    return Trajectory(np.array(times), np.array(ps), np.array(vs))


def _turn_first(
    change: NDArray[np.float64], unit: NDArray[np.float64], budget: float
) -> NDArray[np.float64]:
    """Velocity changes (N, 2) within ``budget`` (m/s): braking, then the turn, then speeding up.

    Past a waypoint the reference turns toward the new segment (``unit``, (N, 2)) before it
    speeds up along it: scaling the whole change instead would spend most of the budget on
    speeding up and carry the reference wide of the corner. Braking along ``unit`` (to stop
    on the goal, or for the next turn) comes first of all. Where ``unit`` is zero (on the
    goal) the whole change is scaled to the budget.
    """
    along = np.einsum("ij,ij->i", change, unit)
    across = change - along[:, None] * unit
    brake = np.maximum(np.minimum(along, 0.0), -budget)
    left = np.sqrt(np.maximum(budget * budget - brake * brake, 0.0))
    size = np.sqrt(np.einsum("ij,ij->i", across, across))
    across *= np.minimum(1.0, left / np.maximum(size, 1e-300))[:, None]
    left = np.sqrt(np.maximum(left * left - np.einsum("ij,ij->i", across, across), 0.0))
    speed_up = np.clip(np.maximum(along, 0.0), 0.0, left)
    return across + (brake + speed_up)[:, None] * unit


def _rollout_paths(
    p: NDArray[np.float64],
    v: NDArray[np.float64],
    goals: NDArray[np.float64],
    t0: float,
    horizon: float,
    dt: float,
    limits: MotionLimits,
    paths: PathPlanner,
    stop: bool,
    until_rest: bool,
) -> Trajectory:
    """:func:`rollout` along the in-area paths of a non-convex domain (see its ``paths``)."""
    p, v = _into_area(p, v, paths)
    routes = _Routes(paths, limits, p, np.asarray(goals, dtype=np.float64))
    wall = paths.domain.edges
    edges = wall[:, 0], wall[:, 1]
    # A wall farther than this cannot cap the speed yet (see _yield): its plane would not bind.
    reach = _wall_reach(np.array([limits.max_speed]), limits, dt)

    def advance(p: NDArray[np.float64], v: NDArray[np.float64]) -> tuple[Any, Any]:
        waypoints, through, lead = routes.targets()
        ray = _along_ray(p, v, waypoints, through, lead, limits, dt)
        walls = _walls_ahead(p, v, edges, np.minimum(reach, ray))
        new_p, new_v = step(p, v, waypoints, dt, limits, None, through, walls, lead)
        new_p, new_v, held = _kept_inside(paths, p, new_p, new_v, dt, limits.separation)
        routes.advance(new_p, new_v, held)
        return new_p, new_v

    def brake(p: NDArray[np.float64], v: NDArray[np.float64]) -> None:
        routes.stop_within(p, braking_distance(v, limits))

    # Turns on the way may slow the braking: more steps than a straight stop needs.
    tail = 2 * int(np.ceil(limits.max_speed / (limits.accel * dt))) + 2
    return _flown(advance, p, v, t0, horizon, dt, brake if stop else None, tail, until_rest)


def _along_ray(
    p: NDArray[np.float64],
    v: NDArray[np.float64],
    waypoints: NDArray[np.float64],
    through: NDArray[np.float64],
    lead: NDArray[np.float64],
    limits: MotionLimits,
    dt: float,
) -> NDArray[np.float64]:
    """How far each reference may still fly along its velocity's ray, m, shape (N,).

    To its waypoint (N, 2) if it heads for it and can slow to its turn speed ``through``
    ((N,), m/s) ``lead`` ((N,), m) short of it: there it turns away. Otherwise it flies on
    past the waypoint until it has stopped, so as far as a wall's plane needs to stop it
    (:func:`_wall_reach`): a reference whose goal was moved behind it at 10 m/s, 5 m away,
    counted only the walls within those 5 m, met the wall ahead of it too late and braked
    at 22-41 m/s^2 for a step, which the vehicle following it could not.
    """
    gap = waypoints - p
    ahead = np.sqrt(np.einsum("ij,ij->i", gap, gap))
    speed2 = np.einsum("ij,ij->i", v, v)
    turn_room = np.maximum(ahead - lead, 0.0)
    # Against the vehicle's whole acceleration: a reference on its braking profile to the
    # waypoint (planned with accel, 0.9 x that) must count as making it.
    turns = (np.einsum("ij,ij->i", v, gap) > 0.0) & (
        speed2 <= through * through + 2.0 * limits.max_accel * turn_room
    )
    stopping = _wall_reach(np.sqrt(speed2), limits, dt)
    return np.where(turns, ahead, np.maximum(ahead, stopping))


def _wall_reach(speed: NDArray[np.float64], limits: MotionLimits, dt: float) -> NDArray[np.float64]:
    """Distance (m, shape of ``speed``, m/s) within which a wall's plane can cap that speed.

    The plane brakes at 0.8 x accel (its braking profile, see :func:`_constraints`) from a
    margin of a step at up to ``max_speed`` (see :func:`_yield`); one more such step covers the
    step flown before the wall is looked for again, and another the slack. Counted later, the
    plane's cap starts below the reference's speed.
    """
    return speed * speed / (1.6 * limits.accel) + 3.0 * limits.max_speed * dt


def _walls_ahead(
    p: NDArray[np.float64],
    v: NDArray[np.float64],
    edges: tuple[NDArray[np.float64], NDArray[np.float64]],
    reach: NDArray[np.float64],
) -> Walls:
    """The walls each reference heads across within ``reach`` (N,), as tangent half-planes.

    A wall counts when the ray of the reference's velocity ``v`` (N, 2) crosses it within
    ``reach`` (m: the braking reach, and no farther than the waypoint the reference flies
    to if it can turn there, where its path turns away with a corner cut kept within half
    the path's clearance, see :func:`_along_ray`), or when the ray of its slide along a wall
    so crossed does; its nearest point is then within ``reach`` too. The half-plane through
    that point facing the reference holds the reference, and the wall's side of it is where
    the reference would meet the wall. Every such wall counts, not only the nearest: a
    hole's edge the reference heads for while a wall it flies along is nearer would
    otherwise appear only when it became the nearest, too late to brake for within the
    acceleration limit. A wall it passes beside (a hole's corner, a wall it flies along)
    does not: it is no obstacle, and its half-plane would brake the reference hard for
    nothing (64 m/s^2 for one step, 7 m below a corner at 10 m/s). A reference at rest
    heads for no wall; every step is still held in the area (:func:`_kept_inside`).
    """
    a, b = edges
    ab = b - a  # (E, 2)
    span = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    f = np.clip(np.einsum("nej,ej->ne", p[:, None, :] - a[None], ab) / span, 0.0, 1.0)
    q = a[None] + f[..., None] * ab[None]  # (N, E, 2) nearest point of each edge
    gap = q - p[:, None, :]
    d2 = np.einsum("nej,nej->ne", gap, gap)
    across = _heading_across(p, v, a, ab, reach)
    # Braking for a wall it heads across leaves the reference sliding along that wall: the
    # walls its slide heads across count too (into a corner, the second wall was met only
    # as the slide reached it, and the reference stopped on it at 88 m/s^2).
    first, wall = np.nonzero(across)
    if first.size:
        along = ab[wall] / np.sqrt(span[wall])[:, None]
        slide = along * np.einsum("ij,ij->i", v[first], along)[:, None]
        slides = _heading_across(p[first], slide, a, ab, reach[first])
        np.logical_or.at(across, first, slides)
    owner, e = np.nonzero(across)
    dist = np.sqrt(d2[owner, e])
    nearest = q[owner, e]
    outward = np.column_stack([ab[e, 1], -ab[e, 0]]) / np.sqrt(span[e])[:, None]
    normal = np.where(
        (dist > 0.0)[:, None], gap[owner, e] / np.maximum(dist, 1e-300)[:, None], outward
    )
    return owner.astype(np.intp), normal, np.einsum("ij,ij->i", normal, nearest)


def _heading_across(
    p: NDArray[np.float64],
    v: NDArray[np.float64],
    a: NDArray[np.float64],
    ab: NDArray[np.float64],
    reach: NDArray[np.float64],
) -> NDArray[np.bool_]:
    """(N, E): whether the ray ``p + t v`` of each reference crosses wall ``a + s ab``.

    Only a crossing within ``reach`` (N,), m, along the ray counts.
    """
    cross = v[:, None, 0] * ab[None, :, 1] - v[:, None, 1] * ab[None, :, 0]  # v x ab
    w = a[None] - p[:, None, :]  # (N, E, 2)
    safe = np.where(np.abs(cross) > 1e-300, cross, np.inf)
    t = (w[..., 0] * ab[None, :, 1] - w[..., 1] * ab[None, :, 0]) / safe  # w x ab / v x ab
    s = (w[..., 0] * v[:, None, 1] - w[..., 1] * v[:, None, 0]) / safe  # w x v / v x ab
    ahead = t * np.sqrt(np.einsum("ij,ij->i", v, v))[:, None]  # distance to the crossing, m
    return (t >= 0.0) & (ahead <= reach[:, None]) & (s >= 0.0) & (s <= 1.0) & np.isfinite(safe)


def _into_area(
    p: NDArray[np.float64], v: NDArray[np.float64], paths: PathPlanner
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Start states moved onto the domain (a vehicle measured just outside), outward speed removed."""
    q = paths.inside(p)
    out = q - p
    gap = np.sqrt(np.einsum("ij,ij->i", out, out))
    v = v.copy()
    moved = gap > 0.0
    if np.any(moved):
        n = -out[moved] / gap[moved, None]  # outward
        v[moved] -= np.maximum(np.einsum("ij,ij->i", v[moved], n), 0.0)[:, None] * n
    return q, v


def _kept_inside(
    paths: PathPlanner,
    p: NDArray[np.float64],
    new_p: NDArray[np.float64],
    new_v: NDArray[np.float64],
    dt: float,
    separation: float = 0.0,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """Steps ``p -> new_p`` that would leave the domain end on it instead (or where they began).

    The guarantee behind the paths' corner speeds (``p`` is on the domain, see
    :meth:`PathPlanner.inside`); returns which references it held. A step moved onto the
    domain may leave the reference's buffered cell: one that comes closer than
    ``separation`` (m) to another reference ends where it began, inside its cell.
    """
    domain = paths.domain
    held = ~domain.covers_segments(p, new_p)
    if np.any(held):
        new_p, new_v = new_p.copy(), new_v.copy()
        q = paths.inside(new_p[held])
        stuck = ~domain.covers_segments(p[held], q)
        q[stuck] = p[held][stuck]
        new_p[held] = q
        if separation > 0.0:
            for i in np.flatnonzero(held):
                gap = np.hypot(*(new_p - new_p[i]).T)
                gap[i] = np.inf
                if gap.min() < separation:
                    new_p[i] = p[i]
        new_v[held] = (new_p[held] - p[held]) / dt
    return new_p, new_v, held


class _Routes:
    """Each reference's path to its goal and the waypoint it flies to, as padded arrays.

    Per waypoint ``j`` of a path: the speed the reference may have on reaching it
    (``arrive``: the turn's speed, or less if the turns and the goal after it need braking),
    the turn's planned radius and ``tan(turn / 2)``, and the direction of the segment that
    ends on it.
    """

    def __init__(
        self,
        planner: PathPlanner,
        limits: MotionLimits,
        p: NDArray[np.float64],
        goals: NDArray[np.float64],
    ) -> None:
        self.planner, self.accel = planner, limits.accel
        self.goals = goals.copy()
        self.paths = planner.paths(p, goals)
        self.goals = np.array([r[-1] for r in self.paths]).reshape(-1, 2)
        self.k = np.ones(len(self.paths), dtype=np.intp)
        # A reference this far off its path's segment has been pushed: its path is planned again.
        self.off_path = max(planner.clearance, 1e-6 * max(planner.domain.diameter, 1.0))
        self._data: list[tuple[NDArray[np.float64], ...]] = []
        self.waypoints: NDArray[np.float64] = np.zeros((0, 0, 2))
        self._pack()

    def _pack(self, rows: Any = None) -> None:
        """The padded arrays of every path, the corners of ``rows`` (default all) worked out anew."""
        count = len(self.paths)
        if rows is None:
            self._data = [self._corners(r) for r in self.paths]
        else:
            for i in rows:
                self._data[i] = self._corners(self.paths[i])
        m = max(r.shape[0] for r in self.paths) if count else 2
        if rows is None or m > self.waypoints.shape[1]:
            rows = range(count)
            self.waypoints = np.zeros((count, m, 2))
            self.arrive = np.zeros((count, m))
            self.radius = np.zeros((count, m))
            self.tan_half = np.zeros((count, m))
            self.incoming = np.zeros((count, m, 2))
        self.last = np.array([r.shape[0] - 1 for r in self.paths], dtype=np.intp)
        for i in rows:
            w, arrive, radius, tan_half, incoming = self._data[i]
            n = w.shape[0]
            self.waypoints[i, :n], self.waypoints[i, n:] = w, w[-1]
            self.arrive[i], self.radius[i], self.tan_half[i] = 0.0, 0.0, 0.0
            self.arrive[i, :n], self.radius[i, :n], self.tan_half[i, :n] = arrive, radius, tan_half
            self.incoming[i, :n] = incoming

    def _corners(self, route: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
        """Waypoints (m, 2), arrival speeds, turn radii, tan(turn / 2) and incoming directions."""
        m = route.shape[0]
        seg = np.diff(route, axis=0)
        length = np.sqrt(np.einsum("ij,ij->i", seg, seg))
        unit = seg / np.maximum(length, 1e-300)[:, None]
        incoming = np.vstack([unit[:1], unit])
        radius, tan_half = np.zeros(m), np.zeros(m)
        turn_speed = np.zeros(m)
        if m > 2:
            cos = np.clip(np.einsum("ij,ij->i", unit[:-1], unit[1:]), -1.0, 1.0)
            half = 0.5 * np.arccos(cos)
            tan_half[1:-1] = np.tan(half)
            # The corner is cut by at most half the waypoint's room to the walls (a fillet of
            # radius R cuts R (sec(half) - 1)), and the fillet fits in half of each segment.
            boundary = self.planner.domain.polygon.boundary
            walls = shapely.distance(boundary, shapely.points(route[1:-1]))
            room = np.minimum(self.planner.clearance, walls)
            secant = 1.0 / np.maximum(np.cos(half), 1e-12) - 1.0
            cut = 0.5 * room / np.maximum(secant, 1e-12)
            fit = 0.5 * np.minimum(length[:-1], length[1:]) / np.maximum(tan_half[1:-1], 1e-12)
            radius[1:-1] = np.minimum(cut, fit)
            turn_speed[1:-1] = np.sqrt(self.accel * radius[1:-1])
        arrive = np.zeros(m)
        lead = radius * tan_half  # where each turn begins, short of its waypoint
        for j in range(m - 2, 0, -1):  # brake for every turn ahead and for the goal
            gap = max(length[j] - lead[j + 1], 0.0)
            arrive[j] = min(turn_speed[j], np.sqrt(arrive[j + 1] ** 2 + 2 * self.accel * gap))
        return route, arrive, radius, tan_half, incoming

    def targets(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """The waypoint (N, 2) each reference flies to, its speed where its turn there begins
        (N,) and how far short of the waypoint that is (N,), m."""
        rows = np.arange(self.k.size)
        k = self.k
        lead = self.radius[rows, k] * self.tan_half[rows, k]
        return self.waypoints[rows, k], self.arrive[rows, k], lead

    def advance(
        self, p: NDArray[np.float64], v: NDArray[np.float64], held: NDArray[np.bool_]
    ) -> None:
        """Move on past the waypoints reached or passed; plan again for the references pushed off."""
        rows = np.arange(self.k.size)
        speed2 = np.einsum("ij,ij->i", v, v)
        for _ in range(4):  # short segments: several waypoints in one step
            k = self.k
            going = k < self.last
            if not np.any(going):
                break
            w = self.waypoints[rows, k]
            off = p - w
            reach = np.minimum(speed2 / self.accel, self.radius[rows, k]) * self.tan_half[rows, k]
            near = np.einsum("ij,ij->i", off, off) <= np.maximum(reach, _SNAP_DISTANCE) ** 2
            passed = np.einsum("ij,ij->i", off, self.incoming[rows, k]) >= 0.0
            turn = going & (near | passed)
            if not np.any(turn):
                break
            self.k = k + turn
        # Off the path: far from the segment flown and from the one before (a turn begins
        # short of its waypoint, on the segment before).
        a = self.waypoints[rows, self.k - 1]
        b = self.waypoints[rows, self.k]
        before = self.waypoints[rows, np.maximum(self.k - 2, 0)]
        off = np.minimum(_segment_distance(p, a, b), _segment_distance(p, before, a))
        pushed = held | (off > self.off_path)
        if np.any(pushed):
            rows = np.flatnonzero(pushed)
            for i, route in zip(rows, self.planner.paths(p[rows], self.goals[rows]), strict=True):
                self.paths[i] = route
                self.k[i] = 1
            self._pack(rows)

    def stop_within(self, p: NDArray[np.float64], distance: NDArray[np.float64]) -> None:
        """End every path ``distance[i]`` along it from ``p[i]`` (the stopping tail's goals)."""
        for i in range(self.k.size):
            ahead = np.vstack([p[i], self.paths[i][self.k[i] :]])
            seg = np.diff(ahead, axis=0)
            length = np.sqrt(np.einsum("ij,ij->i", seg, seg))
            along = np.concatenate([[0.0], np.cumsum(length)])
            if distance[i] >= along[-1]:
                continue  # the goal is within the braking distance: it stays the goal
            j = int(np.searchsorted(along, distance[i], side="right"))  # along[j-1] <= d < along[j]
            f = (distance[i] - along[j - 1]) / max(length[j - 1], 1e-300)
            end = ahead[j - 1] + f * seg[j - 1]
            self.paths[i] = np.vstack([ahead[:j], end])
            self.k[i] = 1
            self.goals[i] = end
        self._pack()


def _segment_distance(
    p: NDArray[np.float64], a: NDArray[np.float64], b: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Distance (N,) of each point ``p[i]`` to the segment ``a[i] -> b[i]`` (arrays (N, 2))."""
    ab = b - a
    span = np.einsum("ij,ij->i", ab, ab)
    f = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(span, 1e-300), 0.0, 1.0)
    gap = p - (a + f[:, None] * ab)
    return np.sqrt(np.einsum("ij,ij->i", gap, gap))


def _close_pairs(p: NDArray[np.float64], limits: MotionLimits, dt: float) -> NDArray[np.intp]:
    """Pairs (P, 2) of references that could come within the separation radius during a step."""
    # Each of the two may step max_speed * dt and needs its braking distance to yield in time.
    reach = limits.separation + 2.0 * (
        limits.max_speed * dt + limits.max_speed**2 / (2.0 * limits.accel)
    )
    pairs = cKDTree(p).query_pairs(reach, output_type="ndarray")
    return np.asarray(pairs, dtype=np.intp).reshape(-1, 2)


# Constraints of the buffered cells and the fence: owner (C,), unit normal (C, 2), offset (C,),
# meaning normal @ p[owner] <= offset, and the braking each is approached with (C,), m/s^2.
_Planes = tuple[NDArray[np.intp], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]


def _constraints(
    p: NDArray[np.float64],
    pairs: NDArray[np.intp] | None,
    limits: MotionLimits,
    fence: Fence | None,
    walls: Walls | None = None,
) -> _Planes | None:
    """Every half-plane that binds a reference this step (buffered cells, then the fence), or None.

    Pair (i, j) gives i the half-plane toward j's bisector shrunk by half the separation, and
    j the mirrored one; the fence gives every reference each edge's half-plane.
    """
    owners, normals, offsets, brakes = [], [], [], []
    if pairs is not None and pairs.size:
        i, j = pairs[:, 0], pairs[:, 1]
        d = p[j] - p[i]
        length = np.sqrt(np.einsum("ij,ij->i", d, d))
        n = d / np.maximum(length, 1e-300)[:, None]
        mid = 0.5 * (p[i] + p[j])
        r = 0.5 * limits.separation
        b = np.einsum("ij,ij->i", n, mid) - r
        owners += [i, j]
        normals += [n, -n]
        offsets += [b, -b - 2.0 * r]  # -n . x <= -(n . mid) - r
        # Half the braking: a neighbour's half-plane also closes in as the neighbour moves, and
        # the slack keeps the hard constraint of _inside from acting. (Braking b allows an
        # approach speed sqrt(b * gap): b = 2 accel would use all of the reference's braking.)
        brakes.append(np.full(2 * i.size, limits.accel))
    if fence is not None:
        count, edges = p.shape[0], fence.offsets.shape[0]
        owners.append(np.repeat(np.arange(count), edges))
        normals.append(np.tile(fence.normals, (count, 1)))
        offsets.append(np.tile(fence.offsets, count))
        brakes.append(np.full(count * edges, 1.6 * limits.accel))  # a fence stands still
    if walls is not None and walls[0].size:
        owners.append(walls[0])
        normals.append(walls[1])
        offsets.append(walls[2])
        brakes.append(np.full(walls[0].size, 1.6 * limits.accel))
    if not owners:
        return None
    return (
        np.concatenate(owners),
        np.concatenate(normals),
        np.concatenate(offsets),
        np.concatenate(brakes),
    )


def _yield(
    p: NDArray[np.float64],
    wanted: NDArray[np.float64],
    planes: _Planes,
    limits: MotionLimits,
    dt: float,
    v: NDArray[np.float64],
    turn: bool = True,
) -> NDArray[np.float64]:
    """Cap each velocity's approach to each half-plane at what can stop before it.

    ``v`` (N, 2) is the velocity the step starts from: a reference already approaching a
    wall or the fence faster than that plane's braking profile (its goal moved behind it as
    it flew at the wall) brakes toward the profile at ``limits.accel``, not in one step (a
    cap that came 0.8 m/s below its speed asked for 16 m/s^2, which no vehicle follows).
    Toward the two walls of a corner that is up to sqrt(2) x ``limits.accel`` (1.27 x the
    vehicle's limit): sharing ``limits.accel`` between them stopped neither in time, and the
    step held on the walls asked for 20-50 m/s^2.
    ``turn``: a vehicle held head-on by a neighbour slides to its right (the right-hand rule).
    """
    owner, normal, offset, brake = planes
    # Yield to a buffer one step wider than the cell's, so the hard constraint seldom acts:
    # a step at full speed for a neighbour's (it moves too), the step wanted for the fence's.
    free_speed = np.sqrt(np.einsum("ij,ij->i", wanted, wanted))
    neighbour = brake < 1.5 * limits.accel  # the fence's planes stand still
    margin = np.where(neighbour, limits.max_speed * dt, free_speed[owner] * dt)
    gap = np.maximum(offset - margin - np.einsum("ij,ij->i", normal, p[owner]), 0.0)
    allowed = np.sqrt(brake * gap)
    braking = np.einsum("ij,ij->i", normal, v[owner]) - limits.accel * dt
    allowed = np.where(neighbour, allowed, np.maximum(allowed, braking))
    out = wanted.copy()
    # Removing the excess along one normal can add to another's (planes at an obtuse angle):
    # a few passes until every cap holds.
    for _ in range(4):
        active = np.einsum("ij,ij->i", normal, out[owner]) > allowed + 1e-12
        if not np.any(active):
            break
        for k in np.flatnonzero(active)[np.argsort(-gap[active])]:  # the tightest last
            i = owner[k]
            excess = float(out[i] @ normal[k]) - allowed[k]
            if excess > 0.0:
                out[i] -= excess * normal[k]
    if not turn:
        return out
    speed = np.sqrt(np.einsum("ij,ij->i", out, out))
    blocked = (speed < _BLOCKED * free_speed) & (free_speed > 0.0)
    if np.any(blocked):
        # Right-hand rule: slide to the right of the tightest neighbour's direction.
        for i in np.flatnonzero(blocked):
            mine = np.flatnonzero((owner == i) & neighbour)
            if not mine.size:
                continue
            k = mine[np.argmin(gap[mine])]
            n = normal[k]
            right = np.array([-n[1], n[0]])  # [north, east]: n rotated -90 degrees
            out[i] += _BLOCKED * free_speed[i] * right
    return out


def _inside(
    p: NDArray[np.float64],
    new_p: NDArray[np.float64],
    new_v: NDArray[np.float64],
    planes: _Planes,
    dt: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Project every new position into its half-planes (the guarantee); adjust the velocities."""
    owner, normal, offset, _ = planes
    q = new_p.copy()
    for _ in range(8):  # cyclic projection onto the few half-planes of each reference
        viol = np.einsum("ij,ij->i", normal, q[owner]) - offset
        bad = viol > 1e-12
        if not np.any(bad):
            break
        for k in np.flatnonzero(bad):
            i = owner[k]
            over = float(q[i] @ normal[k]) - offset[k]
            if over > 0.0:
                q[i] -= over * normal[k]
    viol = np.einsum("ij,ij->i", normal, q[owner]) - offset
    stuck = np.unique(owner[viol > 1e-9])
    q[stuck] = p[stuck]  # the step's start is inside every half-plane
    moved = np.any(q != new_p, axis=1)
    out_v = new_v.copy()
    out_v[moved] = (q[moved] - p[moved]) / dt
    return q, out_v


class FleetMotion:
    """The fleet's current reference trajectories, replanned toward new goals as a whole.

    Every replan starts each vehicle's reference where its current trajectory has it at the
    replan time, so references are continuous across replans. A vehicle without a reference
    (new to the fleet) or whose vehicle is further than ``anchor_distance`` from it (it did
    not follow: a failsafe, a pause) starts at its measured position and velocity.

    Parameters
    ----------
    limits : MotionLimits
    horizon : float
        Seconds flown toward the goals per replan (before the stopping tail), s.
    dt : float
        Sample step of the trajectories, s.
    fence : Fence, optional
        The area the references stay in.
    anchor_distance : float
        Tracking error beyond which a reference restarts at its vehicle, m.
    paths : PathPlanner, optional
        The in-area paths of a non-convex domain (see :func:`rollout`); :func:`area_motion`
        picks the fence or the paths from the domain.
    """

    def __init__(
        self,
        limits: MotionLimits,
        horizon: float,
        dt: float,
        fence: Fence | None = None,
        anchor_distance: float = 3.0,
        paths: PathPlanner | None = None,
    ) -> None:
        self.limits, self.horizon, self.dt, self.fence = limits, horizon, dt, fence
        self.anchor_distance, self.paths = anchor_distance, paths
        self.trajectory: Trajectory | None = None
        self.vehicles: list[int] = []

    def replan(
        self,
        vehicles: list[int],
        goals: NDArray[np.float64],
        t: float,
        positions: NDArray[np.float64],
        velocities: NDArray[np.float64],
    ) -> Trajectory:
        """New trajectories from time ``t`` toward ``goals`` (N, 2) for ``vehicles`` (system ids).

        ``positions`` and ``velocities`` (N, 2) are where the vehicles are measured to be.
        """
        p = np.asarray(positions, dtype=np.float64).copy()
        v = np.asarray(velocities, dtype=np.float64).copy()
        if self.trajectory is not None:
            ref_p, ref_v = self.trajectory.at(t)
            index = {sid: i for i, sid in enumerate(self.vehicles)}
            for row, sid in enumerate(vehicles):
                i = index.get(sid)
                if i is not None and np.hypot(*(ref_p[i] - p[row])) <= self.anchor_distance:
                    p[row], v[row] = ref_p[i], ref_v[i]
        if self.fence is not None:
            p, v = _into_fence(p, v, self.fence)
        self.trajectory = rollout(
            p,
            v,
            np.asarray(goals, dtype=np.float64),
            t,
            self.horizon,
            self.dt,
            self.limits,
            fence=self.fence,
            paths=self.paths,
        )
        self.vehicles = list(vehicles)
        return self.trajectory


def area_motion(
    limits: MotionLimits, horizon: float, dt: float, domain: Domain, clearance: float
) -> FleetMotion:
    """The reference motion held inside ``domain``: by its half-planes, or along in-area paths.

    A convex domain is a :class:`Fence` (the legs are straight); any other (a reflex corner,
    a hole) gets a :class:`~ecfleet.coverage.paths.PathPlanner` that keeps the paths
    ``clearance`` off its walls where it can, and no fence.

    Parameters
    ----------
    limits : MotionLimits
    horizon, dt : float
        Seconds flown per replan and the sample step, s (see :class:`FleetMotion`).
    domain : Domain
    clearance : float
        Distance the paths keep from the outline and the holes, in the domain's units.
    """
    if domain.is_convex:
        return FleetMotion(limits, horizon, dt, fence_of(domain.vertices))
    return FleetMotion(limits, horizon, dt, paths=PathPlanner(domain, clearance))


def _into_fence(
    p: NDArray[np.float64], v: NDArray[np.float64], fence: Fence
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Start states moved into the fence (a vehicle measured just outside), outward speed removed."""
    p, v = p.copy(), v.copy()
    for _ in range(4):
        over = p @ fence.normals.T - fence.offsets  # (N, E)
        if not np.any(over > 0.0):
            break
        for i, k in zip(*np.nonzero(over > 0.0), strict=True):
            n = fence.normals[k]
            p[i] -= max(float(p[i] @ n) - fence.offsets[k], 0.0) * n
            v[i] -= max(float(v[i] @ n), 0.0) * n
    return p, v
