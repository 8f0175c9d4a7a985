"""The best-basin search: reproducible, never worse than its chains' Lloyd starts, and its stopping rule."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from ecfleet.coverage.cost import coverage_cost
from ecfleet.coverage.domain import Domain
from ecfleet.coverage.fields import GaussianBumps, paper_field
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.coverage.lloyd import iterate
from ecfleet.coverage.sampling import sample_uniform
from ecfleet.coverage.search import _descend, _kick, search_basins
from ecfleet.coverage.voronoi import centroids
from ecfleet.errors import ParameterError

SQUARE = Domain.square()
GRID = QuadratureGrid.from_domain(SQUARE, 1 / 60)
MU = paper_field()(GRID.points)
SMALL = {"explore_points": 1200, "min_chains": 2, "max_chains": 4, "patience": 3}


def test_the_result_is_centroidal_on_the_full_grid_and_scored_there(seed: int) -> None:
    search = search_basins(GRID, MU, 8, np.random.default_rng(seed), **SMALL)
    r = search.result
    assert r.converged and r.cost == pytest.approx(coverage_cost(GRID, MU, r.sites), rel=1e-12)
    assert np.max(np.linalg.norm(centroids(GRID, MU, r.sites) - r.sites, axis=1)) < 1e-6
    assert np.all(SQUARE.contains(r.sites))
    assert search.explore_points < len(GRID)  # the chains ran on a binned copy
    assert search.costs.shape == (search.chains,) and 1 <= search.hits <= search.chains


def test_same_seed_same_search_with_or_without_threads(seed: int) -> None:
    serial = search_basins(GRID, MU, 6, np.random.default_rng(seed), **SMALL)
    calls: list[tuple[int, int, int]] = []
    with ThreadPoolExecutor(max_workers=2) as pool:
        pooled = search_basins(
            GRID,
            MU,
            6,
            np.random.default_rng(seed),
            **SMALL,
            map_fn=pool.map,
            progress=lambda *args: calls.append(args),
        )
    np.testing.assert_array_equal(pooled.result.sites, serial.result.sites)
    np.testing.assert_array_equal(pooled.costs, serial.costs)
    assert [c[0] for c in calls] == list(range(1, pooled.chains + 1))
    assert all(total == SMALL["max_chains"] and quiet < done for done, total, quiet in calls)


def test_one_basin_stops_the_search_after_the_first_round(seed: int) -> None:
    """One site has one minimum (the mass centroid): no chain after the first improves on it."""
    once = SMALL | {"confirm": SMALL["min_chains"] - 1}
    search = search_basins(GRID, MU, 1, np.random.default_rng(seed), **once)
    assert search.confirmed and search.chains == SMALL["min_chains"] == search.hits
    assert search.quiet == SMALL["min_chains"] - 1
    centroid = (GRID.weights * MU) @ GRID.points / (GRID.weights @ MU)
    np.testing.assert_allclose(search.result.sites[0], centroid, atol=1e-9)


def test_without_confirmation_the_search_runs_every_chain(seed: int) -> None:
    search = search_basins(GRID, MU, 4, np.random.default_rng(seed), **(SMALL | {"confirm": 5}))
    assert search.chains == SMALL["max_chains"] and not search.confirmed
    assert search.quiet < 5


def test_swap_moves_leave_a_basin_that_lloyd_keeps(rng: np.random.Generator) -> None:
    """Two far bumps of equal mass, three sites on one and one on the other: a Lloyd fixed
    point. A swap (a site moved from the crowded bump to the other) reaches two and two."""
    field = GaussianBumps(np.array([[0.2, 0.5], [0.8, 0.5]]), np.ones(2), np.full(2, 0.005))
    mass = GRID.weights * field(GRID.points)
    start = np.array([[0.15, 0.45], [0.25, 0.45], [0.2, 0.56], [0.8, 0.5]])
    stuck = iterate(GRID.points, mass, start, 1e-9, 1000)
    assert stuck.converged and np.sum(stuck.sites[:, 0] > 0.5) == 1
    moved = _descend(GRID.points, mass, stuck, 6, 8, 1e-9, rng)
    assert np.sum(moved.sites[:, 0] > 0.5) == 2
    assert moved.cost < 0.98 * stuck.cost


def test_zero_density_is_a_search_with_nothing_to_gain(seed: int) -> None:
    search = search_basins(GRID, np.zeros(len(GRID)), 5, np.random.default_rng(seed), **SMALL)
    assert search.result.cost == 0.0 and search.result.sites.shape == (5, 2)


def test_a_kick_draws_some_sites_again_and_keeps_the_rest(rng: np.random.Generator) -> None:
    sites = sample_uniform(SQUARE, 12, rng)
    kicked = _kick(GRID.points, GRID.weights * MU, sites, 3, rng)
    assert kicked.shape == (12, 2)
    kept = (kicked[:, None, :] == sites[None]).all(axis=2).any(axis=1)
    assert kept.sum() == 9
    # The new ones are grid points, drawn where mu x squared distance is: never on a kept site.
    assert np.all((kicked[~kept][:, None, :] == GRID.points[None]).all(axis=2).any(axis=1))
    assert not (kicked[~kept][:, None, :] == kicked[kept][None]).all(axis=2).any()


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"n_sites": 0}, r"The 'n_sites' parameter of search_basins must be an int >= 1"),
        ({"rng": 3}, r"The 'rng' parameter of search_basins must be a numpy.random.Generator"),
        ({"max_chains": 1, "min_chains": 2}, r"'max_chains' parameter .* an int >= 2"),
        ({"patience": -1}, r"The 'patience' parameter of search_basins must be an int >= 0"),
        ({"agree": 0.0}, r"The 'agree' parameter of search_basins must be a float > 0"),
        ({"density": -MU}, r"The 'density' parameter of search_basins"),
    ],
)
def test_refusals(kwargs: dict, pattern: str) -> None:
    args = {"density": MU, "n_sites": 3, "rng": np.random.default_rng(0)} | kwargs
    with pytest.raises(ParameterError, match=pattern):
        search_basins(GRID, args.pop("density"), args.pop("n_sites"), args.pop("rng"), **args)
