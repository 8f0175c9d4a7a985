"""Exact Voronoi cells clipped to the domain: they tile it, in site order, and agree with the grid.

Every site set, random or degenerate, goes through one check (:func:`_assert_partition`):
valid polygons; each cell inside the domain and inside its site's Voronoi region (no vertex
beyond a bisector: convex cells are decided by their vertices); areas summing to the domain's;
union equal to the domain and pairwise disjoint interiors (GEOS overlays); every grid point in
the cell of the site :func:`assign` gives it, unless it is a tie in assign's arithmetic.
"""

from __future__ import annotations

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
STRIP = Domain.from_vertices([[0, 0], [200, 0], [200, 20], [0, 20]])  # 200 m x 20 m
_ANGLES = 2 * np.pi * np.arange(720) / 720
DISC = Domain.from_vertices(np.c_[50 + 40 * np.cos(_ANGLES), -30 + 40 * np.sin(_ANGLES)])
DOMAINS = {"square": Domain.square(), "hexagon": HEXAGON, "triangle": TRIANGLE, "strip": STRIP}
DOMAINS["disc"] = DISC

# Sites of `ecfleet simulate --preset paper --vehicles 16 --planner maxvar --phase2-start global
# --seed 7102` when GEOS's Voronoi builder + overlay raised TopologyException (lattice sites).
CRASH = [
    [0.617847669088526, 0.7571191727213149],
    [0.8250000000000001, 0.225],
    [0.225, 0.675],
    [0.275, 0.7250000000000001],
    [0.875, 0.17500000000000002],
    [0.125, 0.32500000000000007],
    [0.17500000000000002, 0.9750000000000001],
    [0.275, 0.625],
    [0.17500000000000002, 0.925],
    [0.7606267685718641, 0.8463760611431185],
    [0.6100342569717649, 0.8543095050093137],
    [0.8250000000000001, 0.17500000000000002],
    [0.675, 0.125],
    [0.32500000000000007, 0.675],
    [0.32500000000000007, 0.07500000000000001],
    [0.32500000000000007, 0.025],
]
_EPS = float(np.finfo(np.float64).eps)


def _assert_partition(domain: Domain, sites: np.ndarray, cells: list[shapely.Polygon]) -> None:
    x = np.asarray(sites, dtype=np.float64)
    assert len(cells) == x.shape[0]
    assert all(isinstance(c, shapely.Polygon) for c in cells)
    assert all(shapely.is_valid(cells))
    scale = max(domain.diameter, float(np.abs(x).max()), float(np.abs(domain.vertices).max()))
    first = np.sort(np.unique(x, axis=0, return_index=True)[1])
    assert all(cells[i].is_empty for i in np.setdiff1d(np.arange(x.shape[0]), first))
    for i, cell in enumerate(cells):
        if cell.is_empty:
            continue
        v = shapely.get_coordinates(cell)
        assert domain.distance_outside(v).max() <= 1e-12 * scale
        others = x[np.any(x != x[i], axis=1)]
        normal = others - x[i]
        beyond = ((v[:, None, :] - 0.5 * (others + x[i])[None]) * normal[None]).sum(axis=2)
        assert np.all(beyond / np.linalg.norm(normal, axis=1) <= 1e-9 * scale)
    assert sum(c.area for c in cells) == pytest.approx(domain.area, rel=1e-9)
    # GEOS's floating-point overlay can drop a cell whose vertices differ from its neighbours'
    # by round-off (it did on a hexagon's lattice); snap-rounding to 1e-12 of the extent cannot.
    snap = 1e-12 * scale
    union = shapely.union_all(cells, grid_size=snap)
    assert shapely.symmetric_difference(union, domain.polygon).area <= 1e-9 * domain.area
    a, b = shapely.STRtree(cells).query(cells, predicate="intersects")
    pairs = a < b
    both = shapely.intersection(np.take(cells, a[pairs]), np.take(cells, b[pairs]), grid_size=snap)
    assert np.all(shapely.area(both) <= 1e-9 * domain.area)
    _assert_agrees_with_assign(domain, x, x[first], cells, scale)


def _assert_agrees_with_assign(
    domain: Domain,
    x: np.ndarray,
    distinct: np.ndarray,
    cells: list[shapely.Polygon],
    scale: float,
) -> None:
    """Each grid point lies in the cell of its label, but for ties in ``assign``'s rounding."""
    b = domain.bounds
    grid = QuadratureGrid.from_domain(domain, max(b[2] - b[0], b[3] - b[1]) / 40)
    labels = assign(grid.points, x)
    gap = np.sqrt(shapely.distance(np.take(cells, labels), shapely.points(grid.points)))
    d2 = np.sort(((grid.points[:, None, :] - distinct[None]) ** 2).sum(axis=2), axis=1)
    tie = d2[:, 1] - d2[:, 0] <= 16 * _EPS * scale**2 if distinct.shape[0] > 1 else False
    assert np.all((gap <= 1e-6 * scale) | tie)


def _degenerate(name: str, domain: Domain, rng: np.random.Generator) -> np.ndarray:
    """A degenerate site set of kind ``name`` on ``domain``, drawn from ``rng``."""
    lo, hi = np.array(domain.bounds[:2]), np.array(domain.bounds[2:])
    span = float((hi - lo).max())
    if name == "lattice":  # sites on the grid lattice, as the planner's targets are
        grid = QuadratureGrid.from_domain(domain, span / int(rng.integers(6, 25)))
        pick = rng.choice(len(grid), size=min(len(grid), int(rng.integers(4, 60))), replace=False)
        return np.asarray(grid.points[pick])
    if name == "full lattice":
        return np.asarray(
            QuadratureGrid.from_domain(domain, span / int(rng.integers(4, 16))).points
        )
    if name == "cocircular":  # regular polygons around a centre, with and without the centre
        out = []
        for _ in range(int(rng.integers(1, 4))):
            k, r = int(rng.integers(3, 13)), span * rng.uniform(0.05, 0.4)
            angles = rng.uniform(0, 2 * np.pi) + 2 * np.pi * np.arange(k) / k
            centre = sample_uniform(domain, 1, rng)[0]
            out += [centre + r * np.c_[np.cos(angles), np.sin(angles)], centre[None]]
        return np.concatenate(out)
    if name == "collinear":
        a, b = sample_uniform(domain, 2, rng)
        return a + np.sort(rng.uniform(-0.5, 1.5, int(rng.integers(2, 40))))[:, None] * (b - a)
    if name == "axis collinear":
        t = np.linspace(lo[0], hi[0], int(rng.integers(2, 40)))
        return np.c_[t, np.full(t.size, rng.uniform(lo[1], hi[1]))]
    if name == "duplicates":
        base = sample_uniform(domain, int(rng.integers(2, 20)), rng)
        return base[rng.integers(0, base.shape[0], size=3 * base.shape[0])]
    if name == "near-duplicates":
        base = sample_uniform(domain, int(rng.integers(2, 20)), rng)
        return np.concatenate([base, base + 1e-12 * span * rng.standard_normal(base.shape)])
    if name == "outside":  # in a box three times the domain's
        return lo - span + 3 * span * rng.random((int(rng.integers(2, 40)), 2))
    if name == "many":
        return sample_uniform(domain, 250, rng)
    raise ValueError(name)


DEGENERATE = [
    "lattice",
    "full lattice",
    "cocircular",
    "collinear",
    "axis collinear",
    "duplicates",
    "near-duplicates",
    "outside",
    "many",
]


@pytest.mark.parametrize("domain", DOMAINS.values(), ids=DOMAINS.keys())
@pytest.mark.parametrize("n", [1, 2, 3, 12, 200])
def test_random_sites_tile_the_domain_in_site_order(
    domain: Domain, n: int, rng: np.random.Generator
) -> None:
    sites = sample_uniform(domain, n, rng)
    cells = voronoi_cells(domain, sites)
    _assert_partition(domain, sites, cells)
    for i, cell in enumerate(cells):
        assert cell.covers(shapely.Point(sites[i]))
        # The (convex) cell's centroid is in it, so it is nearest to its own site.
        assert assign(np.asarray(cell.centroid.coords), sites)[0] == i


@pytest.mark.parametrize("domain", DOMAINS.values(), ids=DOMAINS.keys())
@pytest.mark.parametrize("kind", DEGENERATE)
def test_degenerate_sites_tile_the_domain(
    domain: Domain, kind: str, rng: np.random.Generator
) -> None:
    sites = _degenerate(kind, domain, rng)
    _assert_partition(domain, sites, voronoi_cells(domain, sites))


def test_a_mixture_of_every_degeneracy(rng: np.random.Generator) -> None:
    domain = DOMAINS[str(rng.choice(list(DOMAINS)))]
    sites = np.concatenate([_degenerate(kind, domain, rng) for kind in DEGENERATE])
    sites = sites[rng.permutation(sites.shape[0])]
    _assert_partition(domain, sites, voronoi_cells(domain, sites))


def test_the_lattice_sites_that_broke_geos() -> None:
    square = Domain.square()
    _assert_partition(square, np.array(CRASH), voronoi_cells(square, CRASH))


def test_cells_follow_their_sites_under_permutation(rng: np.random.Generator) -> None:
    sites = _degenerate("lattice", HEXAGON, rng)
    order = rng.permutation(sites.shape[0])
    cells = voronoi_cells(HEXAGON, sites)
    permuted = voronoi_cells(HEXAGON, sites[order])
    for i, j in enumerate(order):
        assert shapely.symmetric_difference(permuted[i], cells[j]).area <= 1e-12 * HEXAGON.area


def test_a_finely_sampled_domain_is_clipped_in_batches(rng: np.random.Generator) -> None:
    """30,000 vertices: the cells are clipped a few dozen at a time, and still tile the disc."""
    angles = 2 * np.pi * np.arange(30_000) / 30_000
    disc = Domain.from_vertices(np.c_[np.cos(angles), np.sin(angles)])
    sites = sample_uniform(disc, 60, rng)
    cells = voronoi_cells(disc, sites)
    assert sum(c.area for c in cells) == pytest.approx(disc.area, rel=1e-9)
    for i, cell in enumerate(cells):
        assert cell.is_valid and cell.covers(shapely.Point(sites[i]))
        v = shapely.get_coordinates(cell)
        assert np.hypot(v[:, 0], v[:, 1]).max() <= 1 + 1e-12  # inside the disc
        d2 = ((v[:, None, :] - sites[None]) ** 2).sum(axis=2)  # nearest to its own site
        assert np.all(d2[:, i] <= d2.min(axis=1) + 1e-12)


def test_one_site_gets_the_whole_domain() -> None:
    (cell,) = voronoi_cells(HEXAGON, [[0.1, 0.2]])
    assert shapely.equals(cell, HEXAGON.polygon)
    (outside,) = voronoi_cells(HEXAGON, [[5.0, 5.0]])
    assert shapely.equals(outside, HEXAGON.polygon)


def test_two_and_collinear_sites() -> None:
    square = Domain.square()
    halves = voronoi_cells(square, [[0.5, 0.2], [0.5, 0.8]])
    assert shapely.equals(halves[0], shapely.box(0, 0, 1, 0.5))
    assert shapely.equals(halves[1], shapely.box(0, 0.5, 1, 1))
    strips = voronoi_cells(square, [[0.9, 0.5], [0.1, 0.5], [0.5, 0.5]])
    np.testing.assert_allclose([c.area for c in strips], [0.3, 0.3, 0.4])
    assert strips[0].covers(shapely.Point(0.9, 0.5))
    _assert_partition(square, np.array([[0.9, 0.5], [0.1, 0.5], [0.5, 0.5]]), strips)


def test_duplicate_sites_first_gets_the_cell_later_get_empty() -> None:
    square = Domain.square()
    sites = [[0.8, 0.5], [0.2, 0.5], [0.2, 0.5], [0.8, 0.5], [0.5, 0.1]]
    cells = voronoi_cells(square, sites)
    assert [c.is_empty for c in cells] == [False, False, True, True, False]
    _assert_partition(square, np.array(sites), cells)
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


def test_sites_however_far_out() -> None:
    """Squared distances of 1e300 overflow: far sites that own nothing are dropped first and
    the rest clipped in coordinates scaled by a power of two."""
    square = Domain.square()
    far = [[1e300, 1e300], [0.5, 0.5], [-1e300, 0.3]]
    assert [c.area for c in voronoi_cells(square, far)] == [0.0, 1.0, 0.0]
    opposite = voronoi_cells(square, [[-1e308, 0.0], [1e308, 0.0]])  # bisector x = 0
    assert opposite[0].is_empty and shapely.equals(opposite[1], square.polygon)
    split = voronoi_cells(square, [[3e200, 0.5e200], [3e200, -0.5e200]])  # bisector y = 0
    assert shapely.equals(split[0], square.polygon) and split[1].is_empty
    tiny = voronoi_cells(square, [[1e-300, 0.0], [0.0, 0.0], [0.5, 0.5]])
    np.testing.assert_allclose([c.area for c in tiny], [0.125, 0.0, 0.875], atol=1e-15)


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
