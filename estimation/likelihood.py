"""The exact GP log marginal likelihood of a constant mean plus squared-exponential field plus noise."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import lapack

from ecfleet.estimation.base import EstimationError

OWNER = "MarginalLikelihood"

# The kernel's parameters, in the order of the gradient (of their logs).
KERNEL_PARAMETERS = ("variance", "width", "noise_variance")

_LOG_2PI = math.log(2.0 * math.pi)


@dataclass(frozen=True)
class Likelihood:
    """The log marginal likelihood at one setting of the hyper-parameters.

    Attributes
    ----------
    value : float
        ``log p(y | X, theta)``, nats.
    gradient : array of shape (3,) or None
        Derivatives of ``value`` with respect to ``log lam``, ``log w`` and ``log sigma^2``
        (None when not requested).
    mean : float
        The constant prior mean used: the given one, or its maximum-likelihood (GLS) value.
    """

    value: float
    gradient: NDArray[np.float64] | None
    mean: float


class MarginalLikelihood:
    """Log marginal likelihood of readings ``y = m 1 + f(X) + nu``, ``f ~ GP(0, lam exp(-d^2 / w))``.

    With ``C = K + sigma^2 I``, ``K_ij = lam exp(-|x_i - x_j|^2 / w)`` and ``r = y - m 1``
    (Rasmussen & Williams, *Gaussian Processes for Machine Learning*, eq. 5.8):
    ``log p = -r^T C^{-1} r / 2 - log|C| / 2 - n log(2 pi) / 2``; for each hyper-parameter
    ``theta_j`` (eq. 5.9): ``d log p / d theta_j = tr((alpha alpha^T - C^{-1}) dC/dtheta_j) / 2``
    with ``alpha = C^{-1} r``.

    When the mean is not given it is profiled out: its maximum-likelihood value for the kernel
    is the generalised-least-squares mean ``m = 1^T C^{-1} y / 1^T C^{-1} 1``. The likelihood is
    stationary in ``m`` there, so the profiled likelihood's gradient is eq. 5.9 at fixed ``m``
    (envelope theorem).

    An evaluation costs one Cholesky factorisation, O(n^3 / 3), plus O(2 n^3 / 3) for
    ``C^{-1}`` when the gradient is requested; the squared distances are computed once.

    Parameters
    ----------
    points : array of shape (n, 2)
        Reading locations, length units (validated by the caller).
    values : array of shape (n,)
        Readings ``y``, field units.
    """

    def __init__(self, points: NDArray[np.float64], values: NDArray[np.float64]) -> None:
        # Coordinate-wise differences, as SquaredExponential.matrix takes them.
        d2 = np.subtract.outer(points[:, 0], points[:, 0])
        np.square(d2, out=d2)
        d1 = np.subtract.outer(points[:, 1], points[:, 1])
        np.square(d1, out=d1)
        d2 += d1
        self.sq_dist = d2
        # Strict upper triangle: the only part of C^{-1} that products with it read (below).
        self._sq_upper = np.triu(d2, 1)
        self.values = values
        self._rhs = np.column_stack([values, np.ones(values.shape[0])])

    @property
    def n(self) -> int:
        """Number of readings."""
        return int(self.values.shape[0])

    def __call__(
        self,
        variance: float,
        width: float,
        noise_variance: float,
        mean: float | None = None,
        *,
        gradient: bool = True,
    ) -> Likelihood:
        """Evaluate at ``lam`` (field units^2), ``w`` (length^2), ``sigma^2`` (field units^2), all > 0.

        ``mean`` (field units) None profiles the mean out. The arguments are not checked:
        this is an optimiser's inner loop.

        Raises
        ------
        EstimationError
            If ``C`` is not numerically positive definite (a noise variance far too small for
            the variance, e.g. duplicate readings with ``sigma^2 < 1e-12 lam``).
        """
        n = self.n
        k = np.exp(self.sq_dist * (-1.0 / width))
        k *= variance  # K
        c = k.copy()
        c.flat[:: n + 1] += noise_variance  # C = K + sigma^2 I
        # C is symmetric: its transpose is the Fortran-ordered array LAPACK works on in place.
        chol, info = lapack.dpotrf(c.T, lower=1, overwrite_a=1)
        if info != 0:
            raise EstimationError(
                "noise_variance",
                OWNER,
                f"large enough to keep K + sigma^2 I positive definite (variance "
                f"{variance:.3g}, width {width:.3g})",
                noise_variance,
            )
        sol, _ = lapack.dpotrs(chol, self._rhs, lower=1)
        c_inv_y, c_inv_1 = sol[:, 0], sol[:, 1]
        m = float(c_inv_y.sum() / c_inv_1.sum()) if mean is None else mean  # GLS mean
        alpha = c_inv_y - m * c_inv_1  # C^{-1} (y - m 1)
        r_alpha = float(np.einsum("i,i->", self.values - m, alpha))
        half_logdet = float(np.log(np.diagonal(chol)).sum())  # log|C| / 2
        value = -0.5 * r_alpha - half_logdet - 0.5 * n * _LOG_2PI  # eq. 5.8
        if not gradient:
            return Likelihood(value, None, m)
        # C^{-1} in Fortran order, valid in its lower triangle (the upper one is left over from
        # C): its transpose is C-ordered, as k and the distances, and valid in the upper one.
        c_inv, _ = lapack.dpotri(chol, lower=1, overwrite_c=1)
        trace_inv = float(np.trace(c_inv))
        alpha2 = float(np.einsum("i,i->", alpha, alpha))
        # eq. 5.9 with W = alpha alpha^T - C^{-1}:
        # * log lam: dC = K = C - sigma^2 I, so tr(W K) = r^T alpha - sigma^2 |alpha|^2 - n
        #   + sigma^2 tr(C^{-1});
        # * log sigma^2: dC = sigma^2 I, tr(W dC) = sigma^2 (|alpha|^2 - tr(C^{-1}));
        # * log w: dC = K * d^2 / w, zero on the diagonal and symmetric, so tr(W dC) is twice
        #   its sum over the strict upper triangle.
        w_mat = np.outer(alpha, alpha)
        w_mat -= c_inv.T  # garbage below the diagonal, never read
        w_mat *= k
        d_width = float(np.einsum("ij,ij->", w_mat, self._sq_upper)) / width
        s2 = noise_variance
        grad = np.array(
            [
                0.5 * (r_alpha - s2 * alpha2 - n + s2 * trace_inv),
                d_width,
                0.5 * s2 * (alpha2 - trace_inv),
            ]
        )
        return Likelihood(value, grad, m)
