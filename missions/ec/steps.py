"""Synchronous Phase I steps: the paper's random step (Example 1) and the ``maxvar`` step."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.estimation.base import FieldEstimator
from ecfleet.missions.ec.draws import TWO_PI, direction, truncated_normal
from ecfleet.missions.ec.gradient import gradient_at, grid_gradient

__all__ = ["maxvar_step", "paper_step"]


def paper_step(
    x: NDArray[np.float64],
    c: NDArray[np.float64],
    a: float,
    rng: np.random.Generator,
    *,
    domain: Domain,
    grid: QuadratureGrid,
    estimator: FieldEstimator,
    analytic_gradient: bool,
    sigma_c2: float,
    sigma_delta2: float,
    direction_floor: float,
    step_mean: float,
    step_std: float,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Phase I of the paper's Example 1: u = rho e^{j theta}; moves leaving X are refused.

    A move is refused when its straight path leaves X: on a non-convex domain a step whose end
    is inside but that crosses a hole or cuts a reflex corner is refused too
    (:meth:`~ecfleet.coverage.domain.Domain.covers_segments`).

    Parameters
    ----------
    x, c : arrays of shape (N, 2)
        Agent positions and their estimated Voronoi centroids.
    a : float
        a(t), the weight of the variance-gradient mode.

    Returns
    -------
    targets : array of shape (N, 2)
    refused : bool array of shape (N,)
        Moves refused because their path left the domain (the agent stays).
    """
    n = x.shape[0]
    theta_c = direction(c - x, rng)
    if analytic_gradient:
        grad = estimator.variance_gradient(x)
    else:
        grad = gradient_at(grid, grid_gradient(grid, estimator.variance_), x)
    theta_delta = direction(grad, rng)
    # p(theta) = (1-a)/b exp(-(theta-theta_C)^2/sigma_C^2) + a/c exp(-(theta-theta_D)^2/sigma_D^2)
    # on [0, 2 pi]: each mode is a normal of variance sigma^2/2 truncated to [0, 2 pi].
    use_gradient = rng.random(n) < a
    centre = np.where(use_gradient, theta_delta, theta_c)
    spread = np.sqrt(np.where(use_gradient, sigma_delta2, sigma_c2) / 2.0)
    theta = truncated_normal(centre, spread, 0.0, TWO_PI, rng)
    uniform = rng.random(n) < direction_floor
    theta = np.where(uniform, rng.random(n) * TWO_PI, theta)
    rho = truncated_normal(np.full(n, step_mean), np.full(n, step_std), 0.0, np.inf, rng)
    proposal = x + rho[:, None] * np.column_stack([np.cos(theta), np.sin(theta)])
    inside = domain.contains(proposal) if domain.is_convex else domain.covers_segments(x, proposal)
    return np.where(inside[:, None], proposal, x), ~inside


def maxvar_step(
    x: NDArray[np.float64],
    labels: NDArray[np.intp],
    variance: NDArray[np.float64],
    *,
    domain: Domain,
    grid: QuadratureGrid,
    max_step: float,
) -> NDArray[np.float64]:
    """Step toward the maximum-variance grid point of the agent's own cell, at most ``max_step``.

    On a non-convex domain the goal is the maximum-variance point of the cell that the agent
    sees (a straight path inside the area), and a step whose path leaves the area is refused.

    Parameters
    ----------
    x : array of shape (N, 2)
    labels : int array of shape (G,)
        The Voronoi cell of every grid point.
    variance : array of shape (G,)
        Posterior variance on the grid.
    """
    n = x.shape[0]
    if not domain.is_convex:
        variance = _seen_variance(x, labels, variance, grid)
    # Sort grid points by (label, variance) once; the last point of each label is its maximum.
    order = np.lexsort((variance, labels))
    last = np.searchsorted(labels[order], np.arange(n), side="right") - 1
    has_cell = (last >= 0) & (labels[order][np.clip(last, 0, None)] == np.arange(n))
    goal = np.where(has_cell[:, None], grid.points[order[np.clip(last, 0, None)]], x)
    delta = goal - x
    dist = np.linalg.norm(delta, axis=1)
    scale = np.minimum(1.0, max_step / np.maximum(dist, 1e-300))
    targets = x + scale[:, None] * delta
    # Convex domain: the segment stays inside; guard anyway against round-off at the boundary.
    inside = domain.contains(targets) if domain.is_convex else domain.covers_segments(x, targets)
    return np.where(inside[:, None], targets, x)


def _seen_variance(
    x: NDArray[np.float64],
    labels: NDArray[np.intp],
    variance: NDArray[np.float64],
    grid: QuadratureGrid,
) -> NDArray[np.float64]:
    """``variance`` (G,) with -inf at the points their cell's agent (x, (N, 2)) does not see."""
    metric = grid.metric
    assert metric is not None  # a non-convex domain's grid
    out = np.array(variance, dtype=np.float64, copy=True)
    for i in range(x.shape[0]):
        own = np.flatnonzero(labels == i)
        if own.size:
            inside = metric.domain.nearest(x[i : i + 1])[0]
            out[own[~metric.visible(inside, own)]] = -np.inf
    return out
