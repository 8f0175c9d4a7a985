"""Records the EC loop hands to the mission log (the fleet link's records are in ecfleet.records)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True, eq=False)  # eq=False: the fields hold arrays, equality would be ambiguous
class IterationRecord:
    """One EC iteration as logged on ``/ec/iteration``.

    Attributes
    ----------
    k : int
        Iteration number, starting at 1.
    phase : int
        1 (estimation and coverage) or 2 (Lloyd on the estimate).
    complete : bool
        Phase II converged at this iteration.
    a : float
        a(t), the activation of the variance-gradient mode.
    max_variance, mean_variance, min_variance : float
        Posterior variance over the domain (the mean is the area average), field units squared.
    estimated_cost : float
        H(x; mu_hat) at ``positions``.
    vehicles : tuple of int
        System ids of the N vehicles in the partition, in the order of the rows below.
    positions : array of shape (N, 2)
        Where the vehicles were, [north, east] m (mission frame).
    targets : array of shape (N, 2)
        Where the planner sends them next, [north, east] m.
    measurements : int
        Measurements in the estimator after this iteration.
    velocities : array of shape (N, 2), optional
        The vehicles' velocities, m/s, when an asynchronous planner planned in flight.
    goals : array of shape (N, 2), optional
        The goals they were flying to then, [north, east] m.
    flight_time : float, optional
        The controller time the new reference trajectories start at, s.
    prior : dict, optional
        The GP prior in use after the iteration's readings: ``kernel_variance``,
        ``kernel_width``, ``noise_variance``, ``prior_mean`` (learned or fixed).
    """

    k: int
    phase: int
    complete: bool
    a: float
    max_variance: float
    mean_variance: float
    min_variance: float
    estimated_cost: float
    vehicles: tuple[int, ...]
    positions: NDArray[np.float64]
    targets: NDArray[np.float64]
    measurements: int
    velocities: NDArray[np.float64] | None = None
    goals: NDArray[np.float64] | None = None
    flight_time: float | None = None
    prior: dict[str, float] | None = None
