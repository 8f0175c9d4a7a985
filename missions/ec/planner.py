"""The EC planner: Phase I random steps mixing centroid and variance-gradient directions, Phase II Lloyd."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ecfleet.coverage.assignment import match_sites
from ecfleet.coverage.cost import cost_of_partition
from ecfleet.coverage.domain import Domain
from ecfleet.coverage.grid import QuadratureGrid, pull_inside
from ecfleet.coverage.lloyd import best_coverage
from ecfleet.coverage.sampling import boundary_points
from ecfleet.coverage.validation import ParameterError, check_int, check_points, check_positive
from ecfleet.coverage.voronoi import centroids, nearest
from ecfleet.estimation.base import FieldEstimator
from ecfleet.missions.ec.activation import ACTIVATIONS, make_activation
from ecfleet.missions.ec.draws import TWO_PI, direction, truncated_normal
from ecfleet.missions.ec.gradient import gradient_at, grid_gradient

PLANNERS = ("paper", "maxvar")
GRADIENTS = ("grid", "analytic")
PHASE2_DENSITIES = ("live", "frozen")
PHASE2_STARTS = ("local", "global")
VARIANCE_MAXIMA = ("grid", "domain")
# Posterior standard deviations an estimate must exceed to count in Phase II with the global
# start when ``significance`` is not given (see PlannerConfig.significance).
GLOBAL_SIGNIFICANCE = 3.0


@dataclass(frozen=True)
class PlannerConfig:
    """Parameters of the EC planner (lengths in the domain's units).

    Attributes
    ----------
    name : {"paper", "maxvar"}
        ``paper``: Phase I exactly as the paper's Example 1. ``maxvar``: each agent steps
        toward the maximum-variance grid point of its own Voronoi cell (same Phase II).
    activation : {"linear", "power", "smoothstep"}
        Shape of a(t), see :func:`ecfleet.missions.ec.activation.make_activation`.
    activation_power : float
        Exponent of the ``power`` shape.
    threshold : float
        Phase II starts when a(t) drops below it (paper: 0.3).
    sigma_c2, sigma_delta2 : float
        sigma_C^2 and sigma_Delta^2, the angular dispersions of the two modes (paper: 0.1).
    step_mean, step_std : float
        Mean and standard deviation of the Gaussian that, truncated to positive values,
        gives the step length rho.
    variance_gradient : {"grid", "analytic"}
        How theta_Delta is computed. ``grid`` (default): finite differences of the posterior
        variance on the domain's grid (the paper evaluates the variance on its grid), at the
        agent's cell. ``analytic``: the exact gradient of eq. (Varmu) at the agent. Near the
        boundary the analytic gradient points out of the domain (nothing is measured outside),
        every such step is refused and agents stay pinned to the walls; the grid gradient only
        sees the domain.
    direction_floor : float
        Weight in [0, 1) of a uniform component mixed into the direction density. The paper's
        convergence argument (Proposition 1) needs direction densities uniformly bounded below;
        the two narrow Gaussians alone are bounded below only by about 1e-43, so in practice a
        region no agent's gradient points to is never revisited (measured on the paper preset:
        1 run in 100 never reached Phase II within 400 iterations with 0, none with 0.1).
        0 gives the bare Example 1.
    phase2_density : {"live", "frozen"}
        The density Phase II's Lloyd steps use. ``live``: the current estimate, which keeps
        taking the agents' measurements (Algorithm EC updates the estimate every iteration).
        ``frozen``: the estimate at the switch, mu_hat_{k_bar} of the paper's Proposition 2.
    max_variance_over : {"grid", "domain"}
        Where a(t)'s maximum posterior variance is taken. ``grid``: the estimator's grid
        points (cell centres and clipped-cell centroids; they leave out the boundary strip).
        ``domain``: max over X as the paper defines it, evaluated at the grid points and at
        boundary samples at most half a grid step apart, vertices included (the variance
        peaks on the boundary, which has data on one side only); the estimator keeps those
        samples current at each update (:meth:`~ecfleet.estimation.base.FieldEstimator.watch`).
        ``domain`` switches later (paper planner, paper scenario: median 63-487 iterations
        over 6 seeds, bounded estimator; some seeds need more than 600).
    phase2_start : {"local", "global"}
        ``local`` (the paper): Phase II's Lloyd starts from wherever Phase I left the agents
        and ends in that configuration's basin. ``global``: at the switch, multi-start Lloyd
        on the Phase II density (starts: the current positions, k-means++ seeds on the
        density, uniform random ones), the agents are assigned to the best configuration
        found by least summed squared distance and fly there in one iteration (the plan is
        marked ``reassigned``); Lloyd then continues from there.
    global_starts : int
        Number of multi-start Lloyd runs of the global start, the current positions included.
    significance : float or None
        Phase II density: the estimate where it exceeds ``significance`` posterior standard
        deviations, 0 elsewhere (``mu_hat [mu_hat > z sqrt(V)]``), so that regions where the
        estimate is indistinguishable from noise carry no mass. None: 3 with the global start,
        0 (the estimate clipped at 0, the paper's density) with the local start.
    phase2_tolerance : float
        Phase II ends (mission complete) when every agent is within it of its centroid.
    max_iterations : int
        Hard bound on EC iterations.
    """

    name: str = "paper"
    activation: str = "linear"
    activation_power: float = 2.0
    threshold: float = 0.3
    sigma_c2: float = 0.1
    sigma_delta2: float = 0.1
    step_mean: float = 0.1
    step_std: float = 0.05
    variance_gradient: str = "grid"
    direction_floor: float = 0.1
    phase2_density: str = "live"
    max_variance_over: str = "grid"
    phase2_start: str = "local"
    global_starts: int = 48
    significance: float | None = None
    phase2_tolerance: float = 1e-3
    max_iterations: int = 600

    def __post_init__(self) -> None:
        owner = "PlannerConfig"
        if self.name not in PLANNERS:
            raise ParameterError("name", owner, f"one of {PLANNERS}", self.name)
        if self.variance_gradient not in GRADIENTS:
            raise ParameterError(
                "variance_gradient", owner, f"one of {GRADIENTS}", self.variance_gradient
            )
        if self.phase2_density not in PHASE2_DENSITIES:
            raise ParameterError(
                "phase2_density", owner, f"one of {PHASE2_DENSITIES}", self.phase2_density
            )
        if self.max_variance_over not in VARIANCE_MAXIMA:
            raise ParameterError(
                "max_variance_over", owner, f"one of {VARIANCE_MAXIMA}", self.max_variance_over
            )
        if self.phase2_start not in PHASE2_STARTS:
            raise ParameterError(
                "phase2_start", owner, f"one of {PHASE2_STARTS}", self.phase2_start
            )
        check_int(self.global_starts, "global_starts", owner)
        if self.significance is not None and not (
            isinstance(self.significance, (int, float)) and self.significance >= 0.0
        ):
            raise ParameterError("significance", owner, "a float >= 0 or None", self.significance)
        if self.activation not in ACTIVATIONS:
            raise ParameterError("activation", owner, f"one of {ACTIVATIONS}", self.activation)
        for attr in (
            "activation_power",
            "sigma_c2",
            "sigma_delta2",
            "step_mean",
            "step_std",
            "phase2_tolerance",
        ):
            check_positive(getattr(self, attr), attr, owner)
        if not (isinstance(self.threshold, (int, float)) and 0.0 < self.threshold < 1.0):
            raise ParameterError("threshold", owner, "a float in (0, 1)", self.threshold)
        check_int(self.max_iterations, "max_iterations", owner)
        if not (
            isinstance(self.direction_floor, (int, float)) and 0.0 <= self.direction_floor < 1.0
        ):
            raise ParameterError(
                "direction_floor", owner, "a float in [0, 1)", self.direction_floor
            )


@dataclass(frozen=True)
class Plan:
    """The planner's decision at one EC iteration.

    Attributes
    ----------
    k : int
        Iteration number, starting at 1.
    phase : int
        1 (estimation and coverage) or 2 (Lloyd on the estimate).
    complete : bool
        Phase II has converged: ``targets`` equal the current positions.
    a : float
        a(t) at this iteration.
    targets : array of shape (N, 2)
        Next position of every agent.
    centroids : array of shape (N, 2)
        Estimated Voronoi centroids at the current positions.
    refused : array of shape (N,), bool
        Phase I moves refused because they left the domain (the agent stays).
    max_variance : float
        The argument of a(t): the maximum posterior variance over the grid, or over X (see
        :attr:`PlannerConfig.max_variance_over`).
    mean_variance, min_variance : float
        Area average and minimum of the posterior variance on the grid.
    estimated_cost : float
        H(x; mu_tilde) at the current positions, mu_tilde the coverage density (see
        :meth:`ECPlanner.density`).
    reassigned : bool
        This iteration is the global start's move: ``targets`` is the best multi-start
        configuration, matched to the agents (one event per mission, see
        :attr:`PlannerConfig.phase2_start`).
    """

    k: int
    phase: int
    complete: bool
    a: float
    targets: NDArray[np.float64]
    centroids: NDArray[np.float64]
    refused: NDArray[np.bool_]
    max_variance: float
    mean_variance: float
    min_variance: float
    estimated_cost: float
    reassigned: bool = False


@dataclass
class ECPlanner:
    """EC trajectory update (paper, Algorithm EC step 3 and Section "Description of agents dynamics").

    The planner reads the estimator's state (and with ``max_variance_over = "domain"`` asks it
    to watch the variance at boundary samples of the domain, for a(t)); whoever owns the
    estimator feeds it the measurements.
    ``plan`` is called once per iteration, after the iteration's measurements entered the
    estimator.

    Parameters
    ----------
    config : PlannerConfig
    domain : Domain
    grid : QuadratureGrid
        The estimator's grid (``estimator.grid`` must be ``grid.points``).
    estimator : FieldEstimator
    """

    config: PlannerConfig
    domain: Domain
    grid: QuadratureGrid
    estimator: FieldEstimator
    k: int = 0
    phase: int = 1
    switched_at: int | None = None
    _frozen_density: NDArray[np.float64] | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        self._a_of_t = make_activation(
            self.config.activation, self.estimator.kernel.variance, self.config.activation_power
        )
        if self.config.max_variance_over == "domain":
            # The estimator keeps the variance at boundary samples current (see max_variance).
            self.estimator.watch(boundary_points(self.domain, 0.5 * self.grid.step))

    @property
    def significance(self) -> float:
        """z of the Phase II density (:attr:`PlannerConfig.significance`, its default resolved)."""
        if self.config.significance is not None:
            return float(self.config.significance)
        return GLOBAL_SIGNIFICANCE if self.config.phase2_start == "global" else 0.0

    def density(self) -> NDArray[np.float64]:
        """The coverage density mu_tilde, shape (G,).

        Phase I: the estimate clipped at 0. Phase II: the estimate where it exceeds
        :attr:`significance` posterior standard deviations, else 0 (with z = 0 the estimate
        clipped at 0), frozen at the switch if so configured.
        """
        if self._frozen_density is not None:
            return self._frozen_density
        mean = self.estimator.mean_
        if self.phase == 1:
            return np.maximum(mean, 0.0)
        significant = mean > self.significance * np.sqrt(self.estimator.variance_)
        return np.where(significant, mean, 0.0)

    def max_variance(self) -> float:
        """The argument of a(t): max V over the grid, and over the boundary samples for ``domain``."""
        on_grid = float(self.estimator.variance_.max())
        if self.config.max_variance_over == "grid":
            return on_grid
        return max(on_grid, float(self.estimator.watched_variance_.max(initial=0.0)))

    def plan(self, positions: NDArray[np.float64], rng: np.random.Generator) -> Plan:
        """Decide every agent's next position.

        Parameters
        ----------
        positions : array of shape (N, 2)
            Current agent positions, inside the domain.
        rng : numpy.random.Generator
            Source of Phase I randomness and of the global start's seeds.
        """
        x = check_points(positions, "positions", "ECPlanner.plan")
        self.k += 1
        variance = self.estimator.variance_
        max_var = self.max_variance()
        a = self._a_of_t(max_var)
        switching = self.phase == 1 and a < self.config.threshold
        if switching:
            # Phase II: Lloyd with mu set to the estimate (paper, eq. phaseII).
            self.phase, self.switched_at = 2, self.k
            if self.config.phase2_density == "frozen":
                self._frozen_density = self.density()
        density = self.density()
        labels, d2 = nearest(self.grid.points, x)
        c = centroids(self.grid, density, x, labels=labels)
        refused = np.zeros(x.shape[0], dtype=bool)
        complete = reassigned = False
        if switching and self.config.phase2_start == "global":
            targets, reassigned = self._global_start(x, density, rng), True
        elif self.phase == 2:
            complete = bool(np.max(np.linalg.norm(c - x, axis=1)) < self.config.phase2_tolerance)
            targets = x.copy() if complete else c
        elif self.config.name == "paper":
            targets, refused = self._paper_step(x, c, a, rng)
        else:
            targets = self._maxvar_step(x, labels, variance)
        return Plan(
            k=self.k,
            phase=self.phase,
            complete=complete,
            a=a,
            targets=targets,
            centroids=c,
            refused=refused,
            max_variance=max_var,
            mean_variance=float(self.grid.integrate(variance) / self.domain.area),
            min_variance=float(variance.min()),
            estimated_cost=cost_of_partition(self.grid, density, d2),
            reassigned=reassigned,
        )

    def _global_start(
        self, x: NDArray[np.float64], density: NDArray[np.float64], rng: np.random.Generator
    ) -> NDArray[np.float64]:
        """Best multi-start Lloyd configuration on ``density``, matched to the agents ``x``.

        The current positions are one of the starts, so the result is never worse (on the
        density) than the local start's Lloyd. Centroids of grid points lie in the convex
        domain; :func:`~ecfleet.coverage.grid.pull_inside` removes round-off outside it.
        """
        # Converged to Phase II's own stopping rule (no site moves phase2_tolerance): finer
        # polishing is undone by the vehicles' arrival tolerance and costs Lloyd iterations.
        tol = self.config.phase2_tolerance / self.domain.diameter
        best = best_coverage(
            self.grid,
            density,
            x.shape[0],
            rng,
            starts=self.config.global_starts,
            tol=tol,
            initial=x[None],
        )
        return pull_inside(self.domain, best.sites[match_sites(x, best.sites)])

    def _paper_step(
        self, x: NDArray[np.float64], c: NDArray[np.float64], a: float, rng: np.random.Generator
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Phase I of the paper's Example 1: u = rho e^{j theta}; moves leaving X are refused."""
        n = x.shape[0]
        theta_c = direction(c - x, rng)
        if self.config.variance_gradient == "grid":
            grad = gradient_at(self.grid, grid_gradient(self.grid, self.estimator.variance_), x)
        else:
            grad = self.estimator.variance_gradient(x)
        theta_delta = direction(grad, rng)
        # p(theta) = (1-a)/b exp(-(theta-theta_C)^2/sigma_C^2) + a/c exp(-(theta-theta_D)^2/sigma_D^2)
        # on [0, 2 pi]: each mode is a normal of variance sigma^2/2 truncated to [0, 2 pi].
        use_gradient = rng.random(n) < a
        centre = np.where(use_gradient, theta_delta, theta_c)
        spread = np.sqrt(
            np.where(use_gradient, self.config.sigma_delta2, self.config.sigma_c2) / 2.0
        )
        theta = truncated_normal(centre, spread, 0.0, TWO_PI, rng)
        uniform = rng.random(n) < self.config.direction_floor
        theta = np.where(uniform, rng.random(n) * TWO_PI, theta)
        rho = truncated_normal(
            np.full(n, self.config.step_mean), np.full(n, self.config.step_std), 0.0, np.inf, rng
        )
        proposal = x + rho[:, None] * np.column_stack([np.cos(theta), np.sin(theta)])
        inside = self.domain.contains(proposal)
        return np.where(inside[:, None], proposal, x), ~inside

    def _maxvar_step(
        self,
        x: NDArray[np.float64],
        labels: NDArray[np.intp],
        variance: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """Step toward the maximum-variance grid point of the agent's own cell, at most a long step."""
        n = x.shape[0]
        # Sort grid points by (label, variance) once; the last point of each label is its maximum.
        order = np.lexsort((variance, labels))
        last = np.searchsorted(labels[order], np.arange(n), side="right") - 1
        has_cell = (last >= 0) & (labels[order][np.clip(last, 0, None)] == np.arange(n))
        goal = np.where(has_cell[:, None], self.grid.points[order[np.clip(last, 0, None)]], x)
        delta = goal - x
        dist = np.linalg.norm(delta, axis=1)
        max_step = self.config.step_mean + 3.0 * self.config.step_std
        scale = np.minimum(1.0, max_step / np.maximum(dist, 1e-300))
        targets = x + scale[:, None] * delta
        # Convex domain: the segment stays inside; guard anyway against round-off at the boundary.
        inside = self.domain.contains(targets)
        return np.where(inside[:, None], targets, x)
