"""Build the pure pieces of a mission (domain, grid, estimator, planner) from its validated spec."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.estimation.base import FieldEstimator
from ecfleet.estimation.factory import make_estimator
from ecfleet.estimation.kernels import SquaredExponential
from ecfleet.missions.ec.planner import ECPlanner
from ecfleet.missions.files.budget import resolve_kind
from ecfleet.missions.files.config import MissionSpec


@dataclass
class MissionModel:
    """The computational side of one mission: domain, estimation grid, estimator and planner."""

    spec: MissionSpec
    domain: Domain
    grid: QuadratureGrid
    estimator: FieldEstimator
    planner: ECPlanner


def build_model(spec: MissionSpec, estimator_kind: str | None = None) -> MissionModel:
    """Create the domain, grid, estimator and planner described by ``spec``.

    Parameters
    ----------
    spec : MissionSpec
    estimator_kind : str, optional
        Overrides ``spec.estimator.kind`` (one of the factory's ``ESTIMATORS``; "auto" is
        resolved by :func:`~ecfleet.missions.files.budget.resolve_kind`).
    """
    domain = Domain.from_vertices(np.asarray(spec.vertices, dtype=np.float64))
    grid = QuadratureGrid.from_domain(domain, spec.estimator.grid_step)
    kernel = SquaredExponential(spec.estimator.kernel_variance, spec.estimator.kernel_width)
    estimator = make_estimator(
        resolve_kind(spec, estimator_kind), kernel, spec.estimator.noise_variance, grid.points
    )
    planner = ECPlanner(spec.planner, domain, grid, estimator)
    return MissionModel(spec, domain, grid, estimator, planner)
