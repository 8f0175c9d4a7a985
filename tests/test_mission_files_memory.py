"""The parse-time memory estimate: refuses what would not fit, and bounds what the estimators take."""

from __future__ import annotations

import re
import tracemalloc

import numpy as np
import pytest

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.coverage.sampling import sample_uniform
from ecfleet.coverage.validation import ConfigError
from ecfleet.estimation.factory import make_estimator
from ecfleet.estimation.kernels import SquaredExponential
from ecfleet.missions.examples import example_path
from ecfleet.missions.files.budget import resolve_kind
from ecfleet.missions.files.config import MissionSpec, check_memory, load_mission
from ecfleet.missions.files.limits import MEMORY_CAP, memory_limit


def test_a_grid_too_fine_for_memory_is_refused_at_parse_time_with_the_fix() -> None:
    path = example_path("paper.toml")
    with pytest.raises(ConfigError) as info:
        load_mission(path, {"estimator": {"grid_step": 0.05}})  # 4 million cells on 100 m
    text = str(info.value)
    assert text.startswith(f"{path}: estimator.grid_step is too fine: ")
    assert "4000000 grid cells" in text and "limit" in text and "GiB" in text
    suggested = float(re.search(r"grid_step >= ([0-9.e+-]+)", text).group(1))  # type: ignore[union-attr]
    spec = load_mission(path, {"estimator": {"grid_step": suggested * 1.001}})
    assert check_memory(spec).estimator_bytes <= memory_limit()


def test_readings_that_outgrow_the_exact_estimator_point_to_local_and_bounded() -> None:
    path = example_path("paper.toml")
    overrides = {"mission": {"sampling": "continuous"}}
    with pytest.raises(
        ConfigError, match=r"estimator.kind is too large: .* use kind = \"local\" or \"bounded\""
    ):
        load_mission(path, overrides)
    bounded = load_mission(path, overrides | {"estimator": {"kind": "bounded"}})
    assert check_memory(bounded).estimator_bytes <= memory_limit()
    local = load_mission(path, overrides | {"estimator": {"kind": "local"}})
    assert check_memory(local).estimator_bytes <= memory_limit()
    with pytest.raises(ConfigError, match="estimator.kind is too large"):
        check_memory(bounded, "exact")  # a command-line --estimator exact is checked too


def test_the_limit_is_at_most_the_cap() -> None:
    assert 0 < memory_limit() <= MEMORY_CAP


def _peak_bytes(spec: MissionSpec, kind: str, rng: np.random.Generator) -> int:
    """Peak traced bytes of building the estimator and feeding it every reading the estimate counts."""
    domain = Domain.from_vertices(np.asarray(spec.vertices))
    grid = QuadratureGrid.from_domain(domain, spec.estimator.grid_step)
    e = spec.estimator
    count, iterations = spec.vehicles.count, spec.planner.max_iterations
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
    assert estimate.readings == spec.vehicles.count * 60
    peak = _peak_bytes(spec, kind, rng)
    assert peak <= estimate.estimator_bytes
    assert estimate.estimator_bytes < 50 * peak  # an estimate, not a blanket refusal


def test_the_square_kilometre_survey_flies_the_local_estimator_within_budget() -> None:
    spec = load_mission(example_path("survey-1km.toml"))
    assert spec.vehicles.count == 200 and resolve_kind(spec) == "local"
    assert check_memory(spec).estimator_bytes <= 1 << 30  # its band: a few hundred MB
