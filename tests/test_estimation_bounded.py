"""BoundedGP: within its documented error of the exact posterior, and a proper Gaussian update."""

from __future__ import annotations

import numpy as np
import pytest

from ecfleet.coverage.fields import paper_field
from ecfleet.errors import ParameterError
from ecfleet.estimation.bounded import ERROR_BOUNDS, BoundedGP
from ecfleet.estimation.exact import ExactGP
from ecfleet.estimation.kernels import SquaredExponential

KERNEL = SquaredExponential(1.0, 0.02)


def unit_grid(step: float = 0.05) -> np.ndarray:
    s = np.linspace(0.0, 1.0, round(1 / step) + 1)
    north, east = np.meshgrid(s, s, indexing="ij")
    return np.column_stack([north.ravel(), east.ravel()])


def cornerless_grid(step: float = 0.1) -> np.ndarray:
    """The unit grid without its four corners: not a tensor grid, so the dense basis is used."""
    grid = unit_grid(step)
    corner = np.all((grid == 0.0) | (grid == 1.0), axis=1)
    return grid[~corner]


GRIDS = {"tensor": unit_grid, "dense": cornerless_grid}


def random_walk(
    rng: np.random.Generator, iterations: int = 50, agents: int = 8
) -> list[np.ndarray]:
    """The documented scenario: reflected random walk, step lengths ~ N(0.1, 0.05)."""
    x = rng.uniform(0.0, 1.0, (agents, 2))
    out = []
    for _ in range(iterations):
        step = np.abs(rng.normal(0.1, 0.05, agents))
        theta = rng.uniform(0.0, 2 * np.pi, agents)
        x = x + step[:, None] * np.column_stack([np.cos(theta), np.sin(theta)])
        x = 1.0 - np.abs(1.0 - np.abs(x))  # reflect into the unit square
        out.append(x)
    return out


@pytest.mark.parametrize(("s2", "mean_bound", "var_bound"), ERROR_BOUNDS)
def test_bounded_within_documented_error_of_exact(
    rng: np.random.Generator, s2: float, mean_bound: float, var_bound: float
) -> None:
    grid = unit_grid()
    exact, bounded = ExactGP(KERNEL, s2, grid), BoundedGP(KERNEL, s2, grid)
    field = paper_field()
    worst_mean = worst_var = 0.0
    for x in random_walk(rng):
        y = field(x) + rng.normal(0.0, np.sqrt(s2), len(x))
        exact.update(x, y)
        bounded.update(x, y)
        worst_mean = max(worst_mean, np.abs(bounded.mean_ - exact.mean_).max())
        worst_var = max(worst_var, np.abs(bounded.variance_ - exact.variance_).max())
    assert bounded.n_measurements_ == 400
    assert worst_mean <= mean_bound
    assert worst_var <= var_bound * KERNEL.variance
    # The approximation is not trivially exact: the documented error is a real DTC error.
    assert worst_var > 0.0


def test_prior_state() -> None:
    kernel = SquaredExponential(2.0, 0.02)
    est = BoundedGP(kernel, 0.1, unit_grid(0.1))
    np.testing.assert_array_equal(est.mean_, 0.0)
    np.testing.assert_array_equal(est.variance_, 2.0)
    assert est.max_variance_ == 2.0
    est.update(np.zeros((0, 2)), np.zeros(0))
    assert est.n_measurements_ == 0
    mean, var = est.predict(unit_grid(0.1))
    np.testing.assert_allclose(mean, 0.0, atol=1e-12)
    np.testing.assert_allclose(var, 2.0, atol=1e-9)


@pytest.mark.parametrize("inducing", ["grid", "finer", "dense"])
def test_grid_state_matches_predict(rng: np.random.Generator, inducing: str) -> None:
    """mean_/variance_ kept incrementally equal a fresh prediction at the grid points."""
    grid = unit_grid(0.1)
    u = {"grid": None, "finer": unit_grid(0.05), "dense": cornerless_grid(0.05)}[inducing]
    est = BoundedGP(KERNEL, 1e-2, grid, inducing=u)
    for x in random_walk(rng, iterations=30):
        est.update(x, paper_field()(x))
    mean, var = est.predict(grid)
    np.testing.assert_allclose(est.mean_, mean, rtol=0, atol=1e-9)
    np.testing.assert_allclose(est.variance_, var, rtol=0, atol=1e-9)
    assert est.rank_ <= est.inducing.shape[0]


def test_tensor_and_dense_bases_agree(rng: np.random.Generator) -> None:
    """The factorised basis of a tensor grid is the same model as the dense eigenbasis.

    Adding one far-away inducing point (kernel ~ 0 with everything in the square) breaks the
    tensor structure without changing the model on the square.
    """
    grid = unit_grid(0.1)
    far = np.vstack([grid, [[50.0, 50.0]]])
    tensor, dense = BoundedGP(KERNEL, 1e-2, grid), BoundedGP(KERNEL, 1e-2, grid, inducing=far)
    for x in random_walk(rng, iterations=10):
        y = paper_field()(x)
        tensor.update(x, y)
        dense.update(x, y)
    np.testing.assert_allclose(tensor.mean_, dense.mean_, rtol=0, atol=1e-7)
    np.testing.assert_allclose(tensor.variance_, dense.variance_, rtol=0, atol=1e-8)
    points = rng.uniform(0, 1, (10, 2))
    np.testing.assert_allclose(
        tensor.variance_gradient(points), dense.variance_gradient(points), rtol=0, atol=1e-6
    )


@pytest.mark.parametrize("basis", GRIDS)
def test_variance_never_increases(rng: np.random.Generator, basis: str) -> None:
    est = BoundedGP(KERNEL, 1e-2, GRIDS[basis](0.1))
    previous = est.variance_.copy()
    for _ in range(12):
        b = int(rng.integers(1, 9))
        est.update(rng.uniform(0, 1, (b, 2)), rng.normal(size=b))
        assert np.all(est.variance_ <= previous + 1e-12)
        assert est.max_variance_ == est.variance_.max()
        previous = est.variance_.copy()


@pytest.mark.parametrize("basis", GRIDS)
def test_variance_gradient_matches_finite_differences(rng: np.random.Generator, basis: str) -> None:
    est = BoundedGP(KERNEL, 1e-2, GRIDS[basis](0.1))
    for x in random_walk(rng, iterations=10):  # 80 points: crosses a fold of queued downdates
        est.update(x, paper_field()(x))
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


def test_large_batch_then_small(rng: np.random.Generator) -> None:
    """One batch larger than a Kalman step and the downdate queue == many 8-point batches."""
    grid = unit_grid(0.1)
    x = rng.uniform(0, 1, (600, 2))
    y = paper_field()(x)
    one, many = BoundedGP(KERNEL, 1e-2, grid), BoundedGP(KERNEL, 1e-2, grid)
    one.update(x, y)
    for i in range(0, 600, 8):
        many.update(x[i : i + 8], y[i : i + 8])
    np.testing.assert_allclose(many.mean_, one.mean_, rtol=0, atol=1e-8)
    np.testing.assert_allclose(many.variance_, one.variance_, rtol=0, atol=1e-9)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (
            {"rank_tolerance": 0.0},
            "The 'rank_tolerance' parameter of BoundedGP must be a float > 0. Got 0.0 instead.",
        ),
        (
            {"rank_tolerance": 2.0},
            "The 'rank_tolerance' parameter of BoundedGP must be a float in (0, 1). Got 2.0 instead.",
        ),
        (
            {"inducing": np.zeros((4, 3))},
            "The 'inducing' parameter of BoundedGP must be an array of shape (n, 2). Got 'shape (4, 3)' instead.",
        ),
    ],
)
def test_validation_messages(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ParameterError) as info:
        BoundedGP(KERNEL, 0.1, unit_grid(0.5), **kwargs)  # type: ignore[arg-type]
    assert str(info.value) == message


def test_update_validation_leaves_state_unchanged() -> None:
    est = BoundedGP(KERNEL, 0.1, unit_grid(0.5))
    with pytest.raises(
        ParameterError,
        match=r"^The 'values' parameter of BoundedGP\.update must be an array of shape \(2,\)\.",
    ):
        est.update(np.zeros((2, 2)), [1.0])
    assert est.n_measurements_ == 0
    np.testing.assert_array_equal(est.variance_, 1.0)
