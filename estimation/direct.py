"""The paper's posterior formulas evaluated literally, with a full re-solve: the reference estimator."""

from __future__ import annotations

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from ecfleet.checks import check_points, check_positive, check_values
from ecfleet.estimation.base import EstimationError, check_kernel, clip_variance
from ecfleet.estimation.kernels import SquaredExponential

OWNER = "posterior_direct"


def posterior_direct(
    kernel: SquaredExponential,
    noise_variance: float,
    points: NDArray[np.float64],
    values: NDArray[np.float64],
    grid: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Posterior mean and variance on ``grid`` from all measurements at once.

    Implements paper eq. (Esmu) ``mean(x) = k_x^T (Kbar + s2 I)^{-1} y`` and eq. (Varmu)
    ``var(x) = lam - k_x^T (Kbar + s2 I)^{-1} k_x`` with one Cholesky factorisation of the
    full ``n x n`` matrix: O(n^3 + n^2 G) per call.

    Parameters
    ----------
    kernel : SquaredExponential
    noise_variance : float
        ``sigma^2`` > 0, field units squared.
    points : array of shape (n, 2)
        Measurement locations (n may be 0).
    values : array of shape (n,)
        Measured values ``y``.
    grid : array of shape (G, 2)
        Evaluation points.

    Returns
    -------
    mean : array of shape (G,)
    variance : array of shape (G,)
        Round-off negatives clipped to 0.

    Raises
    ------
    EstimationError
        If ``Kbar + s2 I`` is not numerically positive definite.
    """
    kernel = check_kernel(kernel, OWNER)
    s2 = check_positive(noise_variance, "noise_variance", OWNER)
    x = check_points(points, "points", OWNER, allow_empty=True)
    y = check_values(values, x.shape[0], "values", OWNER)
    g = check_points(grid, "grid", OWNER)
    lam = kernel.variance
    if x.shape[0] == 0:
        return np.zeros(g.shape[0]), np.full(g.shape[0], lam)
    kbar = kernel.matrix(x, x)
    kbar.flat[:: x.shape[0] + 1] += s2  # Kbar + sigma^2 I
    try:
        chol = scipy.linalg.cholesky(kbar, lower=True, overwrite_a=True, check_finite=False)
    except np.linalg.LinAlgError:
        raise EstimationError(
            "noise_variance", OWNER, "large enough to keep Kbar + sigma^2 I positive definite", s2
        ) from None
    k_xg = kernel.matrix(x, g)  # column j is k_x for grid point j
    v = scipy.linalg.solve_triangular(chol, k_xg, lower=True, check_finite=False)
    w = scipy.linalg.solve_triangular(chol, y, lower=True, check_finite=False)
    mean = v.T @ w  # eq. (Esmu): k_x^T L^-T L^-1 y
    var = lam - np.einsum("ij,ij->j", v, v)  # eq. (Varmu)
    return mean, clip_variance(var, lam, OWNER)
