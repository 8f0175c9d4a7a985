"""The EC planner on an area with holes: Phase I refuses paths out of the area, targets stay in it, simulate runs."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest
import shapely

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.coverage.sampling import start_formation
from ecfleet.estimation.exact import ExactGP
from ecfleet.estimation.kernels import SquaredExponential
from ecfleet.missions.ec.planner import ECPlanner, PlannerConfig
from ecfleet.missions.files.config import parse_mission
from ecfleet.missions.run.simulate import run_simulation

# A wall (a thin hole) across the unit square, north 0.50-0.52, east 0.1-0.9.
WALL = [[0.50, 0.1], [0.52, 0.1], [0.52, 0.9], [0.50, 0.9]]


def _planner(name: str, domain: Domain, **options: Any) -> ECPlanner:
    grid = QuadratureGrid.from_domain(domain, 0.04)
    gp = ExactGP(SquaredExponential(1.0, 0.02), 0.25, grid.points)
    cfg = PlannerConfig(
        name=name,
        phase2_start="local",
        max_variance_over="grid",
        step_mean=0.1,
        step_std=0.05,
        phase2_tolerance=1e-3,
        **options,
    )
    return ECPlanner(cfg, domain, grid, gp)


def test_paper_steps_across_a_hole_are_refused(rng: np.random.Generator) -> None:
    domain = Domain.from_vertices([[0, 0], [1, 0], [1, 1], [0, 1]], holes=[WALL])
    planner = _planner("paper", domain, direction_floor=0.9)  # mostly uniform directions
    x = np.array([[0.47, 0.5], [0.55, 0.3], [0.2, 0.2]])
    crossing = 0
    for _ in range(60):
        plan = planner.plan(x, rng)
        assert np.all(domain.covers_segments(x, plan.targets))  # no accepted path leaves
        moved = np.any(plan.targets != x, axis=1)
        assert not np.any(moved & plan.refused)
        # Vehicle 0 is 0.03 below the wall and 0.47 from the outline: a step of it refused
        # (the steps are 0.1 +- 0.05 long) crossed the wall.
        crossing += int(plan.refused[0])
    assert crossing > 0


def test_maxvar_and_info_goals_have_straight_paths_in_the_area(rng: np.random.Generator) -> None:
    domain = Domain.from_vertices([[0, 0], [1, 0], [1, 1], [0, 1]], holes=[WALL])
    x = np.array([[0.45, 0.5], [0.57, 0.5], [0.1, 0.9]])
    maxvar = _planner("maxvar", domain)
    for _ in range(10):
        plan = maxvar.plan(x, rng)
        assert np.all(domain.covers_segments(x, plan.targets))
        x = plan.targets
    info = _planner("info", domain, horizon=0.5, length_scale=0.1, max_speed=1.0, max_accel=1.0)
    x = np.array([[0.45, 0.5], [0.57, 0.5], [0.1, 0.9]])
    plan = info.plan(x, rng)
    replanned = plan.replanned if plan.replanned is not None else np.ones(len(x), dtype=bool)
    assert np.any(replanned)
    assert np.all(domain.covers_segments(x[replanned], plan.targets[replanned]))


class _Sink:
    """A mission log in memory: the records and the partition cells."""

    def __init__(self) -> None:
        self.records: list[Any] = []
        self.cells: list[list[Any]] = []

    def event(self, event: Any) -> None:
        pass

    def measurement(self, *args: Any) -> None:
        pass

    def iteration(self, time: float, record: Any) -> None:
        self.records.append(record)

    def estimate(self, *args: Any) -> None:
        pass

    def partition(self, time: float, k: int, vehicles: list[int], cells: list[Any]) -> None:
        self.cells.append(cells)


@pytest.mark.parametrize("seed", [3])
def test_simulate_runs_end_to_end_on_an_area_with_holes(seed: int) -> None:
    # The outline is convex (the flight model holds vehicles inside a convex fence), the
    # holes make the domain non-convex: the planner's coverage is geodesic.
    spec = parse_mission(
        {
            "domain": {"vertices": [[0, 0], [60, 0], [60, 60], [0, 60]]},
            "vehicles": {"count": 3},
            "truth": {"bumps": [{"centre": [15, 45], "amplitude": 10, "width": 150}]},
            "planner": {"max_iterations": 40},
        },
        "<holes>",
    )
    holes = (((20.0, 20.0), (35.0, 20.0), (35.0, 35.0), (20.0, 35.0)),)
    spec = dataclasses.replace(spec, holes=holes)
    domain = spec.domain()
    assert not domain.is_convex
    starts = start_formation(domain, 3, 5.0)
    spec = dataclasses.replace(
        spec, vehicles=dataclasses.replace(spec.vehicles, starts=tuple(map(tuple, starts)))
    )
    sink = _Sink()
    summary = run_simulation(spec, np.random.default_rng(seed), log=sink, reference=None)
    assert summary.iterations_total >= 1
    for record in sink.records:
        assert np.all(domain.contains(record.targets))
    for cells in sink.cells:
        assert all(isinstance(c, shapely.Polygon) and c.is_valid for c in cells)
        assert sum(c.area for c in cells) <= domain.area * (1 + 1e-9)
