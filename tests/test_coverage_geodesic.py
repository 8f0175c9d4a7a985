"""Coverage on non-convex areas with holes: geodesic distance, partition, cost, Lloyd, cells, Phase I."""

from __future__ import annotations

import heapq

import numpy as np
import pytest
import shapely

from ecfleet.coverage.cost import coverage_cost
from ecfleet.coverage.domain import Domain
from ecfleet.coverage.fields import GaussianBumps
from ecfleet.coverage.geodesic import LATTICE_OFFSETS, GeodesicMetric
from ecfleet.coverage.grid import QuadratureGrid, pull_inside
from ecfleet.coverage.lloyd import best_coverage, kmeans_pp, lloyd
from ecfleet.coverage.polygons import voronoi_cells
from ecfleet.coverage.sampling import sample_uniform
from ecfleet.coverage.search import search_basins
from ecfleet.coverage.voronoi import centroids, nearest, partition

# An L (north, east): the arm north < 40 spans east 0-100, the arm east < 40 spans north 0-100.
L_SHAPE = [[0, 0], [100, 0], [100, 40], [40, 40], [40, 100], [0, 100]]
L_HOLES = [[[10, 10], [25, 10], [25, 25], [10, 25]], [[60, 15], [80, 15], [70, 30]]]
SQUARE_HOLE = [[30, 30], [70, 30], [70, 70], [30, 70]]


@pytest.fixture(scope="module")
def holed() -> Domain:
    return Domain.from_vertices(L_SHAPE, holes=L_HOLES)


@pytest.fixture(scope="module")
def holed_grid(holed: Domain) -> QuadratureGrid:
    return QuadratureGrid.from_domain(holed, 2.0)


def _field() -> GaussianBumps:
    return GaussianBumps(
        np.array([[20.0, 80.0], [80.0, 20.0], [15.0, 15.0]]),
        np.array([10.0, 8.0, 5.0]),
        np.array([300.0, 300.0, 200.0]),
    )


def _true_geodesic(domain: Domain, start: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Shortest in-area paths from ``start`` to each of ``ends``: Dijkstra on the visibility graph."""
    corners = np.concatenate([domain.vertices, *domain.holes])
    out = np.empty(len(ends))
    for k, end in enumerate(ends):
        nodes = np.concatenate([start[None], corners, end[None]])
        dist = np.full(len(nodes), np.inf)
        dist[0] = 0.0
        heap = [(0.0, 0)]
        while heap:
            d, i = heapq.heappop(heap)
            if d > dist[i]:
                continue
            sees = domain.covers_segments(np.broadcast_to(nodes[i], nodes.shape), nodes)
            step = np.where(sees, d + np.linalg.norm(nodes - nodes[i], axis=1), np.inf)
            for j in np.flatnonzero(step < dist):
                dist[j] = step[j]
                heapq.heappush(heap, (step[j], int(j)))
        out[k] = dist[-1]
    return out


def test_the_grid_of_a_holed_area_integrates_over_the_area_alone(holed, holed_grid):
    g = holed_grid
    assert g.weights.sum() == pytest.approx(holed.area, rel=1e-12)
    assert np.all(holed.contains(g.points))
    # An affine integrand is integrated exactly (the points are the pieces' centroids where
    # those lie in the area; none of this L's pieces is non-convex).
    exact = shapely.centroid(holed.polygon).coords[0]
    assert g.integrate(g.points[:, 0]) / holed.area == pytest.approx(exact[0], rel=1e-9)
    assert g.integrate(g.points[:, 1]) / holed.area == pytest.approx(exact[1], rel=1e-9)
    assert g.metric is not None and g.metric is g.metric  # built once


def test_a_convex_grid_is_unchanged_and_has_no_metric():
    square = Domain.square(1.0)
    g = QuadratureGrid.from_domain(square, 0.07)
    assert g.metric is None
    assert g.weights.sum() == pytest.approx(1.0, rel=1e-12)


def test_a_cell_cut_by_a_reflex_corner_gets_a_point_inside_the_area():
    # The reflex corner (1.5, 1.5) in the middle of a cell: the clipped cell is an L whose
    # centroid lies outside the area.
    domain = Domain.from_vertices([[0, 0], [3, 0], [3, 1.5], [1.5, 1.5], [1.5, 3], [0, 3]])
    g = QuadratureGrid.from_domain(domain, 1.0)
    assert np.all(domain.contains(g.points))
    assert g.weights.sum() == pytest.approx(domain.area, rel=1e-12)


def test_geodesic_distance_around_a_hole_is_within_the_lattice_error():
    domain = Domain.from_vertices([[0, 0], [100, 0], [100, 100], [0, 100]], holes=[SQUARE_HOLE])
    g = QuadratureGrid.from_domain(domain, 2.0)
    site = np.array([10.0, 50.0])  # south of the hole: its north side is hidden
    pick = np.random.default_rng(0).choice(len(g), 150, replace=False)
    true = _true_geodesic(domain, site, g.points[pick])
    for offsets, bound in ((LATTICE_OFFSETS, 0.0275), (LATTICE_OFFSETS[:4], 0.0824)):
        metric = GeodesicMetric.build(domain, g.points, g.index, g.step, offsets)
        rel = metric.distances(site)[pick] / true - 1.0
        assert rel.min() >= -1e-12  # never shorter than the shortest path
        assert rel.max() <= bound
    behind = (g.points[pick, 0] > 72.0) & (np.abs(g.points[pick, 1] - 50.0) < 15.0)
    assert np.any(behind)
    assert np.all(true[behind] > np.linalg.norm(g.points[pick][behind] - site, axis=1) + 1.0)


def test_visibility_agrees_with_segment_covering(holed, holed_grid, rng):
    metric = holed_grid.metric
    sites = np.concatenate(
        [
            sample_uniform(holed, 6, rng),
            holed_grid.points[rng.choice(len(holed_grid), 4)],  # on the lattice
            np.array([[10.0, 10.0], [40.0, 40.0], [25.0, 17.5], [70.0, 30.0]]),  # on the boundary
        ]
    )
    for s in sites:
        truth = holed.covers_segments(
            np.broadcast_to(s, holed_grid.points.shape), holed_grid.points
        )
        assert np.array_equal(metric.visible(s), truth)


def test_the_partition_never_gives_a_site_points_behind_a_wall():
    # A wall (a thin hole) from the west edge almost to the east edge: the two sites face
    # each other across it, each nearer in a straight line to the points beyond.
    domain = Domain.from_vertices(
        [[0, 0], [100, 0], [100, 100], [0, 100]], holes=[[[49, 0.5], [51, 0.5], [51, 90], [49, 90]]]
    )
    g = QuadratureGrid.from_domain(domain, 2.0)
    sites = np.array([[45.0, 30.0], [55.0, 30.0]])
    labels, d2 = partition(g, sites)
    south = g.points[:, 0] < 49.0
    north = g.points[:, 0] > 51.0
    low = g.points[:, 1] < 80.0  # far from the gap at the east end
    assert np.all(labels[south & low] == 0)
    assert np.all(labels[north & low] == 1)
    # Euclidean labels would have split at the wall anyway; distances show the detour.
    sees = g.metric.visible(sites[0])
    assert not np.any(sees[north & low])
    assert np.all(
        np.sqrt(d2) >= np.min(np.linalg.norm(g.points[:, None] - sites, axis=2), 1) - 1e-9
    )


def test_cost_and_partition_on_a_convex_domain_are_the_euclidean_ones(rng):
    square = Domain.square(1.0)
    g = QuadratureGrid.from_domain(square, 0.05)
    mu = rng.random(len(g))
    x = sample_uniform(square, 7, rng)
    labels, d2 = nearest(g.points, x)
    assert np.array_equal(partition(g, x)[0], labels)
    assert coverage_cost(g, mu, x) == float((g.weights * mu) @ d2)


def test_lloyd_on_an_l_shape_keeps_centroids_in_their_cells_and_never_raises_the_cost(
    holed, holed_grid, rng
):
    g = holed_grid
    mu = _field()(g.points)
    x0 = sample_uniform(holed, 6, rng)
    result = lloyd(g, mu, x0)
    assert result.converged
    assert np.all(np.diff(result.costs) <= 1e-9 * result.costs[0])
    assert result.cost == pytest.approx(coverage_cost(g, mu, result.sites), rel=1e-12)
    assert np.all(holed.contains(result.sites))
    # One Lloyd step from anywhere: each centroid is in the area and in its own cell.
    x = sample_uniform(holed, 6, rng)
    labels = partition(g, x)[0]
    c = centroids(g, mu, x, labels)
    assert np.all(holed.contains(c))
    owner = labels[g.metric._tree.query(c)[1]]
    moved = np.any(c != x, axis=1)
    assert np.all(owner[moved] == np.flatnonzero(moved))


def test_lloyd_in_a_u_shape_converges_to_a_cheaper_formation_than_its_start(rng):
    u = Domain.from_vertices(
        [[0, 0], [60, 0], [60, 60], [0, 60], [0, 40], [40, 40], [40, 20], [0, 20]],
        holes=[[[45, 25], [55, 25], [55, 35], [45, 35]]],
    )
    g = QuadratureGrid.from_domain(u, 2.0)
    mu = np.ones(len(g))
    x0 = g.points[rng.choice(len(g), 4, replace=False)]
    result = lloyd(g, mu, x0)
    assert result.costs[-1] <= result.costs[0]
    assert np.all(np.diff(result.costs) <= 1e-9 * result.costs[0])
    assert np.all(u.contains(result.sites))


def test_degenerate_sites_on_a_holed_domain_raise_nothing(holed, holed_grid):
    g = holed_grid
    mu = _field()(g.points)
    cases = {
        "duplicates": np.array([[5.0, 5.0], [5.0, 5.0], [30.0, 70.0], [30.0, 70.0]]),
        "collinear": np.column_stack([np.full(5, 35.0), np.linspace(2.0, 98.0, 5)]),
        "cocircular": 20.0
        + 15.0 * np.column_stack([np.cos(np.arange(6) / 6 * 2 * np.pi), np.sin(np.arange(6))]),
        "lattice": g.points[:8].copy(),
        "outside": np.array([[80.0, 80.0], [-5.0, 50.0], [17.0, 17.0]]),  # off the area, in a hole
        "on corners": np.array([[40.0, 40.0], [10.0, 10.0], [100.0, 0.0]]),
    }
    for name, x in cases.items():
        labels, d2 = partition(g, x)
        assert np.all(np.isfinite(d2)), name
        assert labels.min() >= 0 and labels.max() < len(x), name
        cells = voronoi_cells(holed, x, g)
        assert len(cells) == len(x)
        assert all(isinstance(c, shapely.Polygon) and c.is_valid for c in cells), name
        # Ties on the lattice can cut a cell of such sites in pieces; it keeps its largest.
        assert 0.9 * holed.area <= sum(c.area for c in cells) <= holed.area * (1 + 1e-9), name
        result = lloyd(g, mu, x, max_iter=20)
        assert np.all(np.diff(result.costs) <= 1e-9 * result.costs[0]), name
        assert np.all(holed.contains(result.sites)), name
    # Of identical sites the first gets the cell.
    cells = voronoi_cells(holed, cases["duplicates"], g)
    assert cells[1].is_empty and cells[3].is_empty and cells[0].area > 0.0


def test_the_partition_polygons_tile_the_area_and_hold_their_sites(holed, holed_grid, rng):
    x = sample_uniform(holed, 5, rng)
    cells = voronoi_cells(holed, x, holed_grid)
    union = shapely.union_all(cells)
    assert union.area == pytest.approx(holed.area, rel=1e-9)
    assert shapely.covers(holed.polygon.buffer(1e-9), union)
    assert sum(c.area for c in cells) == pytest.approx(holed.area, rel=1e-9)  # disjoint
    # Without a grid: drawn on a default one.
    default = voronoi_cells(holed, x)
    assert sum(c.area for c in default) == pytest.approx(holed.area, rel=1e-9)


# Sites whose lattice partition once cut a cell in pieces: a strip along the far bisector of two
# close sites (first), and a sliver the triangle's slanted edge cut off a lattice cell (second).
DETACHING_SITES = [
    [[49.16, 23.44], [6.76, 71.29], [55.43, 17.58], [50.66, 34.20], [20.24, 25.73]],
    [[14.27, 49.24], [96.18, 35.07], [47.14, 16.73], [26.00, 34.32], [53.11, 9.54]],
]


@pytest.mark.parametrize("sites", DETACHING_SITES)
def test_no_piece_of_the_area_is_dropped_when_the_lattice_cuts_a_cell(holed, sites):
    cells = voronoi_cells(holed, sites)
    assert all(isinstance(c, shapely.Polygon) and c.is_valid for c in cells)
    assert sum(c.area for c in cells) == pytest.approx(holed.area, rel=1e-9)
    assert shapely.union_all(cells).area == pytest.approx(holed.area, rel=1e-9)


def test_multi_start_and_basin_search_work_on_a_holed_area(holed, holed_grid, rng):
    g = holed_grid
    mu = _field()(g.points)
    best = best_coverage(g, mu, 4, rng, starts=4)
    assert np.all(holed.contains(best.sites))
    assert best.cost == pytest.approx(coverage_cost(g, mu, best.sites), rel=1e-12)
    search = search_basins(
        g, mu, 4, rng, min_chains=2, max_chains=2, patience=2, explore_points=400, refine=1
    )
    assert search.explore_points < len(g)  # the binned geodesic grid
    assert np.all(holed.contains(search.result.sites))
    assert search.result.cost == pytest.approx(coverage_cost(g, mu, search.result.sites), rel=1e-9)
    seeds = kmeans_pp(g.points, g.weights * mu, 5, rng, metric=g.metric)
    assert np.all(holed.contains(seeds))


def test_pull_inside_moves_points_into_the_area_not_into_a_hole(holed):
    points = np.array([[17.0, 17.5], [70.0, 22.0], [60.0, 60.0], [-1.0, 50.0], [5.0, 5.0]])
    pulled = pull_inside(holed, points.copy())
    assert np.all(holed.contains(pulled))
    assert np.array_equal(pulled[-1], points[-1])  # inside: untouched
    assert np.linalg.norm(pulled[0] - [10.0, 17.5]) < 1e-6  # to the nearest side of the hole


def test_a_passage_narrower_than_the_lattice_still_connects_every_point():
    # Two rooms joined by a slot 0.2 m wide on a 2 m lattice: the lattice graph falls in
    # pieces (its edges leave the slot), which are joined again.
    rooms = Domain.from_vertices(
        [
            [0, 0],
            [20, 0],
            [20, 9.7],
            [30, 9.7],
            [30, 0],
            [50, 0],
            [50, 20],
            [30, 20],
            [30, 9.9],
            [20, 9.9],
            [20, 20],
            [0, 20],
        ]
    )
    g = QuadratureGrid.from_domain(rooms, 2.0)
    d = g.metric.distances(np.array([5.0, 5.0]))
    assert np.all(np.isfinite(d))
    far_room = g.points[:, 0] > 32.0
    assert np.all(d[far_room] >= 27.0 - 1e-9)  # at least the way through the slot
