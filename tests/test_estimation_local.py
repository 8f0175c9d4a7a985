"""LocalGP: within its documented error of the exact posterior, and the invariants of every estimator."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from ecfleet.errors import ParameterError
from ecfleet.estimation.exact import ExactGP
from ecfleet.estimation.kernels import SquaredExponential
from ecfleet.estimation.local import ERROR_BOUNDS, LocalGP, state_bytes

# The documented survey: 200 m x 200 m, 5 m cells, w = 200 m^2 (length scale 10 m).
KERNEL = SquaredExponential(1.0, 200.0)
SIDE = 200.0


def cell_grid(side: float = SIDE, step: float = 5.0) -> np.ndarray:
    """Cell centres of a square of ``side`` metres, shape (G, 2)."""
    c = np.arange(step / 2, side, step)
    north, east = np.meshgrid(c, c, indexing="ij")
    return np.column_stack([north.ravel(), east.ravel()])


def bumps(rng: np.random.Generator, side: float = SIDE):  # type: ignore[no-untyped-def]
    """A field of 20 Gaussian bumps (width 800 m^2, amplitudes 2 to 20) over the square."""
    centres = rng.uniform(0.0, side, (20, 2))
    amplitude = rng.uniform(2.0, 20.0, 20)

    def field(x: np.ndarray) -> np.ndarray:
        d2 = ((x[:, None, :] - centres[None]) ** 2).sum(axis=-1)
        return np.asarray((amplitude * np.exp(-d2 / 800.0)).sum(axis=1))

    return field


def random_walk(
    rng: np.random.Generator, iterations: int = 30, agents: int = 32, side: float = SIDE
) -> list[np.ndarray]:
    """The documented scenario: reflected random walk, step lengths ~ N(15 m, 7.5 m)."""
    x = rng.uniform(0.0, side, (agents, 2))
    out = []
    for _ in range(iterations):
        step = np.abs(rng.normal(15.0, 7.5, agents))
        theta = rng.uniform(0.0, 2 * np.pi, agents)
        x = x + step[:, None] * np.column_stack([np.cos(theta), np.sin(theta)])
        x = side - np.abs(side - np.abs(x))  # reflect into the square
        out.append(x)
    return out


@pytest.mark.parametrize(("s2", "mean_bound", "var_bound"), ERROR_BOUNDS)
def test_local_within_documented_error_of_exact(
    rng: np.random.Generator, s2: float, mean_bound: float, var_bound: float
) -> None:
    grid = cell_grid()
    exact, local = ExactGP(KERNEL, s2, grid), LocalGP(KERNEL, s2, grid)
    field = bumps(rng)
    worst_mean = worst_var = 0.0
    for x in random_walk(rng):
        y = field(x) + rng.normal(0.0, np.sqrt(s2), len(x))
        exact.update(x, y)
        local.update(x, y)
        worst_mean = max(worst_mean, np.abs(local.mean_ - exact.mean_).max())
        worst_var = max(worst_var, np.abs(local.variance_ - exact.variance_).max())
    assert local.n_measurements_ == 960
    assert worst_mean <= mean_bound
    assert worst_var <= var_bound * KERNEL.variance
    assert worst_var > 0.0  # a real approximation, not the exact posterior by accident


def test_prior_state() -> None:
    kernel = SquaredExponential(2.0, 200.0)
    grid = cell_grid(60.0)
    est = LocalGP(kernel, 0.1, grid)
    np.testing.assert_array_equal(est.mean_, 0.0)
    np.testing.assert_array_equal(est.variance_, 2.0)
    assert est.max_variance_ == 2.0
    est.update(np.zeros((0, 2)), np.zeros(0))
    assert est.n_measurements_ == 0
    points = np.array([[1.3, 7.9], [30.0, 30.0], [1e4, 1e4]])  # the last is off the lattice
    mean, var = est.predict(points)
    np.testing.assert_array_equal(mean, 0.0)
    np.testing.assert_allclose(var, 2.0, rtol=0, atol=1e-5 * 2.0)  # the kriging residual
    np.testing.assert_array_equal(est.variance_gradient(points[2:]), 0.0)


def test_one_reading_at_a_cell_is_the_exact_update() -> None:
    grid = cell_grid(60.0)
    lam, s2, y = KERNEL.variance, 0.25, 3.0
    est = LocalGP(KERNEL, s2, grid)
    est.update(grid[100:101], [y])
    assert est.variance_[100] == pytest.approx(lam - lam**2 / (lam + s2), abs=1e-12)
    assert est.mean_[100] == pytest.approx(lam * y / (lam + s2), abs=1e-12)
    exact = ExactGP(KERNEL, s2, grid)
    exact.update(grid[100:101], [y])
    np.testing.assert_allclose(est.variance_, exact.variance_, rtol=0, atol=1e-12)
    np.testing.assert_allclose(est.mean_, exact.mean_, rtol=0, atol=1e-12)


def test_one_reading_anywhere_is_close_to_exact(rng: np.random.Generator) -> None:
    """Off the nodes the reading is a kriging of 36 nodes plus its prior residual covariance."""
    grid = cell_grid(100.0)
    x = rng.uniform(30.0, 70.0, (1, 2))
    est, exact = LocalGP(KERNEL, 0.25, grid), ExactGP(KERNEL, 0.25, grid)
    est.update(x, [5.0])
    exact.update(x, [5.0])
    np.testing.assert_allclose(est.mean_, exact.mean_, rtol=0, atol=1e-4)
    np.testing.assert_allclose(est.variance_, exact.variance_, rtol=0, atol=1e-8)


def test_variance_in_range_and_never_increases(rng: np.random.Generator) -> None:
    grid = cell_grid(100.0)
    est = LocalGP(KERNEL, 0.25, grid)
    previous = est.variance_.copy()
    for _ in range(15):
        b = int(rng.integers(1, 12))
        est.update(rng.uniform(0.0, 100.0, (b, 2)), rng.normal(0.0, 5.0, b))
        assert np.all(est.variance_ >= 0.0) and np.all(est.variance_ <= KERNEL.variance)
        assert np.all(est.variance_ <= previous)  # grid cells are nodes: S_kk only shrinks
        assert est.max_variance_ == est.variance_.max()
        previous = est.variance_.copy()


def test_grid_state_matches_predict_on_and_off_the_nodes(rng: np.random.Generator) -> None:
    """7 m cells are not lattice nodes (5 m): their state is the kriging predict also uses."""
    for grid in (cell_grid(100.0), cell_grid(100.0, 7.0)):
        est = LocalGP(KERNEL, 0.25, grid)
        for x in random_walk(rng, iterations=5, agents=8, side=100.0):
            est.update(x, rng.normal(0.0, 5.0, len(x)))
        mean, var = est.predict(grid)
        np.testing.assert_allclose(est.mean_, mean, rtol=0, atol=1e-12)
        np.testing.assert_allclose(est.variance_, var, rtol=0, atol=1e-12)


def test_off_node_grid_close_to_exact(rng: np.random.Generator) -> None:
    grid = cell_grid(100.0, 7.0)
    est, exact = LocalGP(KERNEL, 0.25, grid), ExactGP(KERNEL, 0.25, grid)
    field = bumps(rng, 100.0)
    for x in random_walk(rng, iterations=8, agents=8, side=100.0):
        y = field(x) + rng.normal(0.0, 0.5, len(x))
        est.update(x, y)
        exact.update(x, y)
    assert np.abs(est.mean_ - exact.mean_).max() <= ERROR_BOUNDS[0][1]
    assert np.abs(est.variance_ - exact.variance_).max() <= ERROR_BOUNDS[0][2]


def test_batches_are_sequential_readings(rng: np.random.Generator) -> None:
    grid = cell_grid(100.0)
    x = rng.uniform(0.0, 100.0, (40, 2))
    y = rng.normal(0.0, 5.0, 40)
    one, many = LocalGP(KERNEL, 0.25, grid), LocalGP(KERNEL, 0.25, grid)
    one.update(x, y)
    for i in range(0, 40, 7):
        many.update(x[i : i + 7], y[i : i + 7])
    np.testing.assert_allclose(many.mean_, one.mean_, rtol=0, atol=1e-12)
    np.testing.assert_allclose(many.variance_, one.variance_, rtol=0, atol=1e-12)


def test_variance_gradient_matches_finite_differences(rng: np.random.Generator) -> None:
    grid = cell_grid(100.0)
    est = LocalGP(KERNEL, 0.25, grid)
    for x in random_walk(rng, iterations=6, agents=8, side=100.0):
        est.update(x, rng.normal(0.0, 5.0, len(x)))
    # Points in the middle of lattice cells: the kriging block is the same on both sides.
    points = (np.floor(rng.uniform(20.0, 80.0, (12, 2)) / 5.0) + rng.uniform(0.2, 0.8, (12, 2))) * 5
    points += est.lattice.origin - np.floor(est.lattice.origin / 5.0) * 5.0
    h = 1e-5
    fd = np.stack(
        [
            (est.predict(points + h * e)[1] - est.predict(points - h * e)[1]) / (2 * h)
            for e in np.eye(2)
        ],
        axis=-1,
    )
    np.testing.assert_allclose(est.variance_gradient(points), fd, rtol=0, atol=1e-7)


def test_watched_points_follow_updates(rng: np.random.Generator) -> None:
    grid = cell_grid(100.0)
    est = LocalGP(KERNEL, 0.25, grid)
    watched = rng.uniform(0.0, 100.0, (9, 2))
    est.watch(watched)
    np.testing.assert_allclose(est.watched_variance_, est.predict(watched)[1], atol=1e-12)
    est.update(rng.uniform(0.0, 100.0, (10, 2)), rng.normal(0.0, 5.0, 10))
    np.testing.assert_allclose(est.watched_variance_, est.predict(watched)[1], atol=1e-12)
    assert est.watched_variance_.min() < KERNEL.variance


def test_state_bytes_bounds_the_peak(rng: np.random.Generator) -> None:
    """The parse-time memory estimate covers building the estimator and feeding it."""
    grid = cell_grid(150.0)
    tracemalloc.start()
    try:
        est = LocalGP(KERNEL, 0.25, grid)
        for x in random_walk(rng, iterations=3, agents=16, side=150.0):
            est.update(x, rng.normal(0.0, 5.0, len(x)))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    span = float(np.ptp(grid[:, 0]))
    estimate = state_bytes(KERNEL.width, span, span, grid.shape[0])
    assert peak <= estimate < 8 * peak  # an estimate, not a blanket refusal


def test_readings_off_the_lattice_are_counted_and_ignored() -> None:
    grid = cell_grid(60.0)
    est = LocalGP(KERNEL, 0.25, grid)
    est.update(np.array([[5e3, 5e3], [-4e3, 20.0]]), [1.0, 2.0])
    assert est.n_measurements_ == 2
    np.testing.assert_array_equal(est.variance_, KERNEL.variance)
    np.testing.assert_array_equal(est.mean_, 0.0)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"radius": 4}, "The 'radius' parameter of LocalGP must be an int >= 5. Got 4 instead."),
        ({"step": -1.0}, "The 'step' parameter of LocalGP must be a float > 0. Got -1.0 instead."),
    ],
)
def test_validation_messages(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ParameterError) as info:
        LocalGP(KERNEL, 0.25, cell_grid(60.0), **kwargs)  # type: ignore[arg-type]
    assert str(info.value) == message


def test_update_validation_leaves_state_unchanged() -> None:
    est = LocalGP(KERNEL, 0.25, cell_grid(60.0))
    with pytest.raises(
        ParameterError,
        match=r"^The 'values' parameter of LocalGP\.update must be an array of shape \(2,\)\.",
    ):
        est.update(np.zeros((2, 2)), [1.0])
    assert est.n_measurements_ == 0
    np.testing.assert_array_equal(est.variance_, KERNEL.variance)
