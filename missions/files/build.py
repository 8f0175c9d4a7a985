"""Build a mission's EC model (domain, grid, estimator, planner, motion) from its validated spec.

The reader's side of the boundary with the EC algorithm: everything the algorithm needs from a
mission file passes through here as plain values (:class:`~ecfleet.missions.ec.model.MissionModel`).
"""

from __future__ import annotations

from functools import partial
from typing import Any

import numpy as np

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.estimation.base import FieldEstimator
from ecfleet.estimation.factory import make_estimator
from ecfleet.estimation.hyper import Hyperparameters, bounds_for
from ecfleet.estimation.kernels import SquaredExponential
from ecfleet.estimation.learning import LearningGP
from ecfleet.missions.ec.model import MissionModel
from ecfleet.missions.ec.motion import (
    SAMPLE_STEP,
    TRACKING_MARGIN,
    FleetMotion,
    MotionLimits,
    area_motion,
)
from ecfleet.missions.ec.planner import ECPlanner
from ecfleet.missions.files.budget import resolve_kind, switch_at
from ecfleet.missions.files.config import MissionSpec

# [estimator] names of the learnable values -> LearningGP's parameter names.
_HYPER_NAMES = {
    "kernel_variance": "variance",
    "kernel_width": "width",
    "noise_variance": "noise_variance",
    "prior_mean": "mean",
}


def motion_limits(spec: MissionSpec) -> MotionLimits:
    """The reference motion of a mission: its [sim] speed and acceleration, its separation.

    References keep ``TRACKING_MARGIN`` (1.2) x ``mission.separation`` apart, so vehicles that
    track them within a metre keep the separation itself.
    """
    separation = TRACKING_MARGIN * spec.flight.separation
    return MotionLimits(spec.sim.max_speed, spec.sim.max_accel, separation)


def fleet_motion(spec: MissionSpec, domain: Domain) -> FleetMotion:
    """The mission's reference motion: replanned each ``plan_period``, held inside the domain.

    Each replan flies four planning periods (at least 2 s) toward the goals, then the
    stopping tail: a replan that comes late (a busy ground station) finds the fleet still
    flying, not braking. On a non-convex domain the legs follow in-area paths kept twice the
    arrival tolerance off the walls and the holes (:func:`~ecfleet.missions.ec.motion.area_motion`).
    """
    horizon = max(4.0 * spec.planner.plan_period, 2.0)
    clearance = 2.0 * spec.flight.arrival_tolerance
    return area_motion(motion_limits(spec), horizon, SAMPLE_STEP, domain, clearance)


def build_model(
    spec: MissionSpec,
    estimator_kind: str | None = None,
    rng: np.random.Generator | None = None,
) -> MissionModel:
    """Create the domain, grid, estimator and planner described by ``spec``.

    Parameters
    ----------
    spec : MissionSpec
    estimator_kind : str, optional
        Overrides ``spec.estimator.kind`` (one of the factory's ``ESTIMATORS``; "auto" is
        resolved by :func:`~ecfleet.missions.files.budget.resolve_kind`).
    rng : numpy.random.Generator, optional
        The learned prior's stream (subsamples and restarts of its fits); unused when every
        value is fixed. Default: seeded with 0.
    """
    domain = spec.domain()
    grid = QuadratureGrid.from_domain(domain, spec.estimator.grid_step)
    kind = resolve_kind(spec, estimator_kind)
    estimator = make_field_estimator(spec, kind, domain, grid, rng)
    planner = ECPlanner(spec.planner, domain, grid, estimator)
    interval = int(spec.log.get("estimate_interval", 1))
    motion = fleet_motion(spec, domain)
    return MissionModel(domain, grid, estimator, planner, motion, estimate_interval=interval)


def make_field_estimator(
    spec: MissionSpec,
    kind: str,
    domain: Domain,
    grid: QuadratureGrid,
    rng: np.random.Generator | None,
) -> FieldEstimator:
    """The mission's estimator: fixed prior, or one that learns what ``estimator.learn`` names.

    Learned values start at the spec's values (the file's first guesses, else the
    geometry-derived width with unit variance, noise 0.25 and zero mean) and are fitted
    within bounds set by the domain's diameter, the grid step and the readings' spread
    (:func:`~ecfleet.estimation.hyper.bounds_for`).
    """
    e = spec.estimator
    options = {"switch_at": switch_at(spec)} if kind == "switching" else {}
    if not e.learn:
        kernel = SquaredExponential(e.kernel_variance, e.kernel_width)
        return make_estimator(kind, kernel, e.noise_variance, grid.points, **options)
    values = {
        "variance": e.kernel_variance,
        "width": e.kernel_width,
        "noise_variance": e.noise_variance,
        "mean": e.prior_mean,
    }
    fixed = {_HYPER_NAMES[k]: v for k, v in e.as_values().items() if k not in e.learn}
    return LearningGP(
        kind,
        grid.points,
        Hyperparameters(**values),
        partial(bounds_for, domain.diameter, grid.step),
        rng if rng is not None else np.random.default_rng(0),
        fixed={name: values[name] for name in fixed},
        **options,
    )


def log_config(
    spec: MissionSpec, estimator_kind: str | None, run: dict[str, Any]
) -> dict[str, Any]:
    """The mission config stored in a log: the expanded spec, the estimator used, how it was run."""
    config = spec.to_dict()
    config["estimator"]["kind"] = resolve_kind(spec, estimator_kind)  # "auto" as decided
    config["run"] = dict(run)
    return config
