"""Domain: validation of polygons with holes, normalisation, containment and distance."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.errors import GeometryError
from ecfleet.errors import ParameterError
from ecfleet.missions.cli.exits import exit_code

PREFIX = "The 'vertices' parameter of Domain must be a simple polygon with >= 3 vertices. Got "

L_SHAPE = [[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]]
BOW_TIE = [[0, 0], [1, 1], [1, 0], [0, 1]]
SQUARE4 = [[0, 0], [4, 0], [4, 4], [0, 4]]
HEXAGON = np.c_[np.cos(np.arange(6) * np.pi / 3), np.sin(np.arange(6) * np.pi / 3)]


def test_square_attributes() -> None:
    d = Domain.square(2.0, origin=(10.0, -5.0))
    np.testing.assert_array_equal(d.vertices, [[10, -5], [12, -5], [12, -3], [10, -3]])
    assert d.bounds == (10.0, -5.0, 12.0, -3.0)
    assert d.area == pytest.approx(4.0)
    np.testing.assert_allclose(d.centroid, [11.0, -4.0])
    assert d.diameter == pytest.approx(2.0 * np.sqrt(2.0))


def test_vertices_are_normalised_ccw_without_repeats_or_collinear_points() -> None:
    clockwise = [[1, 1], [1, 0], [1, 0], [0, 0], [0, 0.5], [0, 1], [1, 1]]
    d = Domain.from_vertices(clockwise)
    np.testing.assert_array_equal(d.vertices, [[0, 0], [1, 0], [1, 1], [0, 1]])
    assert d.polygon.exterior.is_ccw
    assert not d.vertices.flags.writeable
    same = Domain(shapely.Polygon([(1, 0), (1, 1), (0, 1), (0, 0)]))
    np.testing.assert_array_equal(same.vertices, d.vertices)


def test_thin_sliver_and_hexagon_are_accepted() -> None:
    sliver = Domain.from_vertices([[0, 0], [1, 0], [0.5, 1e-3]])
    assert sliver.area == pytest.approx(5e-4)
    hexagon = Domain.from_vertices(HEXAGON)
    assert hexagon.area == pytest.approx(1.5 * np.sqrt(3.0))
    assert len(hexagon.vertices) == 6


@pytest.mark.parametrize(
    ("vertices", "words"),
    [
        (BOW_TIE, "a self-intersecting polygon (self-intersection at (0.5, 0.5))"),
        ([[0, 0], [1, 1]], "2 distinct vertices"),
        ([[0, 0], [1, 1], [0, 0], [1, 1]], "2 distinct vertices"),
        ([[0, 0], [1, 1], [3, 3]], "a polygon of zero area (all vertices are collinear)"),
        ([[0, 0], [1, 0], [np.nan, 1]], "non-finite coordinates"),
        ([[0, 0], [1, 0], [np.inf, 1]], "non-finite coordinates"),
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], "an array of shape (3, 3)"),
    ],
    ids=["bow-tie", "two-points", "two-distinct", "collinear", "nan", "inf", "3-d"],
)
def test_refusals_name_the_problem_in_one_line(vertices: object, words: str) -> None:
    with pytest.raises(GeometryError) as info:
        Domain.from_vertices(vertices)
    message = str(info.value)
    assert message == PREFIX + words + " instead."
    assert "\n" not in message
    assert isinstance(info.value, ParameterError)
    assert exit_code(info.value) == 2


def test_a_multipolygon_and_an_empty_polygon_are_refused() -> None:
    two = shapely.box(0, 0, 1, 1).union(shapely.box(2, 2, 3, 3))
    with pytest.raises(GeometryError, match="Got a MultiPolygon instead"):
        Domain(two)
    with pytest.raises(GeometryError, match="Got an empty polygon instead"):
        Domain(shapely.Polygon())


def test_an_l_shape_and_a_holed_square_are_domains_that_are_not_convex() -> None:
    l_shape = Domain.from_vertices(L_SHAPE)
    assert not l_shape.is_convex
    assert l_shape.area == pytest.approx(3.0)
    assert l_shape.diameter == pytest.approx(np.hypot(2.0, 2.0))
    holed = Domain.from_vertices(SQUARE4, holes=[[[1, 1], [2, 1], [2, 2], [1, 2]]])
    assert not holed.is_convex
    assert holed.area == pytest.approx(15.0)
    assert not holed.polygon.interiors[0].is_ccw
    np.testing.assert_array_equal(holed.holes[0], [[1, 1], [1, 2], [2, 2], [2, 1]])
    assert not holed.holes[0].flags.writeable
    assert holed.contains([[1.5, 1.5], [0.5, 0.5], [1.0, 1.5]]).tolist() == [False, True, True]
    same = Domain(holed.polygon)
    np.testing.assert_array_equal(same.holes[0], holed.holes[0])
    assert Domain.square(1.0).is_convex and Domain.square(1.0).holes == ()


def test_segments_that_cut_a_corner_or_cross_a_hole_are_not_covered() -> None:
    l_shape = Domain.from_vertices(L_SHAPE)
    starts = [[1.8, 0.5], [1.5, 0.5], [0.5, 0.5], [1.5, 0.5]]
    ends = [[0.5, 1.8], [0.5, 0.5], [0.5, 1.5], [1.5, 0.5]]
    assert l_shape.covers_segments(starts, ends).tolist() == [False, True, True, True]
    holed = Domain.from_vertices(SQUARE4, holes=[[[1, 1], [2, 1], [2, 2], [1, 2]]])
    covered = holed.covers_segments([[0.5, 1.5], [0.5, 0.5]], [[2.5, 1.5], [3.5, 0.5]])
    assert covered.tolist() == [False, True]
    assert Domain.square(1.0).covers_segments([[0.2, 0.2]], [[1.2, 0.2]]).tolist() == [False]


def test_nearest_moves_a_point_in_a_hole_onto_the_hole_boundary() -> None:
    holed = Domain.from_vertices(SQUARE4, holes=[[[1, 1], [2, 1], [2, 2], [1, 2]]])
    np.testing.assert_allclose(holed.nearest([[1.2, 1.5], [0.5, 0.5]]), [[1.0, 1.5], [0.5, 0.5]])


@pytest.mark.parametrize(
    ("holes", "words"),
    [
        ([[[5, 5], [6, 5], [6, 6]]], "a hole outside the outline"),
        ([[[0, 2], [2, 1], [4, 2], [2, 3]]], "a hole that splits the area in two"),
        ([[[-1, 1], [5, 1], [5, 2], [-1, 2]]], "a hole crossing the outline or another hole"),
        ([[[1, 1], [2, 2], [2, 1], [1, 2]]], "a self-intersecting hole"),
        ([[[1, 1], [2, 2]]], "hole 0 with fewer than 3 distinct vertices"),
    ],
    ids=["outside", "splits", "crosses", "bow-tie", "two-points"],
)
def test_bad_holes_are_refused_in_one_line_naming_holes(holes: object, words: str) -> None:
    with pytest.raises(GeometryError) as info:
        Domain.from_vertices(SQUARE4, holes=holes)  # type: ignore[arg-type]
    message = str(info.value)
    assert message.startswith("The 'holes' parameter of Domain must be a simple polygon")
    assert words in message
    assert "\n" not in message


def test_square_refuses_bad_side() -> None:
    with pytest.raises(
        ParameterError, match=r"The 'side' parameter of Domain.square must be a float > 0\. Got -1"
    ):
        Domain.square(-1)


def test_contains_counts_boundary_and_is_vectorised() -> None:
    d = Domain.from_vertices([[0, 0], [2, 0], [0, 2]])
    points = np.array([[0, 0], [1, 1], [0.5, 0.5], [1.0, 0.0], [1.01, 1.0], [-1e-9, 0.5], [3, 3]])
    np.testing.assert_array_equal(d.contains(points), [True, True, True, True, False, False, False])
    assert d.contains(np.empty((0, 2))).shape == (0,)
    assert d.contains([0.1, 0.1]).tolist() == [True]


def test_distance_outside() -> None:
    d = Domain.square()
    points = np.array([[0.5, 0.5], [1.0, 0.3], [2.0, 0.5], [2.0, 2.0], [-0.5, 0.5]])
    np.testing.assert_allclose(d.distance_outside(points), [0.0, 0.0, 1.0, np.sqrt(2.0), 0.5])


def test_a_fine_convex_polygon_keeps_its_vertices_and_diameter() -> None:
    """60,000 vertices on an ellipse turn by 1e-4 rad each: convex, not collinear."""
    t = np.linspace(0.0, 2.0 * np.pi, 60_000, endpoint=False)
    d = Domain.from_vertices(np.column_stack([50.0 * np.cos(t), 30.0 * np.sin(t)]))
    assert d.vertices.shape == (60_000, 2)
    assert d.diameter == pytest.approx(100.0, rel=1e-9)  # the major axis


def test_diameter_of_a_many_sided_polygon_matches_all_pairs(rng: np.random.Generator) -> None:
    angles = np.sort(rng.uniform(0.0, 2.0 * np.pi, 800))
    radii = rng.uniform(1.0, 3.0, size=2)
    v = np.column_stack([radii[0] * np.cos(angles), radii[1] * np.sin(angles)])
    d = Domain.from_vertices(v)
    gaps = d.vertices[:, None, :] - d.vertices[None, :, :]
    assert d.diameter == pytest.approx(float(np.sqrt((gaps**2).sum(axis=-1).max())), rel=1e-12)


def test_nearest_moves_outside_points_onto_the_boundary_and_keeps_inside_ones(
    rng: np.random.Generator,
) -> None:
    hexagon = Domain.from_vertices(
        [[50, 100], [93.3, 75], [93.3, 25], [50, 0], [6.7, 25], [6.7, 75]]
    )
    pts = rng.uniform(-50, 150, (300, 2))
    moved = hexagon.nearest(pts)
    inside = hexagon.contains(pts)
    np.testing.assert_array_equal(moved[inside], pts[inside])
    assert np.all(hexagon.distance_outside(moved) < 1e-9)
    # Each outside point goes to the closest point of the polygon, nowhere nearer exists.
    for p, q in zip(pts[~inside], moved[~inside], strict=True):
        assert np.linalg.norm(p - q) == pytest.approx(float(hexagon.distance_outside(p)[0]))
