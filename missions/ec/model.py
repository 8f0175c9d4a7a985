"""The pure pieces of one mission (domain, grid, estimator, planner, reference motion).

The mission-file reader builds it (:func:`~ecfleet.missions.files.build.build_model`); the EC
algorithm takes it as plain values and never reads a mission file.
"""

from __future__ import annotations

from dataclasses import dataclass

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.estimation.base import FieldEstimator
from ecfleet.missions.ec.motion import FleetMotion
from ecfleet.missions.ec.planner import ECPlanner


@dataclass
class MissionModel:
    """The computational side of one mission: domain, grid, estimator, planner, reference motion.

    Attributes
    ----------
    domain : Domain
    grid : QuadratureGrid
        The estimation grid (posterior mean and variance live on its points).
    estimator : FieldEstimator
    planner : ECPlanner
    motion : FleetMotion
        The fleet's reference motion (speed, acceleration, separation, fence).
    estimate_interval : int
        Log the posterior grid every this many iterations (and at the last).
    """

    domain: Domain
    grid: QuadratureGrid
    estimator: FieldEstimator
    planner: ECPlanner
    motion: FleetMotion
    estimate_interval: int = 1
