"""Uniform sampling of a domain from an injected Generator."""

from __future__ import annotations

import numpy as np
import pytest

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.sampling import sample_uniform
from ecfleet.errors import ParameterError

SLIVER = Domain.from_vertices([[0, 0], [1, 0], [0.5, 1e-3]])
TRIANGLE = Domain.from_vertices([[0, 0], [100, 0], [30, 90]])


@pytest.mark.parametrize(
    "domain", [Domain.square(), TRIANGLE, SLIVER], ids=["square", "triangle", "sliver"]
)
def test_samples_stay_inside_and_are_reproducible(domain: Domain, seed: int) -> None:
    points = sample_uniform(domain, 500, np.random.default_rng(seed))
    assert points.shape == (500, 2)
    assert np.all(domain.contains(points))
    np.testing.assert_array_equal(points, sample_uniform(domain, 500, np.random.default_rng(seed)))


def test_samples_are_uniform(rng: np.random.Generator) -> None:
    n = 20_000
    points = sample_uniform(TRIANGLE, n, rng)
    # Mean within 5 standard errors of the area centroid (per coordinate).
    np.testing.assert_array_less(
        np.abs(points.mean(axis=0) - TRIANGLE.centroid), 5 * points.std(axis=0) / np.sqrt(n)
    )
    # The fraction below the half-height line is 3/4 of the triangle's area.
    below = np.mean(points[:, 1] < 45.0)
    assert abs(below - 0.75) < 5 * np.sqrt(0.75 * 0.25 / n)


def test_zero_points_and_refusals(rng: np.random.Generator) -> None:
    assert sample_uniform(Domain.square(), 0, rng).shape == (0, 2)
    with pytest.raises(
        ParameterError, match=r"The 'n' parameter of sample_uniform must be an int >= 0\. Got -1"
    ):
        sample_uniform(Domain.square(), -1, rng)
    with pytest.raises(
        ParameterError, match="'rng' parameter of sample_uniform must be a numpy.random.Generator"
    ):
        sample_uniform(Domain.square(), 3, 42)  # type: ignore[arg-type]
