"""The squared-exponential kernel: values, gradient against finite differences, validation."""

from __future__ import annotations

import numpy as np
import pytest

from ecfleet.errors import ParameterError
from ecfleet.estimation.kernels import SquaredExponential
from ecfleet.missions.cli.exits import exit_code


def test_kernel_matches_formula(rng: np.random.Generator) -> None:
    k = SquaredExponential(variance=2.5, width=0.3)
    a, b = rng.uniform(-1, 1, (7, 2)), rng.uniform(-1, 1, (5, 2))
    expected = np.array([[2.5 * np.exp(-np.sum((p - q) ** 2) / 0.3) for q in b] for p in a])
    np.testing.assert_allclose(k(a, b), expected, rtol=1e-13)
    np.testing.assert_allclose(np.diag(k(a, a)), 2.5)


def test_kernel_accurate_far_from_origin(rng: np.random.Generator) -> None:
    k = SquaredExponential(1.0, 200.0)
    a = rng.uniform(0, 10, (4, 2))
    np.testing.assert_allclose(k(a + 1e6, a + 1e6), k(a, a), rtol=1e-9)


def test_gradient_matches_finite_differences(rng: np.random.Generator) -> None:
    k = SquaredExponential(1.7, 0.05)
    p, b = rng.uniform(0, 1, (6, 2)), rng.uniform(0, 1, (9, 2))
    h = 1e-6
    fd = np.stack([(k(p + h * e, b) - k(p - h * e, b)) / (2 * h) for e in np.eye(2)], axis=-1)
    grad = k.gradient(p, b)
    assert grad.shape == (6, 9, 2)
    np.testing.assert_allclose(grad, fd, atol=1e-7 * np.abs(fd).max())


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (
            {"variance": 0.0},
            "The 'variance' parameter of SquaredExponential must be a float > 0. Got 0.0 instead.",
        ),
        (
            {"width": -1},
            "The 'width' parameter of SquaredExponential must be a float > 0. Got -1 instead.",
        ),
        (
            {"width": float("nan")},
            "The 'width' parameter of SquaredExponential must be a float > 0. Got nan instead.",
        ),
    ],
)
def test_kernel_validation_message(kwargs: dict[str, float], message: str) -> None:
    with pytest.raises(ParameterError) as info:
        SquaredExponential(**kwargs)
    assert str(info.value) == message
    assert exit_code(info.value) == 2


def test_kernel_rejects_bad_points() -> None:
    with pytest.raises(
        ParameterError,
        match=r"^The 'a' parameter of SquaredExponential must be an array of shape \(n, 2\)",
    ):
        SquaredExponential()(np.zeros((3, 3)), np.zeros((1, 2)))


@pytest.mark.parametrize("lattice", [True, False])
def test_weighted_sum_is_the_matrix_product(rng: np.random.Generator, lattice: bool) -> None:
    k = SquaredExponential(1.7, 0.03)
    centres = rng.uniform(0.0, 1.0, (300, 2))
    weights = rng.normal(0.0, 1.0, 300)
    if lattice:  # a fine grid clipped to a triangle: the separable path
        s = np.linspace(-0.1, 1.1, 61)
        north, east = np.meshgrid(s, s, indexing="ij")
        points = np.column_stack([north.ravel(), east.ravel()])
        points = points[points.sum(axis=1) <= 1.0]
    else:
        points = rng.uniform(-0.1, 1.1, (2500, 2))  # crosses the 1024-row chunks
    expected = k(points, centres) @ weights
    got = k.weighted_sum(points, centres, weights)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12 * np.abs(weights).sum())
    assert k.weighted_sum(points[:0], centres, weights).shape == (0,)
    np.testing.assert_array_equal(k.weighted_sum(points, centres[:0], weights[:0]), 0.0)
