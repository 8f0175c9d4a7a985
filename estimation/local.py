"""Local-covariance Gaussian-process posterior: a Kalman update of a band of the lattice covariance.

Approximation (lattice model with a banded covariance)
------------------------------------------------------
The field is represented by its values on a square node lattice of spacing ``d`` (default
half the kernel length scale, ``d = sqrt(w / 8)``: 5 m for ``w = 200 m^2``, the grid itself
when its step is 5 m) covering the grid's bounding box with a margin. A point ``x`` is the
kriging of the 6 x 6 nodes around it, ``f(x) = h(x)^T f_N + e(x)`` with a residual of
variance ``r(x) <= 8e-6 lam`` (0 on a node; :class:`~ecfleet.estimation.lattice.NodeLattice`).
The posterior covariance of the node values is kept only between nodes at most ``radius``
nodes apart along each axis (default 9, 45 m at ``d = 5 m``):
``S[i, j, a, b] = Cov(f_ij, f_(i+a-R)(j+b-R))``, ``(2R + 1)^2`` doubles per node. A reading
is one scalar Kalman step: ``u = S h + c`` on the (6 + 2R)^2 nodes around it (``c``, the
residual's prior covariance with the nodes, ``K(k, x) - h^T K(N, k)``), innovation variance
``s = h^T S_NN h + r + sigma^2``, ``m += u (y - h^T m_N) / s``, and ``S -= u u^T / s`` on the
band of the (2R + 2)^2 nodes around the reading. A reading costs
O((2R + 2)^2 (2R + 1)^2) operations and the state grows with the area, never with the
readings held. The grid's mean and variance are the nodes' (grid points on a node) or their
kriging. Readings and query points more than about ``radius`` nodes beyond the grid's
bounding box are outside the lattice: readings there are counted and dropped, queries get
the prior.

The error is the band's truncation: the posterior covariance reaches further than the prior
(a reading midway between two nodes ``D`` apart correlates them by about
``exp(-D^2 / (2 w))``, 6e-3 at ``D = 45 m``), and the dropped entries perturb every later
update. It grows as ``radius`` or the noise variance shrinks; below a noise variance of about
0.1 ``lam`` the truncated band can lose positive definiteness (an :class:`EstimationError`),
so :class:`~ecfleet.estimation.switching.SwitchingGP` builds this estimator with at least
:data:`MIN_NOISE_RATIO` of the prior variance. The error also grows with the readings per node
cell: with many of them (a learned width far above the grid step makes the cells large) the
band fails at that floor too, and SwitchingGP rebuilds it with more noise (its module
docstring has the measurements).

Measured error against the exact posterior (:class:`~ecfleet.estimation.exact.ExactGP`) on the
grid, mid-size survey: 200 m x 200 m, 5 m cells (1600, on nodes), ``lam = 1``,
``w = 200 m^2``, 32 vehicles each reading once per iteration along a reflected random walk
(step lengths ~ N(15 m, 7.5 m)) over a 20-bump field (amplitudes 2 to 20, width 800 m^2),
30 iterations (960 readings), worst value over every iteration of 40 seeds
(``bench/estimation.py --survey-only --seeds 40``), default ``radius``:

================  =================  ====================
noise variance    max |mean diff|    max |var diff| / lam
================  =================  ====================
2.5e-1            2.4e-1             2.8e-4
1e-1              3.9e-1             1.6e-3
================  =================  ====================

The mean's error is about 1 % of the field's peak and half the sensor's noise standard
deviation; the variance's is far below the Phase I threshold (0.3 lam). The documented bounds,
checked by the test suite, are :data:`ERROR_BOUNDS`: for noise variance >= 0.25 lam,
``max |mean diff| <= 0.5`` and ``max |var diff| <= 1e-3 lam``; for >= 0.1 lam, 1.0 and
3e-3 lam. A wider band (``radius = 12``) cut the mean's error about 4x in a spot check
(uniform readings), for about 3x the cost per reading.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import NDArray

from ecfleet.checks import check_int, check_points, check_positive, check_values
from ecfleet.estimation.base import (
    EstimationError,
    GridPosterior,
    check_setup,
    clip_variance,
)
from ecfleet.estimation.kernels import SquaredExponential
from ecfleet.estimation.lattice import NodeLattice

OWNER = "LocalGP"

# Side of the kriging block of a point, nodes (even: the point is in its central cell).
_Q = 6

# Query points per chunk of block-covariance gathers (q^4 doubles each: 10 MB per chunk).
_CHUNK = 1024

# Documented bounds on the mid-size survey (see the module docstring):
# (smallest noise variance, max |mean - exact|, max |variance - exact| / lam).
ERROR_BOUNDS = ((2.5e-1, 0.5, 1e-3), (1e-1, 1.0, 3e-3))

# Smallest noise_variance / lam for which the band stays positive definite in the measured
# surveys (see the module docstring); SwitchingGP floors its local estimator's noise here (and
# inflates it when dense readings break the band even so).
MIN_NOISE_RATIO = 0.1


def state_bytes(
    kernel_width: float, height: float, width: float, cells: int, radius: int = 9
) -> int:
    """Peak bytes of a :class:`LocalGP` on ``cells`` grid points spanning ``height`` x ``width``.

    ``(2 radius + 1)^2 + 1`` doubles per lattice node (default spacing ``sqrt(w / 8)``, margin
    ``radius + 6`` nodes on every side), 48 per grid point (kriging weights, indices, mean and
    variance) and the block gathers of one evaluation chunk.
    """
    d = math.sqrt(kernel_width / 8.0)
    pad = 2 * (radius + _Q) + 2
    nodes = (math.floor(height / d) + pad) * (math.floor(width / d) + pad)
    return 8 * (nodes * ((2 * radius + 1) ** 2 + 1) + 48 * cells + 4 * _CHUNK * _Q**4)


class LocalGP(GridPosterior):
    """Approximate GP posterior with per-reading cost and memory independent of the data held.

    Parameters
    ----------
    kernel : SquaredExponential
        Prior covariance ``K``; ``lam = kernel.variance``.
    noise_variance : float
        ``sigma^2`` > 0, in field units squared.
    grid : array of shape (G, 2)
        Evaluation points of ``mean_`` and ``variance_``.
    step : float, optional
        Node spacing ``d``, length units; default ``sqrt(w / 8)`` (half the length scale).
    radius : int, default 9
        Covariance band half-width, nodes (>= 5, the kriging block's reach).

    Attributes
    ----------
    lattice : NodeLattice
        The nodes and their kriging.
    """

    def __init__(
        self,
        kernel: SquaredExponential,
        noise_variance: float,
        grid: NDArray[np.float64],
        *,
        step: float | None = None,
        radius: int = 9,
    ) -> None:
        self._kernel, self._s2, self._grid = check_setup(kernel, noise_variance, grid, OWNER)
        d = math.sqrt(kernel.width / 8.0) if step is None else check_positive(step, "step", OWNER)
        self._rho = rho = check_int(radius, "radius", OWNER, minimum=_Q - 1)
        lo, hi = self._grid.min(axis=0), self._grid.max(axis=0)
        pad = rho + _Q
        span = np.floor((hi - lo) / d + 1e-9).astype(int) + 1 + 2 * pad
        shape = (int(span[0]), int(span[1]))
        self.lattice = NodeLattice(kernel, lo - pad * d, d, shape, _Q)
        w1 = 2 * rho + 1
        a = (np.arange(w1) - rho) * d
        band = kernel.variance * np.exp(-(a[:, None] ** 2 + a[None, :] ** 2) / kernel.width)
        self._S = np.empty(shape + (w1, w1))
        self._S[...] = band  # the prior covariance of every node with its band
        self._m = np.zeros(shape)
        # Block-covariance gather: Cov(n, n') of block nodes n, n' sits at S[n, n' - n + R].
        bi = self.lattice.block_index
        diff = bi[None, :, :] - bi[:, None, :] + rho  # (q^2, q^2, 2)
        self._rel = (bi[:, 0] * shape[1] + bi[:, 1])[:, None] * w1 * w1 + diff[..., 0] * w1
        self._rel += diff[..., 1]
        self._rel_mean = bi[:, 0] * shape[1] + bi[:, 1]
        # Window node of each (block node, band offset) pair, for the overlap-add of S h.
        di, dj, oa, ob = np.meshgrid(*(np.arange(n) for n in (_Q, _Q, w1, w1)), indexing="ij")
        self._overlap = ((di + oa) * (_Q + 2 * rho) + dj + ob).ravel()
        # Window nodes along one axis, in steps from the block corner, and their k1 with it.
        self._win = (np.arange(_Q + 2 * rho) - rho).astype(np.float64)
        self._k_win = self.lattice.axis_kernel(self._win)  # (q + 2R, q)
        # Buffers of the band update (see _kalman_step), (2R + 2) nodes across.
        self._padded = np.zeros((4 * rho + 2, 4 * rho + 2))
        # shifted[k, a, b] = u at node k + (a - R, b - R): a view, made once, of the buffer.
        self._shifted = sliding_window_view(self._padded, (w1, w1))
        self._product = np.empty((2 * rho + 2, 2 * rho + 2, w1, w1))
        self._n = 0
        self._grid_q = self._query(self._grid)
        self._mean = np.zeros(self._grid.shape[0])
        self._var = np.full(self._grid.shape[0], kernel.variance)
        self._watch_q = self._query(np.zeros((0, 2)))
        self._watch_var = np.zeros(0)
        self._refresh()

    # -- queries prepared once --------------------------------------------------------------

    def _active(self, corners: NDArray[np.intp]) -> NDArray[np.bool_]:
        """Whether each kriging block (corner (p, 2)) leaves room for the band around it."""
        high = np.array(self.lattice.shape) - _Q - self._rho
        return np.all((corners >= self._rho) & (corners <= high), axis=1)

    def _query(self, points: NDArray[np.float64]) -> _Query:
        """Corners, weights and residuals of ``points``; node points read the state directly."""
        corners = self.lattice.corners(points)
        active = self._active(corners)
        idx = np.flatnonzero(active)
        h, r, _ = self.lattice.weights(points[idx], corners[idx])
        unit = (r == 0.0) & (h.max(axis=1, initial=0.0) == 1.0)
        on = idx[unit]
        nodes = corners[on] + self.lattice.block_index[np.argmax(h[unit], axis=1)]
        flat = nodes[:, 0] * self.lattice.shape[1] + nodes[:, 1]
        off = ~unit
        return _Query(points.shape[0], on, flat, idx[off], corners[idx[off]], h[off], r[off])

    def watch(self, points: NDArray[np.float64]) -> None:
        """Keep the variance at ``points`` (P, 2) current: a kriging of the band at every update."""
        p = check_points(points, "points", "LocalGP.watch", allow_empty=True)
        self._watch_q = self._query(p)
        self._watch_var = np.full(p.shape[0], self._kernel.variance)
        self._refresh()

    def _evaluate(self, q: _Query, mean: NDArray[np.float64], var: NDArray[np.float64]) -> None:
        """Write the posterior mean and variance of the points of ``q`` into ``mean``, ``var``."""
        rho, w1 = self._rho, 2 * self._rho + 1
        mean[q.on] = self._m.reshape(-1)[q.flat]
        var[q.on] = self._S.reshape(-1)[q.flat * w1 * w1 + rho * w1 + rho]
        for i in range(0, q.off.size, _CHUNK):
            sl = slice(i, i + _CHUNK)
            m_n, s_nn = self._block_state(q.corners[sl])
            h = q.h[sl]
            mean[q.off[sl]] = np.einsum("pn,pn->p", h, m_n)
            var[q.off[sl]] = np.einsum("pn,pnk,pk->p", h, s_nn, h) + q.r[sl]

    def _block_state(
        self, corners: NDArray[np.intp]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Node means (p, q^2) and covariances (p, q^2, q^2) of the kriging blocks at ``corners``."""
        w1 = 2 * self._rho + 1
        base = corners[:, 0] * self.lattice.shape[1] + corners[:, 1]
        s_nn = self._S.reshape(-1)[(base * w1 * w1)[:, None, None] + self._rel]
        return self._block_mean(corners), s_nn

    def _block_mean(self, corners: NDArray[np.intp]) -> NDArray[np.float64]:
        """Node means (p, q^2) of the kriging blocks at ``corners`` (p, 2)."""
        base = corners[:, 0] * self.lattice.shape[1] + corners[:, 1]
        return np.asarray(self._m.reshape(-1)[base[:, None] + self._rel_mean], dtype=np.float64)

    def _refresh(self) -> None:
        """Recompute ``mean_``, ``variance_`` and the watched variance from the state."""
        self._evaluate(self._grid_q, self._mean, self._var)
        self._evaluate(self._watch_q, np.zeros(self._watch_var.shape[0]), self._watch_var)
        clip_variance(self._var, self._kernel.variance, OWNER)
        clip_variance(self._watch_var, self._kernel.variance, OWNER)

    # -- updates -------------------------------------------------------------------------

    def update(self, points: NDArray[np.float64], values: NDArray[np.float64]) -> None:
        """Absorb measurements ``values`` (b,) taken at ``points`` (b, 2); b == 0 is a no-op.

        One scalar Kalman step per reading, in order (the same posterior as one batch step
        under the band model). Readings outside the lattice are counted but change nothing.

        Raises
        ------
        EstimationError
            If an innovation variance is not positive (the readings before it stay absorbed).
        """
        x = check_points(points, "points", "LocalGP.update", allow_empty=True)
        y = check_values(values, x.shape[0], "values", "LocalGP.update")
        if x.shape[0] == 0:
            return
        corners = self.lattice.corners(x)
        idx = np.flatnonzero(self._active(corners))
        h, r, h1 = self.lattice.weights(x[idx], corners[idx])
        try:
            for k, i in enumerate(idx):
                self._kalman_step(x[i], corners[i], h[k], h1[k], float(r[k]), float(y[i]))
        finally:
            self._n += x.shape[0]
            self._refresh()

    def _kalman_step(
        self,
        x: NDArray[np.float64],
        corner: NDArray[np.intp],
        h_flat: NDArray[np.float64],
        h1: NDArray[np.float64],
        r: float,
        y: float,
    ) -> None:
        """One reading ``y`` at ``x`` (2,): kriging weights ``h_flat`` (q^2,) = ``h1[0] (x) h1[1]``."""
        rho = self._rho
        ci, cj = int(corner[0]), int(corner[1])
        side = _Q + 2 * rho  # nodes within the band of some block node
        block = self._S[ci : ci + _Q, cj : cj + _Q]  # (q, q, w1, w1)
        # u = Cov(f_k, y) = (S h)_k + Cov(f_k, e) for the window nodes k. The residual's
        # covariance with the nodes is its prior value c = K(k, x) - h^T K(N, k) (zero on the
        # block; the readings inform e only at second order, its variance r <= 8e-6 lam),
        # scaled by sqrt(alpha), alpha = h^T S h / h^T K h the shrinkage of the block's
        # posterior. At the prior alpha = 1 (the first reading is the exact one); as readings
        # pile up at one place alpha -> 0: unscaled, each of them would still take c c^T / s
        # off the band, without bound (thousands of readings of a hovering vehicle drove the
        # variance below zero). Scaled, under S = alpha K the joint covariance of the window
        # and the reading stays valid (u^T S^-1 u <= h^T S h + r < s), so the band cannot lose
        # positive definiteness this way; dropping c is conservative (less information).
        # Both terms of c factorise: lam (k1(x_n) (x) k1(x_e) - (K1 h1_n) (x) (K1 h1_e)).
        h = h_flat.reshape(_Q, _Q)
        # (S h)_k = sum_n h_n S[n, k - n + R]: every (n, offset) pair adds to one window node.
        weighted = block * h[:, :, None, None]
        u = np.bincount(self._overlap, weights=weighted.ravel(), minlength=side * side).reshape(
            side, side
        )
        if r > 0.0:  # off the nodes: the residual's covariance
            lam = self._kernel.variance
            rel = (x - self.lattice.origin) / self.lattice.step - corner  # steps from the corner
            direct = np.exp(
                -((self._win - rel[:, None]) ** 2) * (self.lattice.step**2 / self._kernel.width)
            )
            kriged = h1 @ self._k_win.T  # (2, q + 2R)
            alpha = float(np.sum(h * u[rho : rho + _Q, rho : rho + _Q])) / (lam - r)
            scale = lam * math.sqrt(min(1.0, max(alpha, 0.0)))
            u += scale * (direct[0][:, None] * direct[1] - kriged[0][:, None] * kriged[1])
        s = float(np.sum(h * u[rho : rho + _Q, rho : rho + _Q])) + r + self._s2
        if not s > 0.0:
            raise EstimationError(
                "noise_variance",
                OWNER,
                "large enough to keep the innovation variance positive",
                self._s2,
            )
        innovation = y - float(np.sum(h * self._m[ci : ci + _Q, cj : cj + _Q]))
        i0, j0 = ci - rho, cj - rho
        self._m[i0 : i0 + side, j0 : j0 + side] += u * (innovation / s)
        # The band update S -= u u^T / s on the nodes within R of the reading's cell (beyond,
        # u is below the band's truncation).
        crop = u[_Q // 2 - 1 : _Q // 2 + 1 + 2 * rho, _Q // 2 - 1 : _Q // 2 + 1 + 2 * rho]
        n = crop.shape[0]
        self._padded[rho : rho + n, rho : rho + n] = crop
        self._product[...] = self._shifted
        self._product *= (crop / s)[:, :, None, None]
        k0, l0 = ci + _Q // 2 - 1 - rho, cj + _Q // 2 - 1 - rho
        self._S[k0 : k0 + n, l0 : l0 + n] -= self._product

    # -- queries -------------------------------------------------------------------------

    def predict(
        self, points: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Posterior mean and variance at arbitrary points (the prior outside the lattice).

        Parameters
        ----------
        points : array of shape (p, 2)

        Returns
        -------
        mean : array of shape (p,)
        variance : array of shape (p,)
        """
        x = check_points(points, "points", "LocalGP.predict", allow_empty=True)
        mean, var = np.zeros(x.shape[0]), np.full(x.shape[0], self._kernel.variance)
        self._evaluate(self._query(x), mean, var)
        return mean, clip_variance(var, self._kernel.variance, OWNER)

    def predict_mean(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Posterior mean at arbitrary points, ``h(x)^T m_N``: :meth:`predict` without the variance.

        O(q^2) per point (the kriging of the point's block of node means) instead of the
        O(q^4) block-covariance gather the variance needs; the prior (0) outside the lattice.

        Parameters
        ----------
        points : array of shape (p, 2)

        Returns
        -------
        mean : array of shape (p,)
        """
        x = check_points(points, "points", "LocalGP.predict_mean", allow_empty=True)
        mean = np.zeros(x.shape[0])
        corners = self.lattice.corners(x)
        idx = np.flatnonzero(self._active(corners))
        for i in range(0, idx.size, _CHUNK):
            sel = idx[i : i + _CHUNK]
            h = self.lattice.kriging_weights(x[sel], corners[sel])  # a node's: its unit vector
            mean[sel] = np.einsum("pn,pn->p", h, self._block_mean(corners[sel]))
        return mean

    def variance_gradient(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Gradient of the variance ``h^T S_NN h + r``: ``2 dk^T K_NN^{-1} (S_NN h - k)``.

        Parameters
        ----------
        points : array of shape (p, 2)

        Returns
        -------
        gradient : array of shape (p, 2)
            Field units squared per length unit; 0 outside the lattice.
        """
        x = check_points(points, "points", "LocalGP.variance_gradient", allow_empty=True)
        out = np.zeros((x.shape[0], 2))
        corners = self.lattice.corners(x)
        idx = np.flatnonzero(self._active(corners))
        k_inv = self.lattice.k_inverse()
        for i in range(0, idx.size, _CHUNK):
            sel = idx[i : i + _CHUNK]
            k, h, dk = self.lattice.weight_terms(x[sel], corners[sel])
            s_nn = self._block_state(corners[sel])[1]
            t = (np.einsum("pnk,pk->pn", s_nn, h) - k) @ k_inv
            out[sel] = 2.0 * np.einsum("pnd,pn->pd", dk, t)
        return out


class _Query:
    """Prepared evaluation of P points: node points by flat index, the others by kriging."""

    def __init__(
        self,
        size: int,
        on: NDArray[np.intp],
        flat: NDArray[np.intp],
        off: NDArray[np.intp],
        corners: NDArray[np.intp],
        h: NDArray[np.float64],
        r: NDArray[np.float64],
    ) -> None:
        self.size, self.on, self.flat, self.off = size, on, flat, off
        self.corners, self.h, self.r = corners, h, r
