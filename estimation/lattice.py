"""A square node lattice and local kriging of any point from the q x q lattice nodes around it."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ecfleet.estimation.kernels import SquaredExponential

# A point closer than this fraction of the step to a node is that node (h = unit vector, r = 0).
_SNAP = 1e-9


class NodeLattice:
    """Nodes ``origin + (i, j) * step``, ``0 <= i < shape[0]``, ``0 <= j < shape[1]``, and local kriging.

    A point ``x`` is represented by the ``q x q`` block of nodes whose central cell holds it:
    ``f(x) = h(x)^T f_N + e(x)`` with the kriging weights ``h = K_NN^{-1} k_N(x)`` and the
    residual ``e ~ N(0, r(x))``, ``r = lam - k_N(x)^T K_NN^{-1} k_N(x)``. The kernel factorises
    on the block, ``K_NN = lam K1 (x) K1`` and ``k_N(x) = lam k1(x_n) (x) k1(x_e)``, so
    ``h = K1^{-1} k1(x_n) (x) K1^{-1} k1(x_e)``: two q x q solves (condition ~1e4 at q = 6 and
    the default spacing) instead of one q^2 x q^2 solve (~1e8), computed once for every block.

    Parameters
    ----------
    kernel : SquaredExponential
    origin : array of shape (2,)
        Position of node (0, 0), length units.
    step : float
        Node spacing, length units.
    shape : tuple of 2 ints
        Nodes along north (axis 0) and east (axis 1).
    q : int
        Side of the kriging block, nodes (even).
    """

    def __init__(
        self,
        kernel: SquaredExponential,
        origin: NDArray[np.float64],
        step: float,
        shape: tuple[int, int],
        q: int,
    ) -> None:
        self.kernel, self.origin, self.step, self.shape, self.q = kernel, origin, step, shape, q
        di, dj = np.meshgrid(np.arange(q), np.arange(q), indexing="ij")
        self.block_index = np.column_stack([di.ravel(), dj.ravel()])  # (q^2, 2), row-major
        self._axis = np.arange(q) * step  # node offsets along one axis from the block corner
        k1 = np.exp(-(np.subtract.outer(self._axis, self._axis) ** 2) / kernel.width)
        self._k1_inv = np.asarray(np.linalg.inv(k1), dtype=np.float64)

    def corners(self, points: NDArray[np.float64]) -> NDArray[np.intp]:
        """Lattice index (p, 2) of the first node of each point's kriging block."""
        cell = np.floor((points - self.origin) / self.step).astype(np.intp)
        return cell - (self.q // 2 - 1)

    def axis_weights(
        self, points: NDArray[np.float64], corners: NDArray[np.intp]
    ) -> NDArray[np.float64]:
        """1-D kriging weights ``K1^{-1} k1`` along north and east, shape (p, 2, q).

        Along an axis where a point is within ``1e-9 * step`` of a node the weights are that
        node's unit vector exactly (no round-off of ``K1^{-1} K1``).
        """
        rel = points - (self.origin + corners * self.step)
        k1 = np.exp(-((rel[:, :, None] - self._axis) ** 2) / self.kernel.width)
        h1 = k1 @ self._k1_inv
        offset = rel / self.step
        near = np.round(offset)
        snap = np.abs(offset - near) < _SNAP
        p_idx, a_idx = np.nonzero(snap)
        h1[p_idx, a_idx] = 0.0
        h1[p_idx, a_idx, near[snap].astype(np.intp)] = 1.0
        return h1

    def kriging_weights(
        self, points: NDArray[np.float64], corners: NDArray[np.intp]
    ) -> NDArray[np.float64]:
        """Kriging weights ``h`` (p, q^2) alone (a point on a node: that node's unit vector)."""
        h1 = self.axis_weights(points, corners)
        return _outer(h1[:, 0], h1[:, 1])

    def weights(
        self, points: NDArray[np.float64], corners: NDArray[np.intp]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Kriging weights ``h`` (p, q^2), residual variances ``r`` (p,) and 1-D weights (p, 2, q).

        A point on a node gets that node's unit vector and ``r = 0`` exactly.
        """
        h1 = self.axis_weights(points, corners)
        k = self.weight_terms(points, corners)[0]
        h = _outer(h1[:, 0], h1[:, 1])
        resid = self.kernel.variance - np.einsum("pn,pn->p", h, k)
        resid[h.max(axis=1, initial=0.0) == 1.0] = 0.0
        return h, np.maximum(resid, 0.0), h1

    def weight_terms(
        self, points: NDArray[np.float64], corners: NDArray[np.intp]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``k_N(x)`` (p, q^2), ``K_NN^{-1} k_N(x)`` (p, q^2) and ``d k_N / dx`` (p, q^2, 2)."""
        rel = points - (self.origin + corners * self.step)
        w, lam = self.kernel.width, self.kernel.variance
        diff = rel[:, :, None] - self._axis  # (p, 2, q)
        k1 = np.exp(-(diff**2) / w)
        h1 = k1 @ self._k1_inv
        dk1 = k1 * diff * (-2.0 / w)
        dk = np.stack([_outer(dk1[:, 0], k1[:, 1]), _outer(k1[:, 0], dk1[:, 1])], axis=-1)
        return lam * _outer(k1[:, 0], k1[:, 1]), _outer(h1[:, 0], h1[:, 1]), lam * dk

    def k_inverse(self) -> NDArray[np.float64]:
        """``K_NN^{-1} = (K1^{-1} (x) K1^{-1}) / lam``, shape (q^2, q^2)."""
        inv = np.kron(self._k1_inv, self._k1_inv)
        return np.asarray(inv, dtype=np.float64) / self.kernel.variance

    def axis_kernel(self, offsets: NDArray[np.float64]) -> NDArray[np.float64]:
        """``k1`` between nodes at ``offsets`` (m,) steps from a block corner and the block, (m, q)."""
        return np.exp(
            -(np.subtract.outer(offsets * self.step, self._axis) ** 2) / self.kernel.width
        )


def _outer(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Row-wise outer products of ``a`` (p, q) and ``b`` (p, q), flattened to (p, q^2)."""
    return (a[:, :, None] * b[:, None, :]).reshape(a.shape[0], a.shape[1] * b.shape[1])
