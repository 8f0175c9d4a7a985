"""Phase I goals chosen for information per second of flight: the ``info`` planner's exploration step.

A vehicle whose goal is about to be reached (see :func:`due`) gets a new one before it has to
brake. Each candidate goal (an estimation-grid point ahead of it) is scored by the posterior
variance its straight path would remove, per second the path takes to fly:

    score(c) = (sum over path points q of V_claimed(q)) * spacing / T(c)

``V_claimed`` is the posterior variance on the grid and at the watched boundary points (paper
eq. Varmu) discounted where the other vehicles' remaining paths will read anyway, so that
vehicles spread instead of converging on one uncertain region, and counted only above a floor
(:data:`FLOOR` times the switch threshold): variance below it hardly holds Phase II back, so
the last uncertain pockets (often corners and edges) draw the vehicles instead of well-read
ground. With continuous sensing a leg reads along its whole length; the path points are a
length scale / 2 apart, about the distance over which readings stop being redundant.
``T`` is the flight time under the speed and acceleration limits, including the time to turn the
current velocity into the new direction.

Exploitation (the paper's pull toward the estimated centroid) enters as flight time too: the
time from the candidate to the vehicle's coverage site of the current estimate is added to
``T`` with the weight ``gamma = ((1 - a) / (1 - threshold))^2``, 0 while the map is blank and 1
when a(t) reaches the switch threshold. The fleet therefore ends exploration near its coverage
positions instead of far from them, and Phase II starts with short legs.

A vehicle with no gain within ``horizon`` (its surroundings read out) heads for the grid point
nearest the most unclaimed variance anywhere, and for its coverage site once none is left.

Everything is pure and vectorised over candidates and path points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.voronoi import nearest

__all__ = ["ExplorationSettings", "choose_goals", "due"]
# Fraction of the switch threshold (of the prior variance) below which variance is no gain.
FLOOR = 0.25


@dataclass(frozen=True)
class ExplorationSettings:
    """How the ``info`` planner explores (lengths in the domain's units, times in seconds).

    Attributes
    ----------
    max_speed, accel : float
        Speed and acceleration the vehicles fly with.
    length_scale : float
        The kernel's length scale sqrt(w / 2): sets the path-point spacing and the reach of a
        reading.
    horizon : float
        Longest leg considered.
    plan_period : float
        Time between two planning rounds (a goal must outlast it).
    redundancy : float
        Fraction of the variance a path point loses to a nearby reading of another vehicle's
        path (the GP's reduction from one reading at the point, lam / (lam + sigma_e^2)).
    threshold : float
        a(t) at which Phase II starts (the pull toward the sites is full there). Variance
        below ``FLOOR * threshold`` of the prior does not count as gain.
    """

    max_speed: float
    accel: float
    length_scale: float
    horizon: float
    plan_period: float
    redundancy: float = 0.9
    threshold: float = 0.3


def due(
    positions: NDArray[np.float64],
    velocities: NDArray[np.float64],
    goals: NDArray[np.float64],
    settings: ExplorationSettings,
) -> NDArray[np.bool_]:
    """Vehicles that need a new goal now: they would start braking before the next planning round.

    Parameters
    ----------
    positions, velocities, goals : arrays of shape (N, 2)

    Returns
    -------
    array of shape (N,), bool
    """
    speed2 = np.einsum("ij,ij->i", velocities, velocities)
    brake = speed2 / (2.0 * settings.accel)
    ahead = np.sqrt(speed2) * 2.0 * settings.plan_period
    togo = np.linalg.norm(goals - positions, axis=1)
    return togo <= brake + ahead + 0.5 * settings.length_scale


def choose_goals(
    vehicles: NDArray[np.intp],
    positions: NDArray[np.float64],
    velocities: NDArray[np.float64],
    goals: NDArray[np.float64],
    grid_points: NDArray[np.float64],
    variance: NDArray[np.float64],
    watched: NDArray[np.float64],
    watched_variance: NDArray[np.float64],
    prior_variance: float,
    centroids: NDArray[np.float64],
    a: float,
    settings: ExplorationSettings,
    *,
    domain: Domain | None = None,
) -> NDArray[np.float64]:
    """New goals for ``vehicles``, one after the other, each seeing the paths chosen before it.

    Parameters
    ----------
    vehicles : int array of shape (k,)
        Indices (into the fleet arrays) of the vehicles to replan.
    positions, velocities, goals : arrays of shape (N, 2)
        The fleet's reference state and current goals.
    grid_points : array of shape (G, 2)
        Candidate goals.
    variance : array of shape (G,)
        Posterior variance on the grid.
    watched, watched_variance : arrays of shape (P, 2), (P,)
        Further points the variance is known at (the boundary samples of a(t)).
    prior_variance : float
        lam, the variance of an unexplored point.
    centroids : array of shape (N, 2)
        Each vehicle's coverage site on the current estimate (the exploitation goal).
    a : float
        a(t) in [0, 1]: 1 explores only; the pull toward ``centroids`` grows as it falls.
    domain : Domain, optional
        On a non-convex domain, candidates whose straight path leaves the area (across a hole,
        a reflex corner) are left out: the gain is read along that path.

    Returns
    -------
    goals : array of shape (N, 2)
        ``goals`` with the replanned rows replaced.
    """
    out = goals.copy()
    ds = 0.5 * settings.length_scale
    known = np.concatenate([grid_points, watched])
    # Variance above the floor: what still holds Phase II back.
    excess = np.maximum(
        np.concatenate([variance, watched_variance]) - FLOOR * settings.threshold * prior_variance,
        0.0,
    )
    for i in vehicles:
        claimed = _claimed_points(positions, out, i, ds)
        out[i] = _best_goal(
            positions[i],
            velocities[i],
            grid_points,
            known,
            excess,
            prior_variance,
            claimed,
            centroids[i],
            a,
            settings,
            domain,
        )
    return out


def _claimed_points(
    positions: NDArray[np.float64], goals: NDArray[np.float64], skip: int, ds: float
) -> NDArray[np.float64]:
    """Points every ``ds`` along the remaining straight paths of every vehicle but ``skip``, (P, 2)."""
    pts = []
    for j in range(positions.shape[0]):
        if j == skip:
            continue
        seg = goals[j] - positions[j]
        k = int(np.linalg.norm(seg) / ds) + 1
        pts.append(positions[j] + np.linspace(0.0, 1.0, k + 1)[:, None] * seg)
    return np.concatenate(pts) if pts else np.zeros((0, 2))


def _best_goal(
    p: NDArray[np.float64],
    v: NDArray[np.float64],
    grid_points: NDArray[np.float64],
    known: NDArray[np.float64],
    excess: NDArray[np.float64],
    prior_variance: float,
    claimed: NDArray[np.float64],
    centroid: NDArray[np.float64],
    a: float,
    settings: ExplorationSettings,
    domain: Domain | None = None,
) -> NDArray[np.float64]:
    """The candidate with the highest claimed-variance removal per second (see the module)."""
    ds = 0.5 * settings.length_scale
    delta = grid_points - p
    length = np.sqrt(np.einsum("ij,ij->i", delta, delta))
    ok = (length >= ds) & (length <= settings.horizon)
    if domain is not None and not domain.is_convex and np.any(ok):
        reach = np.flatnonzero(ok)
        ok[reach] = domain.covers_segments(np.broadcast_to(p, (reach.size, 2)), grid_points[reach])
    if not np.any(ok):
        return _beyond_horizon(grid_points, known, excess, claimed, centroid, settings)
    cand, length, delta = grid_points[ok], length[ok], delta[ok]
    n_pts = np.maximum(1, np.ceil(length / ds).astype(np.intp))
    steps = np.arange(1, int(n_pts.max()) + 1)
    frac = np.minimum(steps[None, :] / n_pts[:, None], 1.0)
    valid = steps[None, :] <= n_pts[:, None]
    path = p + frac[:, :, None] * delta[:, None, :]
    flat = path.reshape(-1, 2)
    var_at = _unclaimed(excess[nearest(flat, known)[0]], flat, claimed, settings)
    gain = (var_at.reshape(path.shape[:2]) * valid).sum(axis=1) * (length / n_pts)
    # Flight time: cruise the leg, plus the time to turn the current velocity into it, plus
    # (weighted by the exploitation weight) the flight on to the vehicle's coverage site.
    unit = delta / length[:, None]
    turn = np.linalg.norm(unit * settings.max_speed - v, axis=1) / settings.accel
    home = np.linalg.norm(cand - centroid, axis=1) / settings.max_speed
    gamma = min(1.0, max(0.0, (1.0 - a) / (1.0 - settings.threshold))) ** 2
    time = length / settings.max_speed + turn + gamma * home
    score = gain / (prior_variance * time)
    if not score.max() > 0.0:  # nothing left to read within reach: go where there is
        return _beyond_horizon(grid_points, known, excess, claimed, centroid, settings)
    return cand[int(np.argmax(score))].copy()


def _beyond_horizon(
    grid_points: NDArray[np.float64],
    known: NDArray[np.float64],
    excess: NDArray[np.float64],
    claimed: NDArray[np.float64],
    centroid: NDArray[np.float64],
    settings: ExplorationSettings,
) -> NDArray[np.float64]:
    """The goal of a vehicle with no gain within ``horizon``: the grid point nearest the most
    unclaimed variance anywhere, or its coverage site when none is left.

    Without it such a vehicle would pick among equal zero scores, and vehicles in a read-out
    corner could circle each other there while an unread corner beyond their horizon holds
    Phase II back.
    """
    gain = _unclaimed(excess, known, claimed, settings)
    if not gain.max(initial=0.0) > 0.0:
        return centroid.copy()
    target = known[int(np.argmax(gain))]
    return grid_points[int(nearest(target[None, :], grid_points)[0][0])].copy()


def _unclaimed(
    variance: NDArray[np.float64],
    points: NDArray[np.float64],
    claimed: NDArray[np.float64],
    settings: ExplorationSettings,
) -> NDArray[np.float64]:
    """``variance`` (P,) at ``points`` (P, 2) less what the other vehicles' paths will read.

    A point loses ``redundancy`` of its variance to a claimed path point on it, less with the
    squared-exponential fall-off over a length scale.
    """
    if claimed.shape[0] == 0:
        return variance
    d2 = nearest(points, claimed)[1]
    return variance * (1.0 - settings.redundancy * np.exp(-d2 / settings.length_scale**2))
