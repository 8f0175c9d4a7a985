"""How the bench's peers fly: the product's reference motion and simulated vehicles, legs flown to rest.

A peer's vehicles are the product's (:func:`~ecfleet.missions.run.simulate.simulated_fleet`:
the simulator's physics, the mission's [sim] limits and sensor) tracking the product's
reference motion (:mod:`~ecfleet.missions.ec.motion`: speed- and acceleration-limited,
buffered Voronoi separation). Two kinds of flight:

* a **route** (:meth:`Flight.route`, :func:`route_trajectory`): a sequence of waypoints per
  vehicle, each vehicle stopping on a waypoint (turning) before it heads for the next, the
  references stepped from the fleet's state with :func:`~ecfleet.missions.ec.motion.step`
  (what :func:`~ecfleet.missions.ec.motion.rollout` repeats), until the fleet is at rest;
* a **leg to rest** (:meth:`Flight.to_rest`): a route of one waypoint per vehicle, as a
  synchronous controller waits for its vehicles.

On a non-convex area (``paths``) every leg of a route is first replaced by its shortest
in-area path (:class:`~ecfleet.coverage.paths.PathPlanner`, the product's), so a peer flies
around the holes as the product does and never across them.

"At rest" is the motion module's own snap rule (within 5 cm of the goal, under 0.3 m/s), not
a zero velocity: :func:`~ecfleet.missions.ec.motion.step` leaves a reference with a
neighbour within its reach dithering a few millimetres around its goal at ~0.18 m/s instead
of stopping it, so ``rollout(until_rest=True)`` would run every such leg to its horizon.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ecfleet.coverage.paths import PathPlanner
from ecfleet.missions.ec.motion import MotionLimits, Trajectory, step
from ecfleet.missions.run.kinematic_fleet import SETPOINT_PERIOD, KinematicFleet, Readings

__all__ = ["REST_DISTANCE", "REST_SPEED", "TRACE_PERIOD", "Flight", "route_trajectory"]

# A reference this close to its goal (m) and this slow (m/s) is at rest (motion's snap rule).
REST_DISTANCE = 0.05
REST_SPEED = 0.3
# A fleet whose references all stay this slow for this long (s) is held at rest by neighbours.
HELD_FOR = 1.0
# Seconds between two recorded formations of the coverage-against-time curves.
TRACE_PERIOD = 0.5


class Flight:
    """A simulated fleet flying legs and routes, with every reading and formation kept.

    Parameters
    ----------
    fleet : KinematicFleet
    limits : MotionLimits
        The reference motion's limits (the mission's).
    timeout : float
        Longest leg, s (the mission's ``step_timeout``).
    paths : PathPlanner, optional
        The product's in-area paths on a non-convex area; None on a convex one (straight legs).

    Attributes
    ----------
    times : list of float
        Mission seconds of the recorded formations (every :data:`TRACE_PERIOD` in flight).
    formations : list of arrays of shape (N, 2)
        Where the vehicles were at those times.
    log : list of Readings
        Every reading taken, in order.
    """

    def __init__(
        self,
        fleet: KinematicFleet,
        limits: MotionLimits,
        timeout: float,
        paths: PathPlanner | None = None,
    ) -> None:
        self.fleet, self.limits, self.timeout = fleet, limits, timeout
        self.paths = paths
        self.times: list[float] = []
        self.formations: list[NDArray[np.float64]] = []
        self.log: list[Readings] = []
        self.mark()

    def mark(self) -> None:
        """Record the formation now."""
        self.times.append(self.fleet.time)
        self.formations.append(self.fleet.positions)

    def read(self) -> Readings:
        """One reading per vehicle where it is (the first iteration's measurement)."""
        return self._keep(self.fleet.read())

    def fly(self, trajectory: Trajectory, until: float, *, sensing: bool) -> Readings:
        """Track ``trajectory`` until mission time ``until`` (s), recording formations on the way."""
        fleet, parts = self.fleet, []
        while fleet.time < until - 1e-9:
            stop = min(until, fleet.time + TRACE_PERIOD)
            parts.append(fleet.fly(trajectory, stop, sensing=sensing))
            self.mark()
        return self._keep(join(parts))

    def to_rest(self, goals: NDArray[np.float64], *, sensing: bool) -> Readings:
        """Fly every vehicle to its goal (N, 2); return when the fleet is at rest there.

        The references start from the vehicles' positions and velocities; a leg lasts at most
        ``timeout`` seconds.
        """
        return self.route([g[None] for g in goals], sensing=sensing)[0]

    def route(
        self, routes: list[NDArray[np.float64]], *, sensing: bool
    ) -> tuple[Readings, NDArray[np.float64]]:
        """Fly each vehicle along its waypoints (:func:`route_trajectory`) until the fleet is at rest.

        Returns
        -------
        readings : Readings
        finished : array of shape (N,)
            Mission time at which each vehicle came to rest on its last waypoint (inf: never).
        """
        fleet = self.fleet
        if self.paths is not None:
            routes = [self._in_area(a, r) for a, r in zip(fleet.positions, routes, strict=True)]
        trajectory, finished = route_trajectory(
            fleet.positions, fleet.velocities, routes, fleet.time, self.limits, self.timeout
        )
        return self.fly(trajectory, float(trajectory.times[-1]), sensing=sensing), finished

    def _in_area(
        self, start: NDArray[np.float64], route: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """``route`` (K, 2) from ``start`` (2,) with every leg along its in-area path."""
        assert self.paths is not None
        ends = np.vstack([start[None], route])
        legs = self.paths.paths(ends[:-1], ends[1:])
        return np.vstack([leg[1:] for leg in legs])

    def readings(self) -> Readings:
        """Every reading taken so far, as one batch."""
        return join(self.log)

    def _keep(self, readings: Readings) -> Readings:
        if readings.points.shape[0]:
            self.log.append(readings)
        return readings


def route_trajectory(
    p: NDArray[np.float64],
    v: NDArray[np.float64],
    routes: list[NDArray[np.float64]],
    t0: float,
    limits: MotionLimits,
    leg_timeout: float,
) -> tuple[Trajectory, NDArray[np.float64]]:
    """References flying each vehicle along its waypoints, stopping at each before the next.

    Parameters
    ----------
    p, v : arrays of shape (N, 2)
        Start positions (m) and velocities (m/s) at mission time ``t0`` (s).
    routes : list of N arrays of shape (K_i, 2)
        Each vehicle's waypoints in order (K_i >= 1).
    limits : MotionLimits
    leg_timeout : float
        Seconds a vehicle gets per waypoint (the whole route gets their sum at most).

    Returns
    -------
    trajectory : Trajectory
        Sampled every setpoint period until every vehicle is at rest on its last waypoint,
        or every reference has been slow for :data:`HELD_FOR` seconds (held by neighbours),
        or the time is up; it ends at rest.
    finished : array of shape (N,)
        Mission time at which each vehicle came to rest on its last waypoint (inf: never).
    """
    n = len(routes)
    leg = np.zeros(n, dtype=np.intp)
    goals = np.array([r[0] for r in routes], dtype=np.float64)
    finished = np.full(n, np.inf)
    times, ps, vs = [t0], [p.copy()], [v.copy()]
    t = t0
    horizon = t0 + leg_timeout * max(r.shape[0] for r in routes)
    held_steps, slow_for = int(np.ceil(HELD_FOR / SETPOINT_PERIOD)), 0
    while t < horizon and not np.all(np.isfinite(finished)) and slow_for < held_steps:
        p, v = step(p, v, goals, SETPOINT_PERIOD, limits)
        t += SETPOINT_PERIOD
        times.append(t)
        ps.append(p)
        vs.append(v)
        speed = np.linalg.norm(v, axis=1)
        slow_for = slow_for + 1 if np.all(speed < REST_SPEED) else 0
        arrived = (np.linalg.norm(p - goals, axis=1) < REST_DISTANCE) & (speed < REST_SPEED)
        for i in np.flatnonzero(arrived & ~np.isfinite(finished)):
            if leg[i] + 1 < routes[i].shape[0]:
                leg[i] += 1
                goals[i] = routes[i][leg[i]]
            else:
                finished[i] = t
    # End at rest where the references are (on the goals, within REST_DISTANCE).
    times.append(t + SETPOINT_PERIOD)
    ps.append(p.copy())
    vs.append(np.zeros_like(v))
    return Trajectory(np.array(times), np.array(ps), np.array(vs)), finished


def join(parts: list[Readings]) -> Readings:
    """Batches of readings as one, in order."""
    if not parts:
        return Readings(np.zeros(0, np.intp), np.zeros((0, 2)), np.zeros(0), np.zeros(0))
    return Readings(
        np.concatenate([r.vehicles for r in parts]),
        np.concatenate([r.points for r in parts]),
        np.concatenate([r.times for r in parts]),
        np.concatenate([r.values for r in parts]),
    )
