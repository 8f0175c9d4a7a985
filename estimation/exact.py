"""Exact Gaussian-process posterior kept incrementally by block Cholesky updates (no re-solve)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ecfleet.checks import check_int, check_points, check_values
from ecfleet.estimation.base import (
    EstimationError,
    GridPosterior,
    check_setup,
    clip_variance,
)
from ecfleet.estimation.kernels import SquaredExponential

# Row-panel height of the blocked triangular solves on the (strided) stored factor. The solves
# use numpy's BLAS only: interleaving numpy and scipy BLAS calls makes their two thread pools
# contend for the cores (measured 10-25x slower on 2 cores).
_BLOCK = 256

# Largest block appended to the factor at once; bigger batches are appended in such blocks.
_BULK = 1024


class ExactGP(GridPosterior):
    """The paper's posterior (eqs. Esmu, Varmu), exact, updated one batch at a time.

    State after n measurements ``X`` (n, 2), ``y`` (n,):

    * ``L``, the lower Cholesky factor of ``Kbar + s2 I`` (n, n);
    * ``V = L^{-1} K(X, grid)`` (n, G) and ``w = L^{-1} y`` (n,);

    so that on the grid ``mean = V^T w`` and ``variance = lam - colsum(V**2)``. A batch of b
    new points appends b rows to ``L``, ``V`` and ``w`` (block Cholesky: solve for the new
    off-diagonal block, factor the Schur complement), costing O(n^2 b + n b G); ``mean_`` and
    ``variance_`` change only by the new rows' contribution. Storage grows geometrically, so
    appends are amortised O(1) copies per stored entry. Memory is O(n^2 + n G) doubles.

    Parameters
    ----------
    kernel : SquaredExponential
        Prior covariance ``K``; ``lam = kernel.variance``.
    noise_variance : float
        ``sigma^2`` > 0, in field units squared.
    grid : array of shape (G, 2)
        Evaluation points of ``mean_`` and ``variance_``.
    capacity : int, optional
        Number of measurements to preallocate for (storage still grows past it).
    """

    def __init__(
        self,
        kernel: SquaredExponential,
        noise_variance: float,
        grid: NDArray[np.float64],
        *,
        capacity: int | None = None,
    ) -> None:
        self._kernel, self._s2, self._grid = check_setup(kernel, noise_variance, grid, "ExactGP")
        cap = 0 if capacity is None else check_int(capacity, "capacity", "ExactGP", minimum=1)
        n_grid = self._grid.shape[0]
        self._n = 0
        self._L = np.zeros((cap, cap))
        self._V = np.zeros((cap, n_grid))
        self._w = np.zeros(cap)
        self._X = np.zeros((cap, 2))
        self._inverses: list[NDArray[np.float64]] = []  # of completed diagonal blocks of L
        self._mean = np.zeros(n_grid)
        self._var = np.full(n_grid, self._kernel.variance)
        self._watch = np.zeros((0, 2))
        self._Vw = np.zeros((cap, 0))  # L^{-1} K(X, watched), like V for the grid
        self._watch_var = np.zeros(0)
        self._alpha: NDArray[np.float64] | None = None  # (Kbar + s2 I)^{-1} y, when asked for

    def watch(self, points: NDArray[np.float64]) -> None:
        """Keep the variance at ``points`` (P, 2) current: P more columns of ``V``, O(n^2 P) once."""
        p = check_points(points, "points", "ExactGP.watch", allow_empty=True)
        self._watch = p.copy()
        self._Vw = np.zeros((self._L.shape[0], p.shape[0]))
        self._watch_var = np.full(p.shape[0], self._kernel.variance)
        if self._n and p.shape[0]:
            n = self._n
            self._Vw[:n] = _forward(self._L, n, self._kernel.matrix(self._X[:n], p), self._inverses)
            self._watch_var -= np.einsum("ij,ij->j", self._Vw[:n], self._Vw[:n])
            clip_variance(self._watch_var, self._kernel.variance, "ExactGP")

    # -- updates -------------------------------------------------------------------------

    def update(self, points: NDArray[np.float64], values: NDArray[np.float64]) -> None:
        """Absorb measurements ``values`` (b,) taken at ``points`` (b, 2); b == 0 is a no-op.

        Batches above 1024 points are appended in consecutive blocks of 1024 (the same
        factor, without a b x b dense temporary).

        Raises
        ------
        EstimationError
            If the Schur complement of a new block is not numerically positive definite
            (the blocks before the failing one stay absorbed).
        """
        x = check_points(points, "points", "ExactGP.update", allow_empty=True)
        y = check_values(values, x.shape[0], "values", "ExactGP.update")
        if x.shape[0] == 0:
            return
        self._reserve(self._n + x.shape[0])
        for i in range(0, x.shape[0], _BULK):
            self._append(x[i : i + _BULK], y[i : i + _BULK])
        clip_variance(self._var, self._kernel.variance, "ExactGP")
        clip_variance(self._watch_var, self._kernel.variance, "ExactGP")

    def _append(self, x: NDArray[np.float64], y: NDArray[np.float64]) -> None:
        """Append b <= _BULK rows to L, V and w (block Cholesky update)."""
        b, n, g = x.shape[0], self._n, self._grid.shape[0]
        k = self._kernel.matrix
        schur = k(x, x)
        schur.flat[:: b + 1] += self._s2  # new diagonal block of Kbar + s2 I
        k_new_grid = np.column_stack([k(x, self._grid), k(x, self._watch)])
        if n:
            # Off-diagonal block: L21 = K(x, X) L11^{-T}; Schur complement S = K22 + s2 I - L21 L21^T.
            l21 = _forward(self._L, n, k(self._X[:n], x), self._inverses).T
            schur -= l21 @ l21.T
            k_new_grid[:, :g] -= l21 @ self._V[:n]
            k_new_grid[:, g:] -= l21 @ self._Vw[:n]
            y = y - l21 @ self._w[:n]
        try:
            l22 = np.asarray(np.linalg.cholesky(schur), dtype=np.float64)
        except np.linalg.LinAlgError:
            raise EstimationError(
                "noise_variance",
                "ExactGP",
                f"large enough to keep Kbar + sigma^2 I positive definite (failed at n = {n + b})",
                self._s2,
            ) from None
        sol = _forward(l22, b, np.column_stack([k_new_grid, y]), [])  # O(b^2 G), triangular
        v_new, vw_new, w_new = sol[:, :g], sol[:, g:-1], sol[:, -1]
        if n:
            self._L[n : n + b, :n] = l21
        self._L[n : n + b, n : n + b] = l22
        self._V[n : n + b] = v_new
        self._Vw[n : n + b] = vw_new
        self._w[n : n + b] = w_new
        self._X[n : n + b] = x
        self._n = n + b
        self._alpha = None
        # mean = V^T w and var = lam - colsum(V^2): only the new rows change them.
        self._mean += v_new.T @ w_new
        self._var -= np.einsum("ij,ij->j", v_new, v_new)
        self._watch_var -= np.einsum("ij,ij->j", vw_new, vw_new)

    def _reserve(self, needed: int) -> None:
        """Make room for ``needed`` measurements, at least doubling the capacity."""
        cap, n = self._L.shape[0], self._n
        if needed <= cap:
            return
        new = max(2 * cap, needed, 16)
        L = np.zeros((new, new))
        L[:n, :n] = self._L[:n, :n]
        V = np.zeros((new, self._grid.shape[0]))
        V[:n] = self._V[:n]
        w = np.zeros(new)
        w[:n] = self._w[:n]
        Vw = np.zeros((new, self._watch.shape[0]))
        Vw[:n] = self._Vw[:n]
        X = np.zeros((new, 2))
        X[:n] = self._X[:n]
        self._L, self._V, self._Vw, self._w, self._X = L, V, Vw, w, X

    # -- queries -------------------------------------------------------------------------

    def covariance_quadratic(self, weights: NDArray[np.float64]) -> NDArray[np.float64]:
        """``diag(W^T C W)`` for the posterior covariance C on the grid, W of shape (G, m).

        The posterior variance of m linear functionals of the field on the grid (eq. Varmu in
        matrix form: ``C = K(grid, grid) - V^T V`` with ``V = L^{-1} K(X, grid)``), at
        O(G^2 m + n G m) cost without forming C.

        Returns
        -------
        array of shape (m,)
        """
        w = np.asarray(weights, dtype=np.float64)
        prior = np.einsum("gm,gm->m", w, self._kernel.matrix(self._grid, self._grid) @ w)
        n = self._n
        if n == 0:
            return prior
        vw = self._V[:n] @ w
        return np.asarray(prior - np.einsum("nm,nm->m", vw, vw), dtype=np.float64)

    def predict(
        self, points: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Posterior mean and variance at arbitrary points.

        Parameters
        ----------
        points : array of shape (p, 2)

        Returns
        -------
        mean : array of shape (p,)
        variance : array of shape (p,)
        """
        p = check_points(points, "points", "ExactGP.predict", allow_empty=True)
        lam = self._kernel.variance
        if self._n == 0:
            return np.zeros(p.shape[0]), np.full(p.shape[0], lam)
        a = _forward(
            self._L, self._n, self._kernel.matrix(self._X[: self._n], p), self._inverses
        )  # L^{-1} k_x
        mean = a.T @ self._w[: self._n]
        var = lam - np.einsum("ij,ij->j", a, a)
        return mean, clip_variance(var, lam, "ExactGP")

    def predict_mean(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Posterior mean at arbitrary points, ``k_x^T alpha`` (eq. Esmu), without the variance.

        ``alpha = (Kbar + s2 I)^{-1} y = L^{-T} w`` is computed once per update (O(n^2)), so
        a query costs O(n p), or O(n sqrt(p)) exponentials on the points of a grid
        (:meth:`~ecfleet.estimation.kernels.SquaredExponential.weighted_sum`), where
        :meth:`predict` costs O(n^2 p).

        Parameters
        ----------
        points : array of shape (p, 2)

        Returns
        -------
        mean : array of shape (p,)
        """
        p = check_points(points, "points", "ExactGP.predict_mean", allow_empty=True)
        n = self._n
        if n == 0:
            return np.zeros(p.shape[0])
        if self._alpha is None:
            self._alpha = _backward(self._L, n, self._w[:n, None], self._inverses)[:, 0]
        return self._kernel.weighted_sum(p, self._X[:n], self._alpha)

    def variance_gradient(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Gradient of the posterior variance, ``-2 (dk_x/dx)^T (Kbar + s2 I)^{-1} k_x``.

        Parameters
        ----------
        points : array of shape (p, 2)

        Returns
        -------
        gradient : array of shape (p, 2)
            Field units squared per length unit.
        """
        p = check_points(points, "points", "ExactGP.variance_gradient", allow_empty=True)
        n = self._n
        if n == 0:
            return np.zeros((p.shape[0], 2))
        xs = self._X[:n]
        a = _forward(self._L, n, self._kernel.matrix(xs, p), self._inverses)
        alpha = _backward(self._L, n, a, self._inverses)  # (Kbar + s2 I)^{-1} k_x, shape (n, p)
        dk = self._kernel.matrix_gradient(p, xs)  # (p, n, 2)
        return -2.0 * np.einsum("pnd,np->pd", dk, alpha)


def _forward(
    L: NDArray[np.float64], n: int, rhs: NDArray[np.float64], inverses: list[NDArray[np.float64]]
) -> NDArray[np.float64]:
    """Solve ``L[:n, :n] x = rhs`` (rhs of shape (n, k)) by blocked forward substitution.

    Works on the strided stored factor without copying it; the inverses of completed diagonal
    blocks are cached in ``inverses`` (they never change once complete, since L only grows).
    """
    x = np.array(rhs, dtype=np.float64)
    for j, i0 in enumerate(range(0, n, _BLOCK)):
        i1 = min(i0 + _BLOCK, n)
        if i0:
            x[i0:i1] -= L[i0:i1, :i0] @ x[:i0]
        x[i0:i1] = _diag_solve(L, i0, i1, j, inverses, x[i0:i1], transpose=False)
    return x


def _backward(
    L: NDArray[np.float64], n: int, rhs: NDArray[np.float64], inverses: list[NDArray[np.float64]]
) -> NDArray[np.float64]:
    """Solve ``L[:n, :n]^T x = rhs`` (rhs of shape (n, k)) by blocked back substitution."""
    x = np.array(rhs, dtype=np.float64)
    starts = list(range(0, n, _BLOCK))
    for j in reversed(range(len(starts))):
        i0 = starts[j]
        i1 = min(i0 + _BLOCK, n)
        if i1 < n:
            x[i0:i1] -= L[i1:n, i0:i1].T @ x[i1:n]
        x[i0:i1] = _diag_solve(L, i0, i1, j, inverses, x[i0:i1], transpose=True)
    return x


def _diag_solve(
    L: NDArray[np.float64],
    i0: int,
    i1: int,
    j: int,
    inverses: list[NDArray[np.float64]],
    rhs: NDArray[np.float64],
    transpose: bool,
) -> NDArray[np.float64]:
    """Apply the inverse (or inverse transpose) of the diagonal block ``L[i0:i1, i0:i1]``."""
    if i1 - i0 < _BLOCK:  # the last, still-growing block: solve directly
        block = np.tril(L[i0:i1, i0:i1])
        return np.asarray(np.linalg.solve(block.T if transpose else block, rhs), dtype=np.float64)
    while len(inverses) <= j:
        k0 = len(inverses) * _BLOCK
        block = np.tril(L[k0 : k0 + _BLOCK, k0 : k0 + _BLOCK])
        inverses.append(np.asarray(np.linalg.inv(block), dtype=np.float64))
    inv = inverses[j]
    return (inv.T if transpose else inv) @ rhs
