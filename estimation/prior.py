"""Readings drawn from a known GP prior, along straight tracks or scattered: recovery checks of fits."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ecfleet.checks import check_int, check_points, check_positive
from ecfleet.errors import ParameterError
from ecfleet.estimation.hyper import Hyperparameters

OWNER = "sample_readings"

# Diagonal jitter of the prior covariance when drawing, times lam: the squared-exponential
# matrix of readings far closer than a length scale is singular to round-off. Its effect on a
# draw (1e-4 prior standard deviations) is far below any sensor noise.
_JITTER = 1e-8


def sample_readings(
    hyper: Hyperparameters, points: NDArray[np.float64], rng: np.random.Generator
) -> NDArray[np.float64]:
    """Readings ``y = m + f(x) + nu`` at ``points``, with ``f`` drawn from the GP prior ``hyper``.

    ``f ~ GP(0, lam exp(-|a - b|^2 / w))`` jointly at the points (a Cholesky factor of the
    prior covariance, O(n^3)), ``nu ~ N(0, sigma^2)`` independently.

    Parameters
    ----------
    hyper : Hyperparameters
        The prior and the sensor noise.
    points : array of shape (n, 2)
        Reading locations, length units.
    rng : numpy.random.Generator

    Returns
    -------
    values : array of shape (n,)
        Field units.
    """
    if not isinstance(hyper, Hyperparameters):
        raise ParameterError("hyper", OWNER, "a Hyperparameters", hyper)
    x = check_points(points, "points", OWNER, allow_empty=True)
    n = x.shape[0]
    cov = hyper.kernel.matrix(x, x)
    cov.flat[:: n + 1] += _JITTER * hyper.variance
    field = np.linalg.cholesky(cov) @ rng.standard_normal(n)
    noise = rng.normal(0.0, math.sqrt(hyper.noise_variance), n)
    return np.asarray(hyper.mean + field + noise, dtype=np.float64)


def track_points(
    size: tuple[float, float], n: int, rng: np.random.Generator, *, tracks: int = 8
) -> NDArray[np.float64]:
    """``n`` reading locations along ``tracks`` straight lines across a rectangle, as a fleet flies.

    Each track is the chord of the rectangle ``[0, size[0]] x [0, size[1]]`` through a
    uniform point with a uniform heading; its readings are evenly spaced along it (the
    readings are shared out as evenly as possible between the tracks).

    Parameters
    ----------
    size : tuple of 2 floats
        Extent north and east, length units, > 0.
    n : int
        Readings (>= 0).
    rng : numpy.random.Generator
    tracks : int, default 8
        Straight tracks (>= 1).

    Returns
    -------
    points : array of shape (n, 2)
    """
    height = check_positive(size[0], "size", "track_points")
    width = check_positive(size[1], "size", "track_points")
    n = check_int(n, "n", "track_points", minimum=0)
    tracks = check_int(tracks, "tracks", "track_points", minimum=1)
    counts = np.full(tracks, n // tracks)
    counts[: n % tracks] += 1
    out = []
    for k in counts:
        through = rng.uniform((0.0, 0.0), (height, width))
        heading = rng.uniform(0.0, math.pi)
        d = np.array([math.cos(heading), math.sin(heading)])
        # Chord: the parameters t with through + t d inside, along each axis it moves on.
        lo, hi = -math.inf, math.inf
        for axis, limit in enumerate((height, width)):
            if abs(d[axis]) > 1e-12:
                a, b = -through[axis] / d[axis], (limit - through[axis]) / d[axis]
                lo, hi = max(lo, min(a, b)), min(hi, max(a, b))
        t = np.linspace(lo, hi, int(k) + 2)[1:-1]
        out.append(through + t[:, None] * d)
    return np.concatenate(out) if out else np.zeros((0, 2))
