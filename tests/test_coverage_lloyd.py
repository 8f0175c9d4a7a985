"""Lloyd's iteration and the multi-start search, against the paper field's reference values."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ecfleet.coverage.cost import coverage_cost, field_integral
from ecfleet.coverage.domain import Domain
from ecfleet.coverage.fields import paper_field
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.coverage.lloyd import LloydResult, best_coverage, iterate, lloyd
from ecfleet.coverage.sampling import sample_uniform
from ecfleet.coverage.voronoi import centroids, nearest, weighted_centroids
from ecfleet.errors import ParameterError

# Independently computed on a 400 x 400 cell-centred grid of the unit square, N = 8.
H_STAR = 0.078321
FIELD_INTEGRAL = 5.3337

SQUARE = Domain.square()
FIELD = paper_field()
COARSE = QuadratureGrid.from_domain(SQUARE, 1 / 50)
COARSE_MU = FIELD(COARSE.points)


@pytest.fixture(scope="module")
def fine() -> tuple[QuadratureGrid, np.ndarray]:
    grid = QuadratureGrid.from_domain(SQUARE, 1 / 400)
    return grid, FIELD(grid.points)


def test_costs_never_increase_and_the_result_is_centroidal(rng: np.random.Generator) -> None:
    start = sample_uniform(SQUARE, 8, rng)
    result = lloyd(COARSE, COARSE_MU, start)
    assert result.converged
    assert result.costs.shape == (result.iterations + 1,)
    assert result.costs[0] == pytest.approx(coverage_cost(COARSE, COARSE_MU, start), rel=1e-12)
    assert np.all(np.diff(result.costs) <= 1e-12 * result.costs[0])
    assert (
        result.cost
        == result.costs[-1]
        == pytest.approx(coverage_cost(COARSE, COARSE_MU, result.sites), rel=1e-12)
    )
    move = np.linalg.norm(centroids(COARSE, COARSE_MU, result.sites) - result.sites, axis=1)
    assert move.max() < 1e-7 * SQUARE.diameter
    assert np.all(SQUARE.contains(result.sites))


def _plain_iteration(
    points: np.ndarray, mass: np.ndarray, x: np.ndarray, step_tol: float, max_iter: int
) -> tuple[np.ndarray, np.ndarray]:
    """The textbook loop: every point relabelled against every site at every step."""
    labels, d2 = nearest(points, x)
    costs = [float(mass @ d2)]
    for _ in range(max_iter):
        c = weighted_centroids(points, mass, labels, x)
        move = float(np.sqrt(((c - x) ** 2).sum(axis=1)).max())
        x = c
        new_labels, d2 = nearest(points, x)
        costs.append(float(mass @ d2))
        if move < step_tol or np.array_equal(new_labels, labels):
            break
        labels = new_labels
    return x, np.array(costs)


@pytest.mark.parametrize(("n", "step"), [(5, 1 / 120), (70, 1 / 50)])  # 70: nearest()'s k-d tree
def test_relabelling_only_around_moved_sites_matches_the_plain_iteration(
    n: int, step: float, rng: np.random.Generator
) -> None:
    grid = QuadratureGrid.from_domain(SQUARE, step)  # > 50,000 point-site pairs
    mass = grid.weights * FIELD(grid.points)
    starts = [sample_uniform(SQUARE, n, rng) for _ in range(3)]
    settled = iterate(grid.points, mass, starts[0], 1e-9, 1000).sites
    moved = settled.copy()
    moved[rng.integers(n)] = sample_uniform(SQUARE, 1, rng)[0]  # one site moved: few move after
    for x in [*starts, moved]:
        result = iterate(grid.points, mass, x, 1e-9, 1000)
        sites, costs = _plain_iteration(grid.points, mass, x, 1e-9, 1000)
        np.testing.assert_array_equal(result.sites, sites)
        np.testing.assert_array_equal(result.costs, costs)


def test_max_iter_bounds_the_work(rng: np.random.Generator) -> None:
    start = sample_uniform(SQUARE, 8, rng)
    still = lloyd(COARSE, COARSE_MU, start, max_iter=0)
    assert still.iterations == 0 and not still.converged
    np.testing.assert_array_equal(still.sites, start)
    one = lloyd(COARSE, COARSE_MU, start, max_iter=1)
    assert one.iterations == 1
    np.testing.assert_allclose(one.sites, centroids(COARSE, COARSE_MU, start))


def test_zero_density_converges_at_once_with_zero_cost(rng: np.random.Generator) -> None:
    start = sample_uniform(SQUARE, 4, rng)
    result = lloyd(COARSE, np.zeros(len(COARSE)), start)
    assert result.converged and result.cost == 0.0
    np.testing.assert_array_equal(result.sites, start)


def test_lloyd_is_equivariant_under_scaling_and_shift(rng: np.random.Generator) -> None:
    # A 100 m square at an offset: H scales with length^4 (area x squared distance).
    length, origin = 100.0, np.array([-250.0, 40.0])
    big = QuadratureGrid.from_domain(Domain.square(length, origin=tuple(origin)), length / 50)
    big_mu = FIELD.scaled(length, tuple(origin))(big.points)
    start = sample_uniform(SQUARE, 6, rng)
    small = lloyd(COARSE, COARSE_MU, start)
    large = lloyd(big, big_mu, origin + length * start)
    assert large.cost == pytest.approx(length**4 * small.cost, rel=1e-3)
    np.testing.assert_allclose(large.sites, origin + length * small.sites, atol=1e-2 * length)


@pytest.fixture(scope="module")
def optimum(fine: tuple[QuadratureGrid, np.ndarray], pytestconfig: pytest.Config) -> LloydResult:
    """best_coverage on the fine grid, once per module, seeded from the run's base seed."""
    grid, mu = fine
    return best_coverage(grid, mu, 8, np.random.default_rng(pytestconfig.ecfleet_seed))  # type: ignore[attr-defined]


def test_best_coverage_finds_the_reference_optimum(
    fine: tuple[QuadratureGrid, np.ndarray], optimum: LloydResult
) -> None:
    grid, mu = fine
    assert field_integral(grid, mu) == pytest.approx(FIELD_INTEGRAL, abs=1e-4)
    result = optimum
    assert abs(result.cost - H_STAR) < 1e-4
    assert result.converged and np.all(np.diff(result.costs) <= 1e-12 * result.costs[0])
    assert result.cost == pytest.approx(coverage_cost(grid, mu, result.sites), rel=1e-12)
    # The optimum is symmetric under the swap (north, east) -> (east, north) of the field.
    swapped = result.sites[:, ::-1]
    assert (
        np.max(np.min(np.linalg.norm(result.sites[:, None] - swapped[None], axis=-1), axis=1))
        < 0.01
    )


def test_the_naive_node_grid_overstates_h_by_14_percent(
    fine: tuple[QuadratureGrid, np.ndarray], optimum: LloydResult
) -> None:
    """Documented example: at the optimal sites, the 21 x 21 node grid with weight h^2 counts
    the boundary nodes with a whole cell each (1.1025 of the area, far from every site) and
    overstates H by ~14%; the 20 x 20 cell-centred grid of the same step is within 1%."""
    grid, mu = fine
    sites = optimum.sites
    reference = optimum.cost
    h = 0.05
    nodes = np.linspace(0.0, 1.0, 21)
    node_points = np.stack(np.meshgrid(nodes, nodes, indexing="ij"), axis=-1).reshape(-1, 2)
    naive = float((h**2 * FIELD(node_points)) @ nearest(node_points, sites)[1])
    cells = QuadratureGrid.from_domain(SQUARE, h)
    centred = coverage_cost(cells, FIELD(cells.points), sites)
    assert 1.13 < naive / reference < 1.155
    assert abs(centred / reference - 1.0) < 0.01


def test_best_coverage_without_a_domain_and_from_one_start(rng: np.random.Generator) -> None:
    bare = dataclasses.replace(COARSE, domain=None)
    result = best_coverage(bare, COARSE_MU, 3, rng, starts=3)
    assert result.converged and np.all(SQUARE.contains(result.sites))
    single = best_coverage(COARSE, COARSE_MU, 8, rng, starts=1)
    assert single.converged and np.all(np.diff(single.costs) <= 1e-12 * single.costs[0])


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"tol": 0.0}, r"The 'tol' parameter of best_coverage must be a float > 0"),
        ({"max_iter": -1}, r"The 'max_iter' parameter of best_coverage must be an int >= 0"),
        ({"starts": 0}, r"The 'starts' parameter of best_coverage must be an int >= 1"),
        ({"n_sites": 0}, r"The 'n_sites' parameter of best_coverage must be an int >= 1"),
        ({"rng": 7}, r"The 'rng' parameter of best_coverage must be a numpy.random.Generator"),
        ({"initial": np.zeros((1, 3, 2))}, r"The 'initial' parameter of best_coverage must be"),
    ],
)
def test_best_coverage_refusals(kwargs: dict, pattern: str, rng: np.random.Generator) -> None:
    args = {"n_sites": 4, "rng": rng} | kwargs
    with pytest.raises(ParameterError, match=pattern):
        best_coverage(COARSE, COARSE_MU, **args)


def test_best_coverage_from_an_initial_configuration(rng: np.random.Generator) -> None:
    """The given start is run first: the result is never worse than Lloyd from it."""
    x0 = sample_uniform(SQUARE, 8, rng)
    local = lloyd(COARSE, COARSE_MU, x0)
    best = best_coverage(COARSE, COARSE_MU, 8, rng, starts=1, initial=x0[None])
    np.testing.assert_array_equal(best.sites, local.sites)
    more = best_coverage(COARSE, COARSE_MU, 8, rng, starts=6, initial=x0[None])
    assert more.cost <= local.cost


def test_best_coverage_in_a_thread_pool_matches_and_reports_progress(seed: int) -> None:
    from concurrent.futures import ThreadPoolExecutor

    fine = QuadratureGrid.from_domain(SQUARE, 1 / 120)  # above COARSE_ABOVE: starts + polishes
    mu = FIELD(fine.points)
    serial = best_coverage(fine, mu, 4, np.random.default_rng(seed), starts=5)
    calls: list[tuple[int, int]] = []
    with ThreadPoolExecutor(max_workers=2) as pool:
        pooled = best_coverage(
            fine,
            mu,
            4,
            np.random.default_rng(seed),
            starts=5,
            map_fn=pool.map,
            progress=lambda done, total: calls.append((done, total)),
        )
    np.testing.assert_array_equal(pooled.sites, serial.sites)
    assert [d for d, _ in calls] == list(range(1, len(calls) + 1))
    assert calls[-1][0] == calls[-1][1] and 5 < calls[-1][1] <= 8
