"""make_estimator: builds each kind, all satisfy the FieldEstimator contract; the "auto" rule."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ecfleet.errors import ParameterError
from ecfleet.estimation.base import FieldEstimator
from ecfleet.estimation.bounded import BoundedGP
from ecfleet.estimation.exact import ExactGP
from ecfleet.estimation.factory import (
    AUTO_EXACT_WORK,
    ESTIMATORS,
    EXACT_ROUND_WORK,
    make_estimator,
)
from ecfleet.estimation.kernels import SquaredExponential
from ecfleet.estimation.local import MIN_NOISE_RATIO, LocalGP
from ecfleet.estimation.switching import SwitchingGP
from ecfleet.missions.cli.exits import exit_code
from ecfleet.missions.examples import example_path
from ecfleet.missions.files.budget import resolve_kind, switch_at
from ecfleet.missions.files.config import check_memory, load_mission, preset_mission
from ecfleet.missions.files.limits import memory_limit

KINDS = {"exact": ExactGP, "bounded": BoundedGP, "local": LocalGP, "switching": SwitchingGP}
# switching: exact for three readings, so the tests below see it before and after its switch.
OPTIONS: dict[str, dict[str, int]] = {"switching": {"switch_at": 3}}

GRID = np.column_stack([np.repeat(np.linspace(0, 1, 6), 6), np.tile(np.linspace(0, 1, 6), 6)])


def test_every_listed_kind_is_built_or_is_auto() -> None:
    assert set(ESTIMATORS) == {"auto", *KINDS}


@pytest.mark.parametrize("kind", KINDS)
def test_each_kind_is_a_field_estimator(kind: str, rng: np.random.Generator) -> None:
    est = make_estimator(kind, SquaredExponential(1.0, 0.05), 0.1, GRID, **OPTIONS.get(kind, {}))
    assert isinstance(est, FieldEstimator)
    assert isinstance(est, KINDS[kind])
    x = rng.uniform(0, 1, (5, 2))
    est.update(x, np.sin(x[:, 0]))
    assert est.n_measurements_ == 5
    assert est.mean_.shape == est.variance_.shape == (36,)
    # Never above the prior (1.0) beyond rounding; lowered where the readings are. (A cell far
    # from all five readings keeps the prior: "max < 1" is not a property of the posterior.)
    assert est.max_variance_ == est.variance_.max() <= 1.0 + 1e-9
    assert est.variance_.min() < 0.9
    assert est.variance_gradient(x).shape == (5, 2)


def test_options_reach_the_estimator() -> None:
    est = make_estimator("bounded", SquaredExponential(), 0.1, GRID, inducing=GRID[::2])
    assert isinstance(est, BoundedGP) and est.inducing.shape == (18, 2)
    local = make_estimator("local", SquaredExponential(), 0.1, GRID, step=0.1)
    assert isinstance(local, LocalGP) and local.lattice.step == 0.1


def test_auto_in_a_mission_file_is_resolved_by_size() -> None:
    """A file without [estimator] kind gets "auto": switching, its exact part sized to fit."""
    paper = preset_mission("paper", {"estimator": {"kind": "auto"}})
    assert resolve_kind(paper) == "switching"
    assert resolve_kind(paper, "bounded") == "bounded"  # a command-line override wins
    km = {
        "domain": {"vertices": [[0.0, 0.0], [1000.0, 0.0], [1000.0, 1000.0], [0.0, 1000.0]]},
        "vehicles": {"count": 200},
        "mission": {"altitude_step": 0.0},
        "estimator": {"kind": "auto", "kernel_width": 200.0, "grid_step": 5.0},
        "planner": {"max_iterations": 60, "step_mean": 30.0, "step_std": 15.0},
        "truth": {"bumps": [{"centre": [300.0, 350.0], "amplitude": 20.0, "width": 8000.0}]},
    }
    spec = preset_mission("paper", km)
    assert resolve_kind(spec) == "switching"
    estimate = check_memory(spec)  # exact until a round's update gets slow, then local
    assert estimate.cells == 40000 and estimate.estimator_bytes <= memory_limit()
    # 200 vehicles read 200 readings a round: exact while n^2 x 200 <= EXACT_ROUND_WORK.
    assert switch_at(spec) == min(math.isqrt(EXACT_ROUND_WORK // 200), AUTO_EXACT_WORK // 40000)
    assert estimate.readings == switch_at(spec)
    hexagon = load_mission(example_path("hexagon.toml"), {"estimator": {"kind": "auto"}})
    assert resolve_kind(hexagon) == "switching"


def test_unknown_kind_message() -> None:
    with pytest.raises(ParameterError) as info:
        make_estimator("sparse", SquaredExponential(), 0.1, GRID)
    assert str(info.value) == (
        "The 'kind' parameter of make_estimator must be one of "
        "'exact', 'bounded', 'local', 'switching'. Got 'sparse' instead."
    )
    assert exit_code(info.value) == 2


def test_option_of_another_kind_is_rejected() -> None:
    with pytest.raises(ParameterError) as info:
        make_estimator("exact", SquaredExponential(), 0.1, GRID, inducing=GRID)
    assert str(info.value).startswith(
        "The 'inducing' parameter of make_estimator must be absent (options of 'exact': capacity)."
    )


@pytest.mark.parametrize("kind", KINDS)
def test_predict_mean_is_the_mean_of_predict(kind: str, rng: np.random.Generator) -> None:
    step = 0.1
    s = np.arange(step / 2, 1.0, step)
    north, east = np.meshgrid(s, s, indexing="ij")
    grid = np.column_stack([north.ravel(), east.ravel()])
    est = make_estimator(kind, SquaredExponential(1.0, 0.05), 0.2, grid, **OPTIONS.get(kind, {}))
    fine = np.arange(-0.1, 1.1, step / 5)  # a quadrature grid 5x finer, clipped to a disc
    north, east = np.meshgrid(fine, fine, indexing="ij")
    lattice = np.column_stack([north.ravel(), east.ravel()])
    lattice = lattice[np.hypot(lattice[:, 0] - 0.5, lattice[:, 1] - 0.5) <= 0.55]
    scattered = rng.uniform(-0.2, 1.2, (500, 2))
    np.testing.assert_array_equal(est.predict_mean(scattered), 0.0)  # the prior
    est.watch(np.zeros((0, 2)))  # an empty watch set is valid for every kind
    for _ in range(3):  # a cached solve must follow the updates
        x = rng.uniform(0.0, 1.0, (40, 2))
        est.update(x, 3.0 * np.sin(4.0 * x[:, 0]) + rng.normal(0.0, 0.4, 40))
        for points in (lattice, scattered):
            np.testing.assert_allclose(
                est.predict_mean(points), est.predict(points)[0], rtol=0, atol=1e-9
            )
    assert est.predict_mean(np.zeros((0, 2))).shape == (0,)


def test_switching_is_exact_up_to_its_limit_then_local_from_every_reading(
    rng: np.random.Generator,
) -> None:
    kernel, noise = SquaredExponential(2.0, 0.05), 0.02  # noise below the local band's floor
    est = SwitchingGP(kernel, noise, GRID, switch_at=30)
    exact = ExactGP(kernel, noise, GRID)
    watched = rng.uniform(0, 1, (4, 2))
    est.watch(watched)
    exact.watch(watched)
    batches = [rng.uniform(0, 1, (10, 2)) for _ in range(5)]
    for x in batches[:3]:  # 30 readings: still exact
        y = np.cos(3 * x[:, 1])
        est.update(x, y)
        exact.update(x, y)
    np.testing.assert_array_equal(est.mean_, exact.mean_)
    np.testing.assert_array_equal(est.watched_variance_, exact.watched_variance_)
    weights = rng.uniform(0, 1, (GRID.shape[0], 2))
    np.testing.assert_array_equal(
        est.covariance_quadratic(weights), exact.covariance_quadratic(weights)
    )
    assert est.switched_after_ is None
    for x in batches[3:]:
        est.update(x, np.cos(3 * x[:, 1]))
    assert est.switched_after_ == 40 and est.n_measurements_ == 50
    local = LocalGP(kernel, MIN_NOISE_RATIO * kernel.variance, GRID)
    local.watch(watched)
    everything = np.concatenate(batches)
    local.update(everything[:40], np.cos(3 * everything[:40, 1]))
    local.update(everything[40:], np.cos(3 * everything[40:, 1]))
    assert est.noise_variance == MIN_NOISE_RATIO * kernel.variance
    np.testing.assert_allclose(est.mean_, local.mean_, rtol=0, atol=1e-12)
    np.testing.assert_allclose(est.watched_variance_, local.watched_variance_, rtol=0, atol=1e-12)
    with pytest.raises(NotImplementedError):
        est.covariance_quadratic(weights)


def test_switching_needs_its_limit() -> None:
    with pytest.raises(ParameterError, match="switch_at"):
        make_estimator("switching", SquaredExponential(), 0.1, GRID)
