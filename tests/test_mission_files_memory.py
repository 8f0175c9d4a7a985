"""The parse-time memory estimate: refuses what would not fit, and bounds what the estimators take."""

from __future__ import annotations

import math
import re
import tracemalloc

import numpy as np
import pytest

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.coverage.sampling import sample_uniform
from ecfleet.errors import ConfigError
from ecfleet.estimation.factory import make_estimator
from ecfleet.estimation.kernels import SquaredExponential
from ecfleet.missions.examples import example_path
from ecfleet.missions.files.budget import resolve_kind, switch_at
from ecfleet.missions.files.config import MissionSpec, check_memory, load_mission
from ecfleet.missions.files.limits import MEMORY_CAP, memory_limit


def test_a_grid_too_fine_for_memory_is_refused_at_parse_time_with_the_fix() -> None:
    path = example_path("paper.toml")
    # The bounded estimator's dense eigendecomposition grows as the square of the grid: 4
    # million cells on 100 m need hundreds of TiB (the default "auto" flies the local band).
    bounded = {"kind": "bounded"}
    with pytest.raises(ConfigError) as info:
        load_mission(path, {"estimator": bounded | {"grid_step": 0.05}})
    text = str(info.value)
    assert text.startswith(f"{path}: estimator.grid_step is too fine: ")
    assert "4000000 grid cells" in text and "limit" in text and "GiB" in text
    suggested = float(re.search(r"grid_step >= ([0-9.e+-]+)", text).group(1))  # type: ignore[union-attr]
    spec = load_mission(path, {"estimator": bounded | {"grid_step": suggested * 1.001}})
    assert check_memory(spec).estimator_bytes <= memory_limit()


def test_readings_that_outgrow_the_exact_estimator_point_to_fewer_iterations_or_auto() -> None:
    path = example_path("paper.toml")
    # The synchronous paper planner with continuous sampling: every reading of each step of up
    # to step_timeout seconds, 600 iterations of 8 vehicles: far more than an exact GP holds.
    overrides = {"planner": {"name": "paper"}, "mission": {"sampling": "continuous"}}
    exact = overrides | {"estimator": {"kind": "exact"}}
    with pytest.raises(ConfigError) as info:
        load_mission(path, exact)
    text = str(info.value)
    assert text.startswith(f"{path}: planner.max_iterations is too large for the exact estimator: ")
    assert 'estimator.kind = "auto"' in text
    most = int(re.search(r"use max_iterations <= (\d+)", text).group(1))  # type: ignore[union-attr]
    assert 1 <= most < 600
    fits = load_mission(path, exact | {"planner": {"name": "paper", "max_iterations": most}})
    assert check_memory(fits).estimator_bytes <= memory_limit()
    with pytest.raises(ConfigError, match="planner.max_iterations is too large"):
        load_mission(path, exact | {"planner": {"name": "paper", "max_iterations": most + 1}})
    for kind in ("auto", "bounded", "local"):
        spec = load_mission(path, overrides | {"estimator": {"kind": kind}})
        assert check_memory(spec).estimator_bytes <= memory_limit()
    bounded = load_mission(path, overrides | {"estimator": {"kind": "bounded"}})
    with pytest.raises(ConfigError, match="planner.max_iterations is too large"):
        check_memory(bounded, "exact")  # a command-line --estimator exact is checked too


def test_the_limit_is_at_most_the_cap() -> None:
    assert 0 < memory_limit() <= MEMORY_CAP


def _peak_bytes(spec: MissionSpec, kind: str, per_vehicle: int, rng: np.random.Generator) -> int:
    """Peak traced bytes of building the estimator and feeding it every reading the estimate counts.

    ``per_vehicle`` readings of each vehicle per iteration.
    """
    domain = Domain.from_vertices(np.asarray(spec.vertices))
    grid = QuadratureGrid.from_domain(domain, spec.estimator.grid_step)
    e = spec.estimator
    count, iterations = spec.vehicles.count * per_vehicle, spec.planner.max_iterations
    tracemalloc.start()
    try:
        est = make_estimator(
            kind,
            SquaredExponential(e.kernel_variance, e.kernel_width),
            e.noise_variance,
            grid.points,
        )
        for _ in range(iterations):
            x = sample_uniform(domain, count, rng)
            est.update(x, rng.standard_normal(count))
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.mark.parametrize(("name", "kind"), [("paper.toml", "exact"), ("hexagon.toml", "bounded")])
def test_the_estimate_bounds_the_estimators_peak(
    name: str, kind: str, rng: np.random.Generator
) -> None:
    spec = load_mission(
        example_path(name), {"planner": {"max_iterations": 60}, "estimator": {"kind": kind}}
    )
    estimate = check_memory(spec)
    # The info planner with continuous sampling: the readings of one planning round per vehicle.
    assert spec.planner.name == "info" and spec.flight.sampling == "continuous"
    assert spec.truth is not None
    per_vehicle = math.ceil(spec.truth.sensor_rate_hz * spec.planner.plan_period)
    assert estimate.readings == spec.vehicles.count * 60 * per_vehicle
    peak = _peak_bytes(spec, kind, per_vehicle, rng)
    assert peak <= estimate.estimator_bytes
    assert estimate.estimator_bytes < 50 * peak  # an estimate, not a blanket refusal


def test_the_square_kilometre_survey_flies_the_switching_estimator_within_budget() -> None:
    spec = load_mission(example_path("survey-1km.toml"))
    assert spec.vehicles.count == 200 and resolve_kind(spec) == "switching"
    estimate = check_memory(spec)
    # Exact for the readings that fit, then the local band: counted at the switch, far below
    # the mission's readings bound.
    assert estimate.readings == switch_at(spec) < check_memory(spec, "local").readings
    assert estimate.estimator_bytes <= 1 << 30  # a few hundred MB
