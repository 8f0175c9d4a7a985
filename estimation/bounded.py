"""Bounded-cost Gaussian-process posterior: a recursive (Kalman) update at fixed inducing points.

Approximation (projected process / DTC with an eigen-truncated Nystrom basis)
------------------------------------------------------------------------------
The field is represented through its values ``f_U`` at M inducing points ``U`` (default: the
grid). ``Kuu = K(U, U)`` is numerically singular for the paper's set-up (grid step 0.05 with
``w = 0.02``: eigenvalues from 7e-14 to 23.4, condition number 3e14), so instead of a jittered
Cholesky it is eigendecomposed once, ``Kuu = Q diag(e) Q^T``, and only the r eigenpairs with
``e > rank_tolerance * max(e)`` are kept (r = 411 of 441 at the default 1e-10). With the
whitened features ``phi(x) = diag(e_r)^{-1/2} Q_r^T k_Ux`` (r,), the model is
``f(x) = phi(x)^T z``, ``z ~ N(0, I_r)``: DTC with ``Kuu^{-1}`` replaced by its truncated
pseudo-inverse, ``phi(a)^T phi(b) = k_aU Kuu^+ k_Ub`` (the Nystrom approximation of ``K``).

The posterior of ``z`` after measurements ``y = phi(x)^T z + nu`` is Gaussian, ``N(m, S)``;
a batch of b measurements is absorbed by one Kalman step, O(b r (r + M + G)) operations,
independent of the number of measurements already held. When ``U`` is a full tensor grid
(the paper's square grid) the kernel factorises and the features and the grid's share of an
update cost O(b M^1.5) instead of O(b r M) (:class:`~ecfleet.estimation.nystrom.TensorBasis`),
leaving O(b r^2) for the covariance; any other ``U`` uses a dense eigenbasis. Predictions are

* ``mean(x) = phi(x)^T m``
* ``var(x) = lam - phi(x)^T phi(x) + phi(x)^T S phi(x)`` (the DTC variance: the Nystrom
  residual ``lam - phi^T phi`` is never explained by the data).

Measured error against the exact posterior (:class:`~ecfleet.estimation.exact.ExactGP`) on the
grid, paper scenario: unit square, ``lam = 1``, ``w = 0.02``, U = grid = 21 x 21 nodes of step
0.05, the paper's four-bump field (peak 20), 8 agents each measuring once per iteration along a
reflected random walk (step lengths ~ N(0.1, 0.05)), 50 iterations (400 measurements), worst
value over every iteration of 100 seeds, default ``rank_tolerance``:

================  ================  ==============
noise variance    max |mean diff|   max |var diff|
================  ================  ==============
1e-1              8.6e-5            1.7e-5
1e-2              3.3e-4            4.4e-5
1e-3              1.5e-3            2.6e-4
1e-4              8.1e-3            1.3e-3
================  ================  ==============

The error is the DTC/Nystrom error of a step-0.05 inducing set (it does not shrink below
``rank_tolerance = 1e-10``; at 1e-6, r = 288, it is about 3x larger). The documented bounds,
checked by the test suite, are :data:`ERROR_BOUNDS`: for noise variance >= 1e-2,
``max |mean diff| <= 1e-3`` and ``max |var diff| <= 2e-4 lam``; for noise variance >= 1e-3,
5e-3 and 1e-3 lam. The error grows as the noise variance shrinks or the inducing spacing
coarsens relative to the length scale ``sqrt(w / 2)``. Outside the convex hull of ``U`` the
features decay to 0 and the estimate reverts to the prior; choose ``U`` to cover the domain
(the grid does).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ecfleet.checks import check_points, check_positive, check_values
from ecfleet.errors import ParameterError
from ecfleet.estimation.base import (
    EstimationError,
    GridPosterior,
    check_setup,
    clip_variance,
    read_only,
)
from ecfleet.estimation.kernels import SquaredExponential
from ecfleet.estimation.nystrom import DenseBasis, TensorBasis

OWNER = "BoundedGP"

# Largest batch absorbed in one Kalman step; bigger batches are split.
_CHUNK = 256

# Queued downdate columns before they are folded into the stored covariance.
_FOLD = 64

# Documented bounds of the DTC error on the paper scenario (see the module docstring):
# (smallest noise variance, max |mean - exact|, max |variance - exact| / lam).
ERROR_BOUNDS = ((1e-2, 1e-3, 2e-4), (1e-3, 5e-3, 1e-3))


class BoundedGP(GridPosterior):
    """Approximate GP posterior with per-update cost independent of the data held.

    Parameters
    ----------
    kernel : SquaredExponential
        Prior covariance ``K``; ``lam = kernel.variance``.
    noise_variance : float
        ``sigma^2`` > 0, in field units squared.
    grid : array of shape (G, 2)
        Evaluation points of ``mean_`` and ``variance_``.
    inducing : array of shape (M, 2), optional
        Inducing points ``U``; default the grid. They should cover the domain at a spacing
        no coarser than about the kernel length scale ``sqrt(w / 2)``.
    rank_tolerance : float, default 1e-10
        Eigenvalues of ``Kuu`` below ``rank_tolerance * max(eig)`` are dropped.

    Attributes
    ----------
    rank_ : int
        r, the number of retained eigen-directions of ``Kuu``.
    """

    def __init__(
        self,
        kernel: SquaredExponential,
        noise_variance: float,
        grid: NDArray[np.float64],
        inducing: NDArray[np.float64] | None = None,
        *,
        rank_tolerance: float = 1e-10,
    ) -> None:
        self._kernel, self._s2, self._grid = check_setup(kernel, noise_variance, grid, OWNER)
        u = self._grid if inducing is None else check_points(inducing, "inducing", OWNER)
        tol = check_positive(rank_tolerance, "rank_tolerance", OWNER)
        if tol >= 1.0:
            raise ParameterError("rank_tolerance", OWNER, "a float in (0, 1)", rank_tolerance)
        self._u = u.copy()
        self._basis = TensorBasis.detect(kernel, u, tol) or DenseBasis(kernel, u, tol)
        self._grid_map = self._basis.grid_map(self._grid)  # c -> phi(grid) c
        r = self._basis.rank
        self._m = np.zeros(r)
        # S = _S - _C[:_q]^T _C[:_q]: rank-b downdates are queued as rows of _C and folded into
        # _S in one rank-_FOLD product, so an update reads S once instead of rewriting it.
        self._S = np.eye(r)
        self._C = np.zeros((_FOLD, r))
        self._q = 0
        self._n = 0
        self._mean = np.zeros(self._grid.shape[0])
        self._var = np.full(self._grid.shape[0], kernel.variance)
        self._watch_map = self._basis.grid_map(np.zeros((0, 2)))
        self._watch_var = np.zeros(0)

    def watch(self, points: NDArray[np.float64]) -> None:
        """Keep the DTC variance at ``points`` (P, 2) current, as for the grid (P more rows of the map)."""
        p = check_points(points, "points", "BoundedGP.watch", allow_empty=True)
        self._watch_map = self._basis.grid_map(p)
        self._watch_var = self.predict(p)[1].copy()

    # -- read-only state ------------------------------------------------------------------

    @property
    def inducing(self) -> NDArray[np.float64]:
        """Inducing points ``U``, shape (M, 2), read-only."""
        return read_only(self._u)

    @property
    def rank_(self) -> int:
        """r, the number of retained eigen-directions of ``Kuu``."""
        return self._basis.rank

    # -- updates -------------------------------------------------------------------------

    def update(self, points: NDArray[np.float64], values: NDArray[np.float64]) -> None:
        """Absorb measurements ``values`` (b,) taken at ``points`` (b, 2); b == 0 is a no-op.

        One Kalman step on ``z``: ``P = H S``, innovation covariance ``H S H^T + s2 I``,
        ``S <- S - P^T (H S H^T + s2 I)^{-1} P``, with ``H`` (b, r) the features of ``points``
        (batches above 256 points are absorbed in consecutive steps of 256, which is the same
        posterior).

        Raises
        ------
        EstimationError
            If an innovation covariance is not numerically positive definite (the steps
            before the failing one stay absorbed).
        """
        x = check_points(points, "points", "BoundedGP.update", allow_empty=True)
        y = check_values(values, x.shape[0], "values", "BoundedGP.update")
        # Sequential Kalman steps on chunks give the same posterior as one step on the whole
        # batch, and keep the innovation covariance (chunk x chunk) small.
        for i in range(0, x.shape[0], _CHUNK):
            self._kalman_step(x[i : i + _CHUNK], y[i : i + _CHUNK])
        if x.shape[0]:
            clip_variance(self._var, self._kernel.variance, OWNER)
            clip_variance(self._watch_var, self._kernel.variance, OWNER)

    def _kalman_step(self, x: NDArray[np.float64], y: NDArray[np.float64]) -> None:
        """One Kalman update of ``(m, S)`` and of the grid state with b <= _CHUNK measurements."""
        b = x.shape[0]
        h = self._basis.features(x)  # (b, r)
        p = self._times_cov(h)  # H S, (b, r)
        innov_cov = p @ h.T
        innov_cov.flat[:: b + 1] += self._s2
        try:
            chol = np.linalg.cholesky(innov_cov)
        except np.linalg.LinAlgError:
            raise EstimationError(
                "noise_variance",
                OWNER,
                "large enough to keep the innovation covariance positive definite",
                self._s2,
            ) from None
        # C = P^T L^{-T} (r, b) and e = L^{-1} (y - H m), so S -= C C^T and m += C e.
        chol_inv = np.linalg.inv(chol)  # b x b, well conditioned (eigenvalues >= s2)
        c = p.T @ chol_inv.T
        e = chol_inv @ (y - h @ self._m)
        self._m += c @ e
        self._downdate(c)
        d = self._grid_map(c)  # (G, b): the grid's share of the update
        self._mean += d @ e
        self._var -= np.einsum("ij,ij->i", d, d)
        dw = self._watch_map(c)
        self._watch_var -= np.einsum("ij,ij->i", dw, dw)
        self._n += b

    def _times_cov(self, a: NDArray[np.float64]) -> NDArray[np.float64]:
        """``a S`` for ``a`` of shape (k, r), with the queued downdates applied."""
        out = a @ self._S
        if self._q:
            queued = self._C[: self._q]  # (q, r), rows are columns of C
            out -= (a @ queued.T) @ queued
        return out

    def _downdate(self, c: NDArray[np.float64]) -> None:
        """Queue ``S -= c c^T`` for ``c`` of shape (r, b); fold the queue into S when full."""
        b = c.shape[1]
        if self._q + b > _FOLD:
            queued = self._C[: self._q]
            self._S -= queued.T @ queued
            self._q = 0
        if b > _FOLD:
            self._S -= c @ c.T
            return
        self._C[self._q : self._q + b] = c.T
        self._q += b

    # -- queries -------------------------------------------------------------------------

    def predict(
        self, points: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Posterior (DTC) mean and variance at arbitrary points.

        Parameters
        ----------
        points : array of shape (p, 2)

        Returns
        -------
        mean : array of shape (p,)
        variance : array of shape (p,)
        """
        x = check_points(points, "points", "BoundedGP.predict", allow_empty=True)
        phi = self._basis.features(x)  # (p, r)
        lam = self._kernel.variance
        var = lam - np.einsum("ij,ij->i", phi - self._times_cov(phi), phi)
        return phi @ self._m, clip_variance(var, lam, OWNER)

    def predict_mean(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Posterior (DTC) mean ``phi(x)^T m`` at arbitrary points, without the variance.

        O(p M) (the basis combines ``m`` first: no (p, r) features and no ``S``), where
        :meth:`predict` costs O(p r (r + M)).

        Parameters
        ----------
        points : array of shape (p, 2)

        Returns
        -------
        mean : array of shape (p,)
        """
        x = check_points(points, "points", "BoundedGP.predict_mean", allow_empty=True)
        return self._basis.combine(x, self._m)

    def variance_gradient(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Gradient of the DTC variance, ``-2 (dphi/dx)^T (I - S) phi(x)``.

        Parameters
        ----------
        points : array of shape (p, 2)

        Returns
        -------
        gradient : array of shape (p, 2)
            Field units squared per length unit.
        """
        x = check_points(points, "points", "BoundedGP.variance_gradient", allow_empty=True)
        phi = self._basis.features(x)  # (p, r)
        dphi = self._basis.feature_gradient(x)  # (p, r, 2)
        return -2.0 * np.einsum("prd,pr->pd", dphi, phi - self._times_cov(phi))
