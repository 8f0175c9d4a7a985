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

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

__all__ = [
    "SAMPLE_STEP",
    "Fence",
    "FleetMotion",
    "MotionLimits",
    "Trajectory",
    "braking_distance",
    "fence_of",
    "rollout",
    "step",
]

# Sample step of the trajectories, s: the ground station's setpoint period (20 Hz), so the
# stream plays back a sample per setpoint.
SAMPLE_STEP = 0.05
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
    speed = np.minimum(limits.max_speed, np.sqrt(half * half + 2.0 * accel * dist) - half)
    unit = np.divide(delta, dist[:, None], out=np.zeros_like(delta), where=dist[:, None] > 0.0)
    wanted = unit * speed[:, None]
    pairs = _close_pairs(p, limits, dt) if limits.separation > 0.0 else None
    planes = _constraints(p, pairs, limits, fence)
    if planes is not None:
        wanted = _yield(p, wanted, planes, limits, dt)
    change = wanted - v
    norm = np.sqrt(np.einsum("ij,ij->i", change, change))
    scale = np.minimum(1.0, accel * dt / np.maximum(norm, 1e-300))
    new_v = v + change * scale[:, None]
    if planes is not None:
        # The acceleration limit shares the braking with the turn: the approach to a plane
        # must still stay on its braking profile, whatever the turn asks.
        new_v = _yield(p, new_v, planes, limits, dt, turn=False)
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
    new_p[snap], new_v[snap] = goals[snap], 0.0
    return new_p, new_v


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
    stop: bool = True,
    until_rest: bool = False,
) -> Trajectory:
    """Fly every reference toward its goal for ``horizon`` seconds, then (``stop``) bring it to rest.

    The stopping tail keeps the references apart too, so a trajectory that is not replaced in
    time ends with the fleet at rest, separated, wherever it was heading.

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
    stop : bool
        Append the braking tail (goals moved to each vehicle's stopping point).
    until_rest : bool
        End as soon as every reference is at rest (on its goal, or held by a neighbour).

    Returns
    -------
    Trajectory
        ``T = 1 + ceil(horizon / dt)`` samples, plus the tail's until every reference is at rest.
    """
    times, ps, vs = [t0], [p.copy()], [v.copy()]
    t = t0
    for _ in range(int(np.ceil(horizon / dt - 1e-9))):
        p, v = step(p, v, goals, dt, limits, fence)
        t += dt
        times.append(t)
        ps.append(p)
        vs.append(v)
        if until_rest and not np.any(v):
            break
    if stop:
        tail_goal = p + v * (np.linalg.norm(v, axis=1) / (2.0 * limits.accel))[:, None]
        for _ in range(int(np.ceil(limits.max_speed / (limits.accel * dt))) + 2):
            if not np.any(v):
                break
            p, v = step(p, v, tail_goal, dt, limits, fence)
            t += dt
            times.append(t)
            ps.append(p)
            vs.append(v)
        if np.any(v):  # a reference still sliding along a buffer: stop it where it is
            times.append(t + dt)
            ps.append(p)
            vs.append(np.zeros_like(v))
    return Trajectory(np.array(times), np.array(ps), np.array(vs))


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
    turn: bool = True,
) -> NDArray[np.float64]:
    """Cap each velocity's approach to each half-plane at what can stop before it.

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
    """

    def __init__(
        self,
        limits: MotionLimits,
        horizon: float,
        dt: float,
        fence: Fence | None = None,
        anchor_distance: float = 3.0,
    ) -> None:
        self.limits, self.horizon, self.dt, self.fence = limits, horizon, dt, fence
        self.anchor_distance = anchor_distance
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
        )
        self.vehicles = list(vehicles)
        return self.trajectory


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
