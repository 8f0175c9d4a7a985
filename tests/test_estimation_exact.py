"""ExactGP: agrees with the paper's literal formulas, batch-size invariant, and validates input."""

from __future__ import annotations

import numpy as np
import pytest

from ecfleet.coverage.fields import paper_field
from ecfleet.errors import ParameterError
from ecfleet.estimation.base import EstimationError, FieldEstimator
from ecfleet.estimation.direct import posterior_direct
from ecfleet.estimation.exact import ExactGP
from ecfleet.estimation.kernels import SquaredExponential
from ecfleet.missions.cli.exits import exit_code

KERNEL = SquaredExponential(1.0, 0.02)


def unit_grid(step: float = 0.05) -> np.ndarray:
    s = np.linspace(0.0, 1.0, round(1 / step) + 1)
    north, east = np.meshgrid(s, s, indexing="ij")
    return np.column_stack([north.ravel(), east.ravel()])


def data(rng: np.random.Generator, n: int, s2: float) -> tuple[np.ndarray, np.ndarray]:
    x = rng.uniform(0.0, 1.0, (n, 2))
    return x, paper_field()(x) + rng.normal(0.0, np.sqrt(s2), n)


def feed(est: FieldEstimator, x: np.ndarray, y: np.ndarray, sizes: list[int]) -> None:
    start = 0
    for b in sizes:
        est.update(x[start : start + b], y[start : start + b])
        start += b
    assert start == len(x)


@pytest.mark.parametrize("s2", [1e-1, 1e-3])
def test_exact_matches_direct_in_many_batch_sizes(rng: np.random.Generator, s2: float) -> None:
    grid = unit_grid()
    sizes = [1, 50, 8, 1, 3, 300, 1, 8, 128]  # crosses the solver's 256-row blocks
    x, y = data(rng, sum(sizes), s2)
    est = ExactGP(KERNEL, s2, grid)
    feed(est, x, y, sizes)
    mean, var = posterior_direct(KERNEL, s2, x, y, grid)
    scale = np.abs(y).max()
    np.testing.assert_allclose(est.mean_, mean, rtol=0, atol=1e-8 * scale)
    np.testing.assert_allclose(est.variance_, var, rtol=0, atol=1e-8)
    points = rng.uniform(-0.1, 1.1, (40, 2))
    pm, pv = est.predict(points)
    dm, dv = posterior_direct(KERNEL, s2, x, y, points)
    np.testing.assert_allclose(pm, dm, rtol=0, atol=1e-8 * scale)
    np.testing.assert_allclose(pv, dv, rtol=0, atol=1e-8)
    assert est.n_measurements_ == len(x)


def test_incremental_equals_one_batch(rng: np.random.Generator) -> None:
    grid = unit_grid(0.1)
    x, y = data(rng, 120, 1e-2)
    one, many = ExactGP(KERNEL, 1e-2, grid), ExactGP(KERNEL, 1e-2, grid, capacity=1)
    one.update(x, y)
    feed(many, x, y, [1] * 40 + [8] * 10)
    np.testing.assert_allclose(many.mean_, one.mean_, atol=1e-9 * np.abs(y).max(), rtol=0)
    np.testing.assert_allclose(many.variance_, one.variance_, atol=1e-9, rtol=0)


def test_prior_state_and_empty_batch() -> None:
    grid = unit_grid(0.25)
    kernel = SquaredExponential(3.0, 0.1)
    est = ExactGP(kernel, 0.5, grid)
    np.testing.assert_array_equal(est.mean_, 0.0)
    np.testing.assert_array_equal(est.variance_, 3.0)
    assert est.max_variance_ == 3.0
    est.update(np.zeros((0, 2)), np.zeros(0))
    assert est.n_measurements_ == 0
    np.testing.assert_array_equal(est.variance_, 3.0)
    mean, var = est.predict([[0.3, 0.4], [5.0, 5.0]])
    np.testing.assert_array_equal(mean, 0.0)
    np.testing.assert_array_equal(var, 3.0)
    np.testing.assert_array_equal(est.variance_gradient([[0.3, 0.4]]), 0.0)


def test_variance_never_increases(rng: np.random.Generator) -> None:
    grid = unit_grid(0.1)
    est = ExactGP(KERNEL, 1e-2, grid)
    previous = est.variance_.copy()
    for _ in range(12):
        x, y = data(rng, int(rng.integers(1, 9)), 1e-2)
        est.update(x, y)
        assert np.all(est.variance_ <= previous + 1e-12)
        assert est.max_variance_ == est.variance_.max()
        previous = est.variance_.copy()


def test_variance_gradient_matches_finite_differences(rng: np.random.Generator) -> None:
    est = ExactGP(KERNEL, 1e-2, unit_grid(0.1))
    x, y = data(rng, 60, 1e-2)
    est.update(x, y)
    points = rng.uniform(0.0, 1.0, (15, 2))
    h = 1e-6
    fd = np.stack(
        [
            (est.predict(points + h * e)[1] - est.predict(points - h * e)[1]) / (2 * h)
            for e in np.eye(2)
        ],
        axis=-1,
    )
    np.testing.assert_allclose(est.variance_gradient(points), fd, rtol=0, atol=1e-6)


def test_state_is_read_only(rng: np.random.Generator) -> None:
    est = ExactGP(KERNEL, 1e-2, unit_grid(0.5))
    est.update(*data(rng, 3, 1e-2))
    for arr in (est.mean_, est.variance_, est.grid):
        with pytest.raises(ValueError, match="read-only"):
            arr[0] = 1.0


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (
            lambda e: e.update(np.zeros((2, 2)), np.zeros(3)),
            "The 'values' parameter of ExactGP.update must be an array of shape (2,). Got 'shape (3,)' instead.",
        ),
        (
            lambda e: e.update([[0.0, np.nan]], [1.0]),
            "The 'points' parameter of ExactGP.update must be finite (no NaN or inf). Got 'non-finite values' instead.",
        ),
        (
            lambda e: e.predict(np.zeros((2, 3))),
            "The 'points' parameter of ExactGP.predict must be an array of shape (n, 2). Got 'shape (2, 3)' instead.",
        ),
    ],
)
def test_validation_messages(call, message: str) -> None:
    est = ExactGP(KERNEL, 1e-2, unit_grid(0.5))
    with pytest.raises(ParameterError) as info:
        call(est)
    assert str(info.value) == message
    assert est.n_measurements_ == 0


def test_constructor_validation() -> None:
    with pytest.raises(
        ParameterError,
        match=r"^The 'noise_variance' parameter of ExactGP must be a float > 0\. Got -1\.0 instead\.$",
    ):
        ExactGP(KERNEL, -1.0, unit_grid(0.5))
    with pytest.raises(
        ParameterError, match=r"^The 'kernel' parameter of ExactGP must be a SquaredExponential\."
    ):
        ExactGP(None, 1.0, unit_grid(0.5))  # type: ignore[arg-type]
    with pytest.raises(
        ParameterError, match=r"^The 'grid' parameter of ExactGP must be a non-empty array"
    ):
        ExactGP(KERNEL, 1.0, np.zeros((0, 2)))


def test_lost_positive_definiteness_is_an_estimation_error() -> None:
    # Duplicate points with a noise variance far below round-off of lam: not factorisable.
    est = ExactGP(KERNEL, 1e-300, unit_grid(0.5))
    with pytest.raises(EstimationError) as info:
        est.update(np.full((3, 2), 0.5), np.ones(3))
    assert exit_code(info.value) == 1  # a failure at run time, not bad input
    assert str(info.value).startswith("The 'noise_variance' parameter of ExactGP must be ")
    assert est.n_measurements_ == 0


def test_direct_validation_and_prior() -> None:
    mean, var = posterior_direct(KERNEL, 0.1, np.zeros((0, 2)), np.zeros(0), unit_grid(0.5))
    np.testing.assert_array_equal(mean, 0.0)
    np.testing.assert_array_equal(var, 1.0)
    with pytest.raises(
        ParameterError,
        match=r"^The 'values' parameter of posterior_direct must be an array of shape \(1,\)",
    ):
        posterior_direct(KERNEL, 0.1, [[0.0, 0.0]], [1.0, 2.0], unit_grid(0.5))


def test_clip_variance_repairs_round_off_only() -> None:
    from ecfleet.estimation.base import EstimationWarning, clip_variance

    var = np.array([0.5, -1e-12, 0.0])
    with pytest.warns(EstimationWarning, match="clipped 1 posterior variance"):
        clip_variance(var, 1.0, "ExactGP")
    np.testing.assert_array_equal(var, [0.5, 0.0, 0.0])
    with pytest.raises(
        EstimationError, match=r"^The 'noise_variance' parameter of ExactGP must be"
    ):
        clip_variance(np.array([0.5, -1e-6]), 1.0, "ExactGP")


def test_large_batch_is_appended_in_blocks(rng: np.random.Generator) -> None:
    grid = unit_grid(0.1)
    x, y = data(rng, 1030, 1e-1)  # one block of 1024 and one of 6
    est = ExactGP(KERNEL, 1e-1, grid)
    est.update(x, y)
    mean, var = posterior_direct(KERNEL, 1e-1, x, y, grid)
    np.testing.assert_allclose(est.mean_, mean, rtol=0, atol=1e-8 * np.abs(y).max())
    np.testing.assert_allclose(est.variance_, var, rtol=0, atol=1e-8)
