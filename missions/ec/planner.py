"""The EC planner: Phase I (exploration mixed with coverage, weighted by a(t)), Phase II Lloyd on the estimate."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ecfleet.checks import check_int, check_points, check_positive
from ecfleet.coverage.assignment import match_sites
from ecfleet.coverage.cost import cost_of_partition
from ecfleet.coverage.domain import Domain
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.coverage.sampling import boundary_points
from ecfleet.coverage.voronoi import centroids, partition
from ecfleet.errors import ParameterError
from ecfleet.estimation.base import FieldEstimator
from ecfleet.estimation.learning import LearningGP
from ecfleet.missions.ec.activation import ACTIVATIONS, make_activation
from ecfleet.missions.ec.informative import ExplorationSettings, choose_goals, due
from ecfleet.missions.ec.phase2 import (
    REPLACE_GAIN,
    CoverageMap,
    coverage_map,
    fine_grid,
    global_start,
    settle,
    significant_regions,
)
from ecfleet.missions.ec.steps import maxvar_step, paper_step

PLANNERS = ("info", "paper", "maxvar")
# Planners that replan each vehicle ahead of its arrival (the others are synchronous: every
# vehicle reaches its target before the next iteration).
ASYNCHRONOUS = ("info",)
GRADIENTS = ("grid", "analytic")
PHASE2_DENSITIES = ("live", "frozen")
PHASE2_STARTS = ("local", "global")
VARIANCE_MAXIMA = ("grid", "domain")
# Posterior standard deviations subtracted from the estimate in Phase II with the global start
# when ``significance`` is not given (see PlannerConfig.significance).
GLOBAL_SIGNIFICANCE = 3.0
# Phase II rounds of the asynchronous planner between two re-placement searches.
REPLACE_EVERY = 4
# A learned prior is settled when its latest fit moved variance and width by at most this factor.
SETTLED = 1.25
# ... or after this many fits (about 170 readings with the learning estimator's schedule).
SETTLED_AFTER = 4
# A formation is final only on a prior fitted to within this factor of the readings held.
FINAL_REFIT_GROWTH = 1.1


@dataclass(frozen=True)
class PlannerConfig:
    """Parameters of the EC planner (lengths in the domain's units).

    Attributes
    ----------
    name : {"info", "paper", "maxvar"}
        ``info`` (default): each vehicle, before it reaches its goal, gets the goal whose
        path removes the most posterior variance per second of flight, pulled toward its
        estimated centroid as a(t) falls (:mod:`~ecfleet.missions.ec.informative`); vehicles
        are replanned one by one as they near their goals, never all waiting for the
        slowest. ``paper``: Phase I exactly as the paper's Example 1. ``maxvar``: each agent
        steps toward the maximum-variance grid point of its own Voronoi cell. Both of these
        are synchronous: every agent reaches its target before the next iteration.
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
        Phase II density with the global start: the estimate on the regions whose mass
        above the level that selected them exceeds ``significance`` standard deviations of
        that mass (regions above two posterior standard deviations with their flank, and
        the rest above one), 0 elsewhere, so that noise carries no mass while a weak real
        bump keeps its whole weight (:mod:`~ecfleet.missions.ec.phase2`).
        None: 3 with the global start, 0 (the estimate clipped at 0, the paper's density)
        with the local start.
    phase2_tolerance : float
        Phase II ends (mission complete) when every agent is within it of its centroid.
    max_iterations : int
        Hard bound on EC iterations.
    horizon : float
        ``info``: longest leg a vehicle is given (> 0), domain units.
    plan_period : float
        ``info``: seconds between two planning rounds (> 0).
    length_scale : float
        ``info``: the path-point spacing's scale (the kernel's length scale when the caller
        knows it; a learned kernel's current one is used instead when it changes).
    max_speed, max_accel : float
        ``info``: the speed and acceleration the vehicles fly with (the mission's ``[sim]``
        limits), m/s and m/s^2.
    """

    name: str = "info"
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
    max_variance_over: str = "domain"
    phase2_start: str = "global"
    global_starts: int = 48
    significance: float | None = None
    phase2_tolerance: float = 1e-3
    max_iterations: int = 600
    horizon: float = 0.5
    plan_period: float = 0.25
    length_scale: float = 0.1
    max_speed: float = 10.0
    max_accel: float = 4.0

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
            "horizon",
            "plan_period",
            "length_scale",
            "max_speed",
            "max_accel",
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
        This iteration is the global start's move, or a Phase II re-placement: ``targets``
        is the best multi-start configuration, matched to the agents (see
        :attr:`PlannerConfig.phase2_start`).
    replanned : array of shape (N,), bool
        The vehicles given a new target (all of them for the synchronous planners).
    refitted : bool
        The planner fitted the learned prior again, on every reading held, before it planned
        (see :data:`FINAL_REFIT_GROWTH`): a replay of the readings alone must do the same.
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
    replanned: NDArray[np.bool_] | None = None
    refitted: bool = False


@dataclass
class ECPlanner:
    """EC trajectory update (paper, Algorithm EC step 3 and Section "Description of agents dynamics").

    The planner reads the estimator's state (and with ``max_variance_over = "domain"`` asks it
    to watch the variance at boundary samples of the domain, for a(t)); whoever owns the
    estimator feeds it the measurements.
    ``plan`` is called once per iteration, after the iteration's measurements entered the
    estimator: for the synchronous planners once every agent has reached its target, for
    ``info`` every ``plan_period`` seconds of flight.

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
    _fine: QuadratureGrid | None = field(default=None, repr=False)
    _frozen_map: CoverageMap | None = field(default=None, repr=False)
    _sites: NDArray[np.float64] | None = field(default=None, repr=False)
    _final_search: NDArray[np.float64] | None = field(default=None, repr=False)
    _refitted_at: int | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        self._watched = np.zeros((0, 2))
        if self.config.max_variance_over == "domain":
            # The estimator keeps the variance at boundary samples current (see max_variance).
            self._watched = boundary_points(self.domain, 0.5 * self.grid.step)
            self.estimator.watch(self._watched)

    @property
    def asynchronous(self) -> bool:
        """True for planners that replan vehicles ahead of their arrival (:data:`ASYNCHRONOUS`)."""
        return self.config.name in ASYNCHRONOUS

    @property
    def significance(self) -> float:
        """z of the Phase II density (:attr:`PlannerConfig.significance`, its default resolved)."""
        if self.config.significance is not None:
            return float(self.config.significance)
        return GLOBAL_SIGNIFICANCE if self.config.phase2_start == "global" else 0.0

    def prior_settled(self) -> bool:
        """Whether the prior a(t) is measured against can be trusted: fixed, or confirmed.

        A learned prior is confirmed once its latest fit left every kernel parameter within
        :data:`SETTLED` (a factor) of the prior in use before it. A fit on the first readings
        can call the field far smoother and stronger than it is (a trend over a small
        explored area: lam 670 where later fits give 40), which would put a(t) = max V / lam
        below the threshold and switch to Phase II before the field is known; the switch
        waits for the next fit, on ``growth`` times the readings, to agree, or for
        :data:`SETTLED_AFTER` fits (a field the kernel does not describe, a lone narrow plume,
        keeps moving the fit whatever the readings).
        """
        history = getattr(self.estimator, "history_", None)
        if history is None:
            return True  # a fixed prior
        if not history:
            return False  # not fitted yet: still the first guess
        fitted = [r for r in history if r.fit is not None]
        if not fitted:
            return True  # every fit skipped (readings without spread): nothing to learn
        if len(fitted) >= SETTLED_AFTER:
            return True  # enough readings behind the fit: its moves are the model's, not noise
        last = fitted[-1]
        return all(
            abs(math.log(getattr(last.after, name) / getattr(last.before, name)))
            <= math.log(SETTLED)
            for name in ("variance", "width")
        )

    def variance_scale(self) -> float:
        """lam of a(t) = max V / lam: the prior variance, capped by the readings' when it compensates.

        A fixed prior variance is used as given (the paper's a(t)), and so is a variance learned
        together with the width. A variance learned under a width given in the file is at most
        the field's variance as the readings show it (their sample variance less the noise
        variance, at least the noise variance): a fixed width too wide for the field cannot
        adapt, so the fit explains the field's variation with a variance several times the
        field's (lam ~300 for a field of variance ~30 under a width 4x too wide), which would
        put max V / lam below the threshold, and the fleet in Phase II, while the map is
        still far from the field.
        """
        est = self.estimator
        lam = float(est.kernel.variance)  # a learned kernel's current one
        if not (isinstance(est, LearningGP) and est.learns_variance_ and not est.learns_width_):
            return lam
        noise = float(est.noise_variance)
        spread = float(est.readings_variance_) - noise
        return min(lam, max(spread, noise))

    def a_of_t(self, max_variance: float) -> float:
        """a(t) of ``max_variance``, relative to :meth:`variance_scale`."""
        lam = self.variance_scale()
        return make_activation(self.config.activation, lam, self.config.activation_power)(
            max_variance
        )

    def density(self) -> NDArray[np.float64]:
        """The coverage density mu_tilde on the estimation grid, shape (G,).

        Phase I: the estimate clipped at 0. Phase II: the estimate on its significant regions
        (:func:`~ecfleet.missions.ec.phase2.significant_regions` with z :attr:`significance`;
        z = 0: the estimate clipped at 0), frozen at the switch if so configured.
        """
        if self._frozen_density is not None:
            return self._frozen_density
        mean = self.estimator.mean_
        if self.phase == 1 or self.significance <= 0.0:
            return np.maximum(mean, 0.0)
        sd = np.sqrt(self.estimator.variance_)
        everywhere = np.arange(len(self.grid))
        return significant_regions(
            self.estimator, self.grid, self.grid, everywhere, mean, sd, self.significance
        )

    def coverage_map(self) -> CoverageMap:
        """The Phase II density on the fine quadrature (:func:`~ecfleet.missions.ec.phase2.coverage_map`)."""
        if self._frozen_map is not None:
            return self._frozen_map
        if self._fine is None:
            self._fine = fine_grid(self.domain, self.grid)
        return coverage_map(self.estimator, self.grid, self._fine, self.significance)

    def max_variance(self) -> float:
        """The argument of a(t): max V over the grid, and over the boundary samples for ``domain``."""
        on_grid = float(self.estimator.variance_.max())
        if self.config.max_variance_over == "grid":
            return on_grid
        return max(on_grid, float(self.estimator.watched_variance_.max(initial=0.0)))

    def exploration(self) -> ExplorationSettings:
        """The ``info`` planner's settings, with the estimator's current length scale."""
        c = self.config
        ell = float(np.sqrt(self.estimator.kernel.width / 2.0))
        lam, s2 = self.estimator.kernel.variance, self.estimator.noise_variance
        return ExplorationSettings(
            max_speed=c.max_speed,
            accel=0.9 * c.max_accel,
            length_scale=ell,
            horizon=c.horizon,
            plan_period=c.plan_period,
            redundancy=lam / (lam + s2),
            threshold=c.threshold,
        )

    def plan(
        self,
        positions: NDArray[np.float64],
        rng: np.random.Generator,
        *,
        velocities: NDArray[np.float64] | None = None,
        goals: NDArray[np.float64] | None = None,
    ) -> Plan:
        """Decide the agents' next targets.

        Parameters
        ----------
        positions : array of shape (N, 2)
            Current agent positions, inside the domain.
        rng : numpy.random.Generator
            Source of Phase I randomness and of the global start's seeds.
        velocities, goals : arrays of shape (N, 2), optional
            ``info`` only: the agents' velocities and the goals they are flying to (default:
            at rest, at their positions).
        """
        x = check_points(positions, "positions", "ECPlanner.plan")
        self.k += 1
        variance = self.estimator.variance_
        max_var = self.max_variance()
        a = self.a_of_t(max_var)
        switching = self.phase == 1 and a < self.config.threshold and self.prior_settled()
        if switching:
            # Phase II: Lloyd with mu set to the estimate (paper, eq. phaseII).
            self.phase, self.switched_at = 2, self.k
            if self.config.phase2_density == "frozen":
                self._frozen_density = self.density()
                if self.config.phase2_start == "global" or self.asynchronous:
                    self._frozen_map = self.coverage_map()
        density = self.density()
        labels, d2 = partition(self.grid, x)  # geodesic on a non-convex domain
        c = centroids(self.grid, density, x, labels=labels)
        n = x.shape[0]
        refused = np.zeros(n, dtype=bool)
        replanned = np.ones(n, dtype=bool)
        complete = reassigned = False
        if self.asynchronous:
            v = np.zeros_like(x) if velocities is None else np.asarray(velocities, dtype=float)
            g = x.copy() if goals is None else np.asarray(goals, dtype=np.float64).copy()
            targets, replanned, complete, reassigned = self._asynchronous(
                x, v, g, c, a, switching, rng
            )
        elif switching and self.config.phase2_start == "global":
            cmap = self.coverage_map()
            tol = self.config.phase2_tolerance
            # The current positions are one of the starts (as in the asynchronous planner), so
            # the result is never worse on the density than continuing Lloyd from them.
            starts = self.config.global_starts
            targets = global_start(cmap, self.domain, x, starts, tol, rng, initial=x[None])[0]
            reassigned = True
        elif self.phase == 2:
            c = self._lloyd_step(x, c)
            complete = bool(np.max(np.linalg.norm(c - x, axis=1)) < self.config.phase2_tolerance)
            if complete and self._refitted():
                # As in the asynchronous planner: not final on a prior fitted before Phase II.
                c = self._lloyd_step(x, centroids(self.grid, self.density(), x, labels=labels))
                complete = False
            targets = x.copy() if complete else c
        elif self.config.name == "paper":
            targets, refused = self._paper_step(x, c, a, rng)
        else:
            max_step = self.config.step_mean + 3.0 * self.config.step_std
            targets = maxvar_step(
                x, labels, variance, domain=self.domain, grid=self.grid, max_step=max_step
            )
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
            replanned=replanned,
            refitted=self._refitted_at == self.k,
        )

    def _asynchronous(
        self,
        x: NDArray[np.float64],
        v: NDArray[np.float64],
        goals: NDArray[np.float64],
        c: NDArray[np.float64],
        a: float,
        switching: bool,
        rng: np.random.Generator,
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_], bool, bool]:
        """One planning round of ``info``: targets, which changed, complete, reassigned."""
        tol = self.config.phase2_tolerance
        if self.phase == 1:
            settings = self.exploration()
            replan = due(x, v, goals, settings)
            if np.any(replan):
                targets = choose_goals(
                    np.flatnonzero(replan),
                    x,
                    v,
                    goals,
                    self.grid.points,
                    self.estimator.variance_,
                    self._watched,
                    self.estimator.watched_variance_,
                    self.estimator.kernel.variance,
                    self._sites_of(x, rng),
                    a,
                    settings,
                    domain=self.domain,
                )
            else:
                targets = goals
            return targets, replan, False, False
        cmap = self.coverage_map()
        if switching and self.config.phase2_start == "global":
            starts = self.config.global_starts
            targets = global_start(cmap, self.domain, x, starts, tol, rng, initial=goals[None])[0]
            return targets, np.ones(x.shape[0], dtype=bool), False, True
        targets, cost = settle(cmap, self.domain, goals, tol)
        speed = np.linalg.norm(v, axis=1)
        # Lloyd runs on the goals; who flies to which goal is decided again, among the
        # vehicles at rest, from where they are. A vehicle held far from its goal by the
        # separation cells of a settled ring around it would otherwise stay there for good,
        # while a neighbour beside the goal could take it and leave its own place to the
        # newcomer. Vehicles in flight keep their goals: a swap would turn them around.
        still = np.flatnonzero(speed < tol)
        if still.size > 1:
            targets[still] = targets[still][match_sites(x[still], targets[still])]
        reassigned = False
        if (self.k - (self.switched_at or 0)) % REPLACE_EVERY == 0:
            # A cell emptied by the live estimate strands its vehicle: look for a better basin.
            starts = max(4, self.config.global_starts // 8)
            better, new_cost = global_start(
                cmap, self.domain, x, starts, tol, rng, initial=targets[None]
            )
            if new_cost < cost * (1.0 - REPLACE_GAIN):
                targets, reassigned = better, True
        settled = (
            np.max(np.linalg.norm(targets - goals, axis=1)) < tol
            and np.max(np.linalg.norm(targets - x, axis=1)) < tol
            and float(speed.max()) < tol
        )
        # The prior the formation settled on was fitted before most Phase II readings, which
        # gather on the mass the fleet covers: fit it again on them, and settle again on the
        # map it gives before the formation is final.
        if settled and self._refitted():
            targets = settle(self.coverage_map(), self.domain, goals, tol)[0]
            settled = False
        if settled and not self._searched(targets):
            # Before the formation is final: the switch's full search for a better basin, on
            # the map the fleet settled on (refined by every Phase II reading since the
            # switch; a few starts every REPLACE_EVERY rounds can miss it).
            better, new_cost = global_start(
                cmap, self.domain, x, self.config.global_starts, tol, rng, initial=targets[None]
            )
            self._final_search = targets.copy()
            if new_cost < cost * (1.0 - REPLACE_GAIN):
                targets, reassigned, settled = better, True, False
        moved = np.linalg.norm(targets - goals, axis=1) > 0.0
        return (goals if settled else targets), moved, bool(settled), reassigned

    def _lloyd_step(self, x: NDArray[np.float64], c: NDArray[np.float64]) -> NDArray[np.float64]:
        """Phase II's next sites from ``x`` (N, 2): ``c`` (N, 2), the estimation grid's centroids,
        or with the global start Lloyd's fixed point on the fine map."""
        if self.config.phase2_start == "global":
            return settle(self.coverage_map(), self.domain, x, self.config.phase2_tolerance)[0]
        return c

    def _refitted(self) -> bool:
        """Refit a learned prior last fitted on under 1 / FINAL_REFIT_GROWTH of the readings; if it moved."""
        est = self.estimator
        if self._frozen_density is not None or not isinstance(est, LearningGP) or not est.history_:
            return False  # a frozen map does not follow the prior; a fixed prior has no fit
        if est.n_measurements_ < FINAL_REFIT_GROWTH * est.history_[-1].readings:
            return False
        self._refitted_at = self.k
        return bool(est.refit().changed)

    def _searched(self, formation: NDArray[np.float64]) -> bool:
        """Whether the final full search already ran on ``formation`` (N, 2), within tolerance."""
        done = self._final_search
        return (
            done is not None
            and done.shape == formation.shape
            and float(np.max(np.linalg.norm(done - formation, axis=1)))
            < self.config.phase2_tolerance
        )

    def _sites_of(self, x: NDArray[np.float64], rng: np.random.Generator) -> NDArray[np.float64]:
        """Each vehicle's site in the best coverage of the current estimate, refreshed every few rounds.

        The exploitation goal of ``info``'s Phase I: multi-start Lloyd on the estimate clipped at
        0 (on the estimation grid; a few starts, the previous sites among them) matched to the
        vehicles ``x`` (N, 2) by least squared distance.
        """
        if self._sites is None or self._sites.shape != x.shape or self.k % REPLACE_EVERY == 0:
            density = np.maximum(self.estimator.mean_, 0.0)
            if not np.any(density > 0.0):
                density = np.ones_like(density)  # a blank map: the uniform coverage
            cmap = CoverageMap(self.grid, density)
            initial = None if self._sites is None or self._sites.shape != x.shape else self._sites
            starts = max(4, self.config.global_starts // 8)
            self._sites = global_start(
                cmap,
                self.domain,
                x,
                starts,
                self.config.phase2_tolerance,
                rng,
                initial=None if initial is None else initial[None],
            )[0]
        return self._sites

    def _paper_step(
        self, x: NDArray[np.float64], c: NDArray[np.float64], a: float, rng: np.random.Generator
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        cfg = self.config
        return paper_step(
            x,
            c,
            a,
            rng,
            domain=self.domain,
            grid=self.grid,
            estimator=self.estimator,
            analytic_gradient=cfg.variance_gradient == "analytic",
            sigma_c2=cfg.sigma_c2,
            sigma_delta2=cfg.sigma_delta2,
            direction_floor=cfg.direction_floor,
            step_mean=cfg.step_mean,
            step_std=cfg.step_std,
        )
