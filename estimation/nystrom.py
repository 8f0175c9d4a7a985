"""Whitened Nystrom feature maps phi(x) = diag(e_r)^{-1/2} Q_r^T k_Ux of truncated eigenbases of Kuu."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ecfleet.estimation.kernels import SquaredExponential


class DenseBasis:
    """Features from a dense eigendecomposition ``Kuu = Q diag(e) Q^T`` (any inducing set).

    Parameters
    ----------
    kernel : SquaredExponential
    inducing : array of shape (M, 2)
    tolerance : float
        Eigenpairs with ``e <= tolerance * max(e)`` are dropped.
    """

    def __init__(
        self, kernel: SquaredExponential, inducing: NDArray[np.float64], tolerance: float
    ) -> None:
        self.kernel, self.inducing = kernel, inducing
        eig, vec = np.linalg.eigh(kernel.matrix(inducing, inducing))
        keep = eig > tolerance * eig[-1]
        self._W = vec[:, keep] / np.sqrt(eig[keep])  # (M, r): phi(x) = W^T k_Ux
        self.rank = int(self._W.shape[1])

    def features(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """``phi(x)`` for ``x`` (p, 2), shape (p, r)."""
        return self.kernel.matrix(x, self.inducing) @ self._W

    def feature_gradient(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """``d phi / dx`` for ``x`` (p, 2), shape (p, r, 2)."""
        return np.einsum("pmd,mr->prd", self.kernel.matrix_gradient(x, self.inducing), self._W)

    def combine(self, x: NDArray[np.float64], z: NDArray[np.float64]) -> NDArray[np.float64]:
        """``phi(x) @ z`` for ``x`` (p, 2), ``z`` (r,): ``k_xU^T (W z)``, O(p M), shape (p,)."""
        return self.kernel.weighted_sum(x, self.inducing, self._W @ z)

    def grid_map(self, grid: NDArray[np.float64]) -> GridMap:
        """The map ``c -> phi(grid) c`` used for the grid's share of each update."""
        return GridMap(self.features(grid))


class TensorBasis:
    """Features for an inducing set that is a full tensor grid ``{n_a} x {e_b}``.

    The kernel factorises, ``K(x, u) = lam k1(x_n, u_n) k1(x_e, u_e)`` with
    ``k1(s, t) = exp(-(s - t)^2 / w)``, so ``Kuu = lam K_n (x) K_e`` and its eigenpairs are
    products of the two 1-D eigendecompositions ``K_n = Q_n diag(e_n) Q_n^T`` (likewise e).
    With ``f_n(s) = k1(s, n) Q_n diag(e_n)^{-1/2}``, ``phi_ij(x) = sqrt(lam) f_n,i(x_n) f_e,j(x_e)``
    for the kept pairs (``lam e_n,i e_e,j > tolerance * max``): features cost O(p sqrt(M)) per
    point instead of O(p M r), with the same truncated Nystrom model as :class:`DenseBasis`.
    """

    def __init__(
        self,
        kernel: SquaredExponential,
        north: NDArray[np.float64],
        east: NDArray[np.float64],
        tolerance: float,
    ) -> None:
        self.kernel, self.north, self.east = kernel, north, east
        self._a_n, e_n = self._axis(north)
        self._a_e, e_e = self._axis(east)
        pair = np.outer(e_n, e_e)
        positive = (e_n[:, None] > 0) & (e_e[None, :] > 0)
        self._keep = np.flatnonzero(positive & (pair > tolerance * pair.max()))
        self.rank = int(self._keep.size)

    @classmethod
    def detect(
        cls, kernel: SquaredExponential, inducing: NDArray[np.float64], tolerance: float
    ) -> TensorBasis | None:
        """A TensorBasis if ``inducing`` (M, 2) is a full tensor grid (any row order), else None."""
        north, east = np.unique(inducing[:, 0]), np.unique(inducing[:, 1])
        if north.size * east.size != inducing.shape[0] or min(north.size, east.size) < 2:
            return None
        basis = cls(kernel, north, east, tolerance)
        nodes = basis.node_index(inducing)
        if nodes is None or np.unique(nodes).size != inducing.shape[0]:
            return None
        return basis

    def _axis(self, s: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``Q diag(e)^{-1/2}`` (zeroed where e <= 0) and ``e`` of the 1-D kernel matrix on ``s``."""
        k1 = np.exp(-(np.subtract.outer(s, s) ** 2) / self.kernel.width)
        eig, vec = np.linalg.eigh(k1)
        scale = np.zeros_like(eig)
        positive = eig > 0
        scale[positive] = 1.0 / np.sqrt(eig[positive])
        return vec * scale, eig

    def _factors(
        self, s: NDArray[np.float64], axis: NDArray[np.float64], a: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``f(s)`` (p, n) and ``f'(s)`` (p, n) of one axis."""
        diff = np.subtract.outer(s, axis)
        k1 = np.exp(-(diff**2) / self.kernel.width)
        return k1 @ a, (k1 * diff * (-2.0 / self.kernel.width)) @ a

    def _outer(self, f_n: NDArray[np.float64], f_e: NDArray[np.float64]) -> NDArray[np.float64]:
        pairs = f_n.shape[1] * f_e.shape[1]
        out = (f_n[:, :, None] * f_e[:, None, :]).reshape(f_n.shape[0], pairs)[:, self._keep]
        return out * np.sqrt(self.kernel.variance)

    def features(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """``phi(x)`` for ``x`` (p, 2), shape (p, r)."""
        k_n = np.exp(-(np.subtract.outer(x[:, 0], self.north) ** 2) / self.kernel.width)
        k_e = np.exp(-(np.subtract.outer(x[:, 1], self.east) ** 2) / self.kernel.width)
        return self._outer(k_n @ self._a_n, k_e @ self._a_e)

    def feature_gradient(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """``d phi / dx`` for ``x`` (p, 2), shape (p, r, 2)."""
        f_n, d_n = self._factors(x[:, 0], self.north, self._a_n)
        f_e, d_e = self._factors(x[:, 1], self.east, self._a_e)
        return np.stack([self._outer(d_n, f_e), self._outer(f_n, d_e)], axis=-1)

    def combine(self, x: NDArray[np.float64], z: NDArray[np.float64]) -> NDArray[np.float64]:
        """``phi(x) @ z`` for ``x`` (p, 2), ``z`` (r,), shape (p,), without the (p, r) features.

        ``phi(x) @ z = sqrt(lam) k1(x_n, north) B k1(x_e, east)^T`` with
        ``B = A_n Z A_e^T`` (``Z``: ``z`` on the kept pairs), O(p sqrt(M)) exponentials and
        O(p M) products.
        """
        full = np.zeros(self.north.size * self.east.size)
        full[self._keep] = z
        b = self._a_n @ full.reshape(self.north.size, self.east.size) @ self._a_e.T
        k_n = np.exp(-(np.subtract.outer(x[:, 0], self.north) ** 2) / self.kernel.width)
        k_e = np.exp(-(np.subtract.outer(x[:, 1], self.east) ** 2) / self.kernel.width)
        return np.asarray(
            np.sqrt(self.kernel.variance) * np.einsum("pa,pa->p", k_n @ b, k_e), dtype=np.float64
        )

    def node_index(self, points: NDArray[np.float64]) -> NDArray[np.intp] | None:
        """Flat node index ``a * n_e + b`` of each point, or None if a point is not a node."""
        a = np.searchsorted(self.north, points[:, 0]).clip(0, self.north.size - 1)
        b = np.searchsorted(self.east, points[:, 1]).clip(0, self.east.size - 1)
        if np.any(self.north[a] != points[:, 0]) or np.any(self.east[b] != points[:, 1]):
            return None
        return a * self.east.size + b

    def grid_map(self, grid: NDArray[np.float64]) -> GridMap | TensorGridMap:
        """The map ``c -> phi(grid) c``: factorised when every grid point is a node."""
        nodes = self.node_index(grid)
        if nodes is None:
            return GridMap(self.features(grid))
        k_n = np.exp(-(np.subtract.outer(self.north, self.north) ** 2) / self.kernel.width)
        k_e = np.exp(-(np.subtract.outer(self.east, self.east) ** 2) / self.kernel.width)
        return TensorGridMap(
            np.sqrt(self.kernel.variance) * (k_n @ self._a_n), k_e @ self._a_e, self._keep, nodes
        )


class GridMap:
    """``c -> Phi c`` with the grid features ``Phi`` (G, r) stored densely."""

    def __init__(self, phi: NDArray[np.float64]) -> None:
        self.phi = phi

    def __call__(self, c: NDArray[np.float64]) -> NDArray[np.float64]:
        """``Phi c`` for ``c`` (r, b), shape (G, b)."""
        return self.phi @ c


class TensorGridMap:
    """``c -> Phi c`` for grid points that are tensor nodes: two small products, O(b M^1.5)."""

    def __init__(
        self,
        f_n: NDArray[np.float64],
        f_e: NDArray[np.float64],
        keep: NDArray[np.intp],
        nodes: NDArray[np.intp],
    ) -> None:
        self._f_n, self._f_e, self._keep, self._nodes = f_n, f_e, keep, nodes

    def __call__(self, c: NDArray[np.float64]) -> NDArray[np.float64]:
        """``Phi c`` for ``c`` (r, b), shape (G, b)."""
        n_n, n_e, b = self._f_n.shape[1], self._f_e.shape[1], c.shape[1]
        full = np.zeros((n_n * n_e, b))
        full[self._keep] = c
        # d[a, b'] = sum_ij F_n[a, i] F_e[b', j] C[i, j]
        tmp = (self._f_n @ full.reshape(n_n, n_e * b)).reshape(-1, n_e, b)
        d = np.matmul(self._f_e, tmp)  # (n_n, n_e', b)
        return d.reshape(-1, b)[self._nodes]
