"""The random draws of Phase I (paper, Example 1): step directions and truncated-normal step lengths."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.special import ndtr, ndtri

TWO_PI = 2.0 * np.pi


def direction(vectors: NDArray[np.float64], rng: np.random.Generator) -> NDArray[np.float64]:
    """Angles in [0, 2 pi) of ``vectors`` (N, 2); a uniform random angle where a vector vanishes."""
    norm = np.linalg.norm(vectors, axis=1)
    angle = np.mod(np.arctan2(vectors[:, 1], vectors[:, 0]), TWO_PI)
    random_angle = rng.random(vectors.shape[0]) * TWO_PI
    return np.where(norm > 1e-12, angle, random_angle)


def truncated_normal(
    mean: NDArray[np.float64],
    std: NDArray[np.float64],
    low: float,
    high: float,
    rng: np.random.Generator,
) -> NDArray[np.float64]:
    """Samples of N(mean, std^2) truncated to [low, high], by inverting the CDF (vectorised)."""
    lo = ndtr((low - mean) / std)
    hi = ndtr((high - mean) / std)
    u = lo + rng.random(mean.shape) * (hi - lo)
    u = np.clip(u, 1e-300, 1.0 - 1e-16)
    return np.clip(mean + std * ndtri(u), low, high)
