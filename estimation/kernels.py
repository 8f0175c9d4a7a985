"""Covariance kernels of the Gaussian random field: the paper's squared-exponential (radial) kernel."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ecfleet.checks import check_points, check_positive

# weighted_sum: rows of K per chunk on scattered points (a 1024 x m block at a time).
_CHUNK = 1024

# weighted_sum evaluates on the whole lattice of the points' distinct coordinates while it has
# at most this many nodes per point: a lattice node costs one multiply-add per centre in a
# matrix product, a scattered point an exponential and a squared distance (~30x more). A
# grid clipped to a domain qualifies unless the domain fills under 1/16 of its bounding box.
_LATTICE_FILL = 16


class SquaredExponential:
    """The radial kernel ``K(a, b) = lam * exp(-|a - b|^2 / w)``.

    The paper's experiment uses ``lam = 1`` and ``w = 0.02`` on the unit square
    (a length scale ``sqrt(w / 2) = 0.1``).

    Parameters
    ----------
    variance : float, default 1.0
        ``lam = K(x, x)``, the prior variance of the field, in field units squared. > 0.
    width : float, default 0.02
        ``w``, in squared length units of the points. > 0.

    Attributes
    ----------
    variance : float
    width : float
    """

    __slots__ = ("variance", "width")

    def __init__(self, variance: float = 1.0, width: float = 0.02) -> None:
        self.variance = check_positive(variance, "variance", "SquaredExponential")
        self.width = check_positive(width, "width", "SquaredExponential")

    def __repr__(self) -> str:
        return f"SquaredExponential(variance={self.variance!r}, width={self.width!r})"

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SquaredExponential):
            return NotImplemented
        return self.variance == other.variance and self.width == other.width

    def __hash__(self) -> int:
        return hash((self.variance, self.width))

    def __call__(self, a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
        """Covariance matrix between two point sets.

        Parameters
        ----------
        a : array of shape (n, 2)
        b : array of shape (m, 2)

        Returns
        -------
        K : array of shape (n, m)
            ``K[i, j] = K(a_i, b_j)``.
        """
        a = check_points(a, "a", "SquaredExponential", allow_empty=True)
        b = check_points(b, "b", "SquaredExponential", allow_empty=True)
        return self.matrix(a, b)

    def gradient(self, p: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
        """Gradient of ``K(p, b)`` with respect to its first argument.

        ``d/dp K(p, b) = -2 (p - b) / w * K(p, b)``.

        Parameters
        ----------
        p : array of shape (p, 2)
        b : array of shape (m, 2)

        Returns
        -------
        dK : array of shape (p, m, 2)
            ``dK[i, j, :] = d K(p_i, b_j) / d p_i``, in field units squared per length unit.
        """
        p = check_points(p, "p", "SquaredExponential", allow_empty=True)
        b = check_points(b, "b", "SquaredExponential", allow_empty=True)
        return self.matrix_gradient(p, b)

    # Unvalidated fast paths for callers that already validated their arrays.

    def matrix(self, a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
        """:meth:`__call__` without validation; ``a`` (n, 2) and ``b`` (m, 2) float arrays."""
        # Coordinate-wise differences (no |a|^2 + |b|^2 - 2ab cancellation far from the origin).
        d2 = np.subtract.outer(a[:, 0], b[:, 0])
        np.square(d2, out=d2)
        d1 = np.subtract.outer(a[:, 1], b[:, 1])
        np.square(d1, out=d1)
        d2 += d1
        d2 *= -1.0 / self.width
        np.exp(d2, out=d2)
        if self.variance != 1.0:
            d2 *= self.variance
        return d2

    def weighted_sum(
        self,
        points: NDArray[np.float64],
        centres: NDArray[np.float64],
        weights: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """``K(points, centres) @ weights`` without storing the (p, m) matrix; unvalidated.

        Points that fill much of the lattice of their distinct coordinates (a grid, possibly
        clipped to a polygon) use the kernel's separability,
        ``K(a, c) = lam k1(a_n, c_n) k1(a_e, c_e)`` with ``k1(s, t) = exp(-(s - t)^2 / w)``: one
        (N, m) and one (E, m) factor and an (N, m) x (m, E) product give the sum at every node
        of the N x E lattice, O((N + E) m) exponentials instead of O(p m). Other points are
        summed in chunks of :data:`_CHUNK` rows of ``K``.

        Parameters
        ----------
        points : array of shape (p, 2)
        centres : array of shape (m, 2)
        weights : array of shape (m,)

        Returns
        -------
        sums : array of shape (p,)
            ``sum_k weights[k] K(points_i, centres_k)``, the weights' units times field units
            squared.
        """
        p = points.shape[0]
        if p == 0 or centres.shape[0] == 0:
            return np.zeros(p)
        north, row = np.unique(points[:, 0], return_inverse=True)
        east, col = np.unique(points[:, 1], return_inverse=True)
        if north.size * east.size <= _LATTICE_FILL * p:
            k_n = np.exp(np.square(np.subtract.outer(north, centres[:, 0])) * (-1.0 / self.width))
            k_e = np.exp(np.square(np.subtract.outer(east, centres[:, 1])) * (-1.0 / self.width))
            table = (k_n * (self.variance * weights)) @ k_e.T  # (N, E): every lattice node
            return np.asarray(table[row, col], dtype=np.float64)
        out = np.empty(p)
        for i in range(0, p, _CHUNK):
            out[i : i + _CHUNK] = self.matrix(points[i : i + _CHUNK], centres) @ weights
        return out

    def matrix_gradient(
        self, p: NDArray[np.float64], b: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """:meth:`gradient` without validation; ``p`` (p, 2) and ``b`` (m, 2) float arrays."""
        diff = p[:, None, :] - b[None, :, :]
        k = self.matrix(p, b)
        return diff * (k * (-2.0 / self.width))[:, :, None]
