"""Discrete Voronoi partition, cell masses, centroids and the coverage cost H."""

from __future__ import annotations

import numpy as np
import pytest

from ecfleet.coverage import voronoi
from ecfleet.coverage.cost import coverage_cost, field_integral
from ecfleet.coverage.domain import Domain
from ecfleet.coverage.fields import paper_field
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.coverage.sampling import sample_uniform
from ecfleet.coverage.voronoi import assign, cell_masses, centroids
from ecfleet.errors import ParameterError

SQUARE = Domain.square()
GRID = QuadratureGrid.from_domain(SQUARE, 0.05)
CORNERS = np.array([[0.25, 0.25], [0.25, 0.75], [0.75, 0.25], [0.75, 0.75]])


def test_ties_go_to_the_lowest_index() -> None:
    sites = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    points = np.array([[0.5, 0.5], [0.5, 0.0], [1.0, 0.5], [0.5, 1.0], [0.0, 0.5]])
    np.testing.assert_array_equal(assign(points, sites), [0, 0, 1, 2, 0])
    np.testing.assert_array_equal(assign(points, sites[::-1]), [0, 2, 0, 0, 1])
    duplicates = np.array([[0.3, 0.3], [0.3, 0.3], [0.9, 0.9]])
    np.testing.assert_array_equal(assign(GRID.points, duplicates) == 1, False)


def test_assign_matches_brute_force_in_any_block_size(
    rng: np.random.Generator, monkeypatch: pytest.MonkeyPatch
) -> None:
    points = rng.random((997, 2))
    sites = rng.random((13, 2))
    brute = np.linalg.norm(points[:, None, :] - sites[None], axis=-1).argmin(axis=1)
    np.testing.assert_array_equal(assign(points, sites), brute)
    monkeypatch.setattr(voronoi, "_BLOCK", 50)  # blocks of 3 points
    labels, d2 = voronoi.nearest(points, sites)
    np.testing.assert_array_equal(labels, brute)
    np.testing.assert_allclose(d2, ((points - sites[brute]) ** 2).sum(axis=1), rtol=1e-12)


def test_uniform_centroids_of_four_symmetric_sites_are_the_quadrant_centres() -> None:
    sites = np.array([[0.4, 0.4], [0.4, 0.6], [0.6, 0.4], [0.6, 0.6]])
    c = centroids(GRID, np.ones(len(GRID)), sites)
    np.testing.assert_allclose(c, CORNERS, atol=1e-12)
    masses = cell_masses(GRID, np.ones(len(GRID)), assign(GRID.points, sites), 4)
    np.testing.assert_allclose(masses, 0.25, rtol=1e-12)


def test_zero_mass_cell_keeps_its_site() -> None:
    density = np.where(GRID.points[:, 0] < 0.5, 1.0, 0.0)
    sites = np.array([[0.25, 0.5], [0.9, 0.5], [5.0, 5.0]])
    c = centroids(GRID, density, sites)
    np.testing.assert_allclose(c[0], [0.25, 0.5], atol=1e-12)
    np.testing.assert_array_equal(c[1:], sites[1:])


def test_masses_sum_to_the_field_integral(rng: np.random.Generator) -> None:
    mu = paper_field()(GRID.points)
    sites = sample_uniform(SQUARE, 6, rng)
    masses = cell_masses(GRID, mu, assign(GRID.points, sites), 6)
    assert masses.sum() == pytest.approx(field_integral(GRID, mu), rel=1e-12)
    np.testing.assert_allclose(
        centroids(GRID, mu, sites), centroids(GRID, mu, sites, labels=assign(GRID.points, sites))
    )


def test_density_must_be_nonnegative_and_labels_in_range() -> None:
    mu = np.ones(len(GRID))
    mu[3] = -0.5
    with pytest.raises(
        ParameterError,
        match=r"^The 'density' parameter of centroids must be .* values >= 0\. Got -0\.5 instead\.$",
    ):
        centroids(GRID, mu, CORNERS)
    with pytest.raises(ParameterError, match="'density' parameter of coverage_cost"):
        coverage_cost(GRID, np.ones(7), CORNERS)
    with pytest.raises(
        ParameterError, match=r"'labels' parameter of cell_masses must be labels in \[0, 4\)"
    ):
        cell_masses(GRID, np.ones(len(GRID)), np.full(len(GRID), 4), 4)


def test_cost_of_one_central_site_is_the_polar_moment() -> None:
    # int_square |q - (1/2, 1/2)|^2 dq = 1/6; the midpoint rule loses h^2 / 12 per axis.
    h = GRID.step
    assert coverage_cost(GRID, np.ones(len(GRID)), [0.5, 0.5]) == pytest.approx(
        1 / 6 - h**2 / 6, abs=1e-13
    )


def test_cost_matches_brute_force_and_drops_at_the_centroids(rng: np.random.Generator) -> None:
    mu = paper_field()(GRID.points)
    sites = sample_uniform(SQUARE, 8, rng)
    d2 = ((GRID.points[:, None, :] - sites[None]) ** 2).sum(axis=-1).min(axis=1)
    h = coverage_cost(GRID, mu, sites)
    assert h == pytest.approx(float(np.sum(GRID.weights * mu * d2)), rel=1e-12)
    assert coverage_cost(GRID, mu, centroids(GRID, mu, sites)) <= h * (1 + 1e-12)


@pytest.mark.parametrize("snap", [False, True])
def test_tree_search_for_many_sites_equals_the_blocks(rng: np.random.Generator, snap: bool) -> None:
    """Labels, distances and ties (lowest index) agree exactly, bisector points included."""
    from ecfleet.coverage.voronoi import _nearest_blocks, _nearest_tree

    points = rng.uniform(0.0, 1000.0, (20_000, 2))
    sites = rng.uniform(0.0, 1000.0, (200, 2))
    if snap:  # points and sites on lattices: many points equidistant from 2-4 sites
        points, sites = np.round(points / 5.0) * 5.0, np.round(sites / 50.0) * 50.0
    tree, blocks = _nearest_tree(points, sites), _nearest_blocks(points, sites)
    np.testing.assert_array_equal(tree[0], blocks[0])
    np.testing.assert_array_equal(tree[1], blocks[1])
