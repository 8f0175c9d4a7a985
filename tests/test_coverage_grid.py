"""QuadratureGrid: clipped cell-centred lattices integrate over convex domains exactly where they should."""

from __future__ import annotations

import numpy as np
import pytest

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.errors import ParameterError

DOMAINS = {
    "square": Domain.square(),
    "offset-square": Domain.square(120.0, origin=(-40.0, 300.0)),
    "triangle": Domain.from_vertices([[0, 0], [1, 0], [0.3, 0.9]]),
    "hexagon": Domain.from_vertices(
        np.c_[np.cos(np.arange(6) * np.pi / 3), np.sin(np.arange(6) * np.pi / 3)]
    ),
    "sliver": Domain.from_vertices([[0, 0], [1, 0], [0.5, 1e-3]]),
}


def test_unit_square_step_005_is_the_20x20_cell_centred_grid() -> None:
    grid = QuadratureGrid.from_domain(Domain.square(), 0.05)
    assert len(grid) == 400
    assert grid.shape == (20, 20)
    np.testing.assert_allclose(grid.weights, 0.0025, rtol=1e-12)
    centres = (np.arange(20) + 0.5) * 0.05
    expected = np.stack(np.meshgrid(centres, centres, indexing="ij"), axis=-1).reshape(-1, 2)
    np.testing.assert_allclose(grid.points, expected, atol=1e-15)
    np.testing.assert_array_equal(grid.origin, [0.0, 0.0])
    np.testing.assert_allclose(grid.lattice_centres()[0], centres)


@pytest.mark.parametrize("name", list(DOMAINS))
@pytest.mark.parametrize("cells", [7, 20, 63])
def test_weights_sum_to_area_and_points_lie_inside_their_cells(name: str, cells: int) -> None:
    domain = DOMAINS[name]
    b = domain.bounds
    step = max(b[2] - b[0], b[3] - b[1]) / cells
    grid = QuadratureGrid.from_domain(domain, step)
    assert grid.weights.sum() == pytest.approx(domain.area, rel=1e-9)
    assert np.all(grid.weights > 0) and np.all(grid.weights <= step**2 * (1 + 1e-12))
    assert np.all(domain.contains(grid.points))
    lower = grid.origin + grid.index * step
    assert np.all(grid.points >= lower - 1e-9 * step) and np.all(
        grid.points <= lower + step * (1 + 1e-9)
    )
    assert len(np.unique(grid.index, axis=0)) == len(grid)
    np.testing.assert_array_equal(grid.origin, b[:2])


@pytest.mark.parametrize("name", ["triangle", "hexagon", "sliver"])
def test_affine_integrands_are_exact(name: str) -> None:
    domain = DOMAINS[name]
    grid = QuadratureGrid.from_domain(domain, 0.037)
    moment = np.array([grid.integrate(grid.points[:, 0]), grid.integrate(grid.points[:, 1])])
    np.testing.assert_allclose(moment, domain.area * domain.centroid, rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("cells", [10, 40])
def test_midpoint_error_on_the_square_is_h2_over_12(cells: int) -> None:
    # The cell-centred rule is the composite midpoint rule: int_0^1 x^2 = 1/3 - h^2 / 12 exactly.
    h = 1.0 / cells
    grid = QuadratureGrid.from_domain(Domain.square(), h)
    assert grid.integrate(grid.points[:, 0] ** 2) == pytest.approx(1 / 3 - h**2 / 12, abs=1e-13)


def test_to_lattice_scatters_values_and_fills_outside() -> None:
    grid = QuadratureGrid.from_domain(DOMAINS["triangle"], 0.1)
    values = np.arange(len(grid), dtype=float)
    lattice = grid.to_lattice(values)
    assert lattice.shape == grid.shape
    np.testing.assert_array_equal(lattice[grid.index[:, 0], grid.index[:, 1]], values)
    assert np.isnan(lattice).sum() == grid.shape[0] * grid.shape[1] - len(grid)
    assert np.isnan(lattice[-1, -1])  # the corner (max north, max east) is outside the triangle
    assert np.all(grid.to_lattice(values, fill=-1.0) >= -1.0)


@pytest.mark.parametrize("step", [0, -1.0, float("nan"), float("inf"), "0.1", 1e-5])
def test_bad_steps_are_refused(step: object) -> None:
    with pytest.raises(
        ParameterError,
        match=r"^The 'step' parameter of QuadratureGrid.from_domain must be a float > 0",
    ):
        QuadratureGrid.from_domain(Domain.square(), step)


def test_integrate_checks_the_shape() -> None:
    grid = QuadratureGrid.from_domain(Domain.square(), 0.25)
    with pytest.raises(ParameterError, match=r"must be an array of shape \(16,\)"):
        grid.integrate(np.ones(15))
