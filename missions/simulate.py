"""In-process EC runs with ideal agents: each iteration every agent reaches its point and measures once."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ecfleet.coverage.fields import GaussianBumps
from ecfleet.coverage.sampling import sample_uniform
from ecfleet.coverage.validation import ConfigError
from ecfleet.missions.config import MissionSpec, truth_field
from ecfleet.missions.planner import Plan
from ecfleet.missions.reference import best_known
from ecfleet.missions.setup import MissionModel, build_model


@dataclass(frozen=True)
class IterationData:
    """What one EC iteration saw and decided (passed to the observer)."""

    k: int
    positions: NDArray[np.float64]
    values: NDArray[np.float64]
    plan: Plan


@dataclass
class SimulationResult:
    """Outcome of one run; :meth:`summary` gives the JSON keys of ``ecfleet simulate --json``."""

    iterations_to_phase2: int | None
    iterations_total: int
    measurements: int
    coverage_cost_ratio: float
    rmse: float
    max_variance: float
    distance_travelled: float
    final_cost: float
    best_known_cost: float
    final_positions: NDArray[np.float64]
    completed: bool

    def summary(self) -> dict[str, Any]:
        """JSON-able summary with the documented keys (``wall_s`` is added by the caller)."""
        return {
            "iterations_to_phase2": self.iterations_to_phase2,
            "iterations_total": self.iterations_total,
            "measurements": self.measurements,
            "coverage_cost_ratio": self.coverage_cost_ratio,
            "rmse": self.rmse,
            "max_variance": self.max_variance,
            "distance_travelled": self.distance_travelled,
            "final_cost": self.final_cost,
            "best_known_cost": self.best_known_cost,
            "final_positions": self.final_positions.tolist(),
            "completed": self.completed,
        }


def initial_positions(
    spec: MissionSpec, model: MissionModel, rng: np.random.Generator
) -> NDArray[np.float64]:
    """``vehicles.starts`` if given, else uniform random points in the domain (the paper's choice)."""
    if spec.vehicles.starts:
        return np.asarray(spec.vehicles.starts, dtype=np.float64)
    return sample_uniform(model.domain, spec.vehicles.count, rng)


def run_simulation(
    spec: MissionSpec,
    rng: np.random.Generator,
    *,
    estimator_kind: str | None = None,
    observer: Callable[[MissionModel, IterationData], None] | None = None,
) -> SimulationResult:
    """Run the EC algorithm (paper, Algorithm EC) with ideal agents against ``spec.truth``.

    Each iteration: every agent measures the true field at its position with Gaussian
    noise, the estimator takes the batch, the planner gives the next positions, the
    agents are there at the next iteration. Stops when Phase II converges or after
    ``planner.max_iterations``.

    Parameters
    ----------
    spec : MissionSpec
        Must have a [truth] table.
    rng : numpy.random.Generator
        The only randomness (initial positions, noise, Phase I steps): a seed reproduces a run bit for bit.
    estimator_kind : str, optional
        Overrides the spec's estimator.
    observer : callable, optional
        Called after every iteration with the model and an :class:`IterationData`.
    """
    if spec.truth is None:
        raise ConfigError(
            spec.source, "truth", "is missing; a simulation needs a [truth] field to measure"
        )
    model = build_model(spec, estimator_kind)
    field_fn = truth_field(spec.truth)
    x = initial_positions(spec, model, rng)
    distance = 0.0
    plan: Plan | None = None
    for _ in range(spec.planner.max_iterations):
        values = field_fn(x) + spec.truth.noise_std * rng.standard_normal(x.shape[0])
        model.estimator.update(x, values)
        plan = model.planner.plan(x, rng)
        if observer is not None:
            observer(model, IterationData(plan.k, x.copy(), values, plan))
        if plan.complete:
            break
        distance += float(np.linalg.norm(plan.targets - x, axis=1).sum())
        x = plan.targets
    assert plan is not None
    return _result(model, field_fn, x, plan, distance)


def _result(
    model: MissionModel,
    field_fn: GaussianBumps,
    x: NDArray[np.float64],
    plan: Plan,
    distance: float,
) -> SimulationResult:
    """Score the final state against the truth: cost ratio on the fine grid, area-weighted RMSE."""
    ref = best_known(model.domain, field_fn, x.shape[0])
    final_cost = ref.cost_of(x)
    truth_on_grid = field_fn(model.grid.points)
    err2 = model.grid.integrate((model.estimator.mean_ - truth_on_grid) ** 2) / model.domain.area
    return SimulationResult(
        iterations_to_phase2=model.planner.switched_at,
        iterations_total=plan.k,
        measurements=model.estimator.n_measurements_,
        coverage_cost_ratio=final_cost / ref.cost,
        rmse=float(np.sqrt(err2)),
        max_variance=float(model.estimator.max_variance_),
        distance_travelled=distance,
        final_cost=final_cost,
        best_known_cost=ref.cost,
        final_positions=x.copy(),
        completed=plan.complete,
    )
