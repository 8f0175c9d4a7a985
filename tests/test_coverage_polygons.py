"""Exact Voronoi cells clipped to the domain: they tile it, in site order, and agree with the grid."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import shapely

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.coverage.polygons import voronoi_cells
from ecfleet.coverage.sampling import sample_uniform
from ecfleet.coverage.voronoi import assign, cell_masses, centroids

HEXAGON = Domain.from_vertices(
    np.c_[np.cos(np.arange(6) * np.pi / 3), np.sin(np.arange(6) * np.pi / 3)]
)
TRIANGLE = Domain.from_vertices([[0, 0], [100, 0], [30, 90]])


def _assert_tiles(domain: Domain, cells: list[shapely.Polygon]) -> None:
    union = shapely.union_all(cells)
    assert union.area == pytest.approx(domain.area, rel=1e-9)
    assert shapely.symmetric_difference(union, domain.polygon).area <= 1e-9 * domain.area
    for a, b in itertools.combinations(cells, 2):
        assert a.intersection(b).area <= 1e-9 * domain.area


@pytest.mark.parametrize(
    "domain", [Domain.square(), HEXAGON, TRIANGLE], ids=["square", "hexagon", "triangle"]
)
@pytest.mark.parametrize("n", [3, 12])
def test_random_sites_tile_the_domain_in_site_order(
    domain: Domain, n: int, rng: np.random.Generator
) -> None:
    sites = sample_uniform(domain, n, rng)
    cells = voronoi_cells(domain, sites)
    assert len(cells) == n and all(isinstance(c, shapely.Polygon) for c in cells)
    _assert_tiles(domain, cells)
    for i, cell in enumerate(cells):
        assert cell.covers(shapely.Point(sites[i]))
        # The (convex) cell's centroid is in it, so it is nearest to its own site.
        assert assign(np.asarray(cell.centroid.coords), sites)[0] == i


def test_one_site_gets_the_whole_domain() -> None:
    (cell,) = voronoi_cells(HEXAGON, [[0.1, 0.2]])
    assert shapely.equals(cell, HEXAGON.polygon)


def test_two_and_collinear_sites() -> None:
    square = Domain.square()
    halves = voronoi_cells(square, [[0.5, 0.2], [0.5, 0.8]])
    assert shapely.equals(halves[0], shapely.box(0, 0, 1, 0.5))
    assert shapely.equals(halves[1], shapely.box(0, 0.5, 1, 1))
    strips = voronoi_cells(square, [[0.9, 0.5], [0.1, 0.5], [0.5, 0.5]])
    np.testing.assert_allclose([c.area for c in strips], [0.3, 0.3, 0.4])
    assert strips[0].covers(shapely.Point(0.9, 0.5))
    _assert_tiles(square, strips)


def test_duplicate_sites_first_gets_the_cell_later_get_empty() -> None:
    square = Domain.square()
    sites = [[0.8, 0.5], [0.2, 0.5], [0.2, 0.5], [0.8, 0.5], [0.5, 0.1]]
    cells = voronoi_cells(square, sites)
    assert [c.is_empty for c in cells] == [False, False, True, True, False]
    _assert_tiles(square, cells)
    assert cells[0].covers(shapely.Point(0.8, 0.5)) and cells[1].covers(shapely.Point(0.2, 0.5))
    all_same = voronoi_cells(square, [[0.3, 0.3]] * 3)
    assert (
        shapely.equals(all_same[0], square.polygon)
        and all_same[1].is_empty
        and all_same[2].is_empty
    )


def test_sites_outside_the_domain() -> None:
    cells = voronoi_cells(Domain.square(), [[2.0, 2.0], [0.5, 0.5], [-3.0, 0.5]])
    assert [c.is_empty for c in cells] == [True, False, True]
    cells = voronoi_cells(Domain.square(), [[-1.0, 0.5], [2.0, 0.5]])
    np.testing.assert_allclose([c.area for c in cells], [0.5, 0.5])


@pytest.mark.parametrize("step", [0.05, 0.02])
def test_grid_centroids_and_masses_agree_with_exact_cells_to_order_step(
    step: float, rng: np.random.Generator
) -> None:
    grid = QuadratureGrid.from_domain(HEXAGON, step)
    density = np.ones(len(grid))
    sites = sample_uniform(HEXAGON, 10, rng)
    cells = voronoi_cells(HEXAGON, sites)
    exact = np.array([c.centroid.coords[0] for c in cells])
    area = np.array([c.area for c in cells])
    error = np.linalg.norm(centroids(grid, density, sites) - exact, axis=1)
    assert np.all(error <= 2.0 * step)
    big = area >= (10 * step) ** 2  # away from tiny cells the error is a fraction of a step
    assert np.all(error[big] <= 0.5 * step)
    masses = cell_masses(grid, density, assign(grid.points, sites), 10)
    perimeter = np.array([c.length for c in cells])
    assert np.all(np.abs(masses - area) <= 0.5 * step * perimeter)
