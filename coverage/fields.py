"""True fields for simulation: sums of isotropic Gaussian bumps, including the paper's four-bump field."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ecfleet.checks import check_points
from ecfleet.errors import ParameterError


@dataclass(frozen=True)
class GaussianBumps:
    """The field ``mu(x) = sum_j a_j exp(-|x - c_j|^2 / w_j)``.

    Parameters
    ----------
    centres : array of shape (k, 2)
        Bump centres, same units as the query points.
    amplitudes : array of shape (k,)
        Peak values ``a_j``.
    widths : array of shape (k,)
        ``w_j`` > 0, in squared length units (the paper's 0.04 on the unit square).
    """

    centres: NDArray[np.float64]
    amplitudes: NDArray[np.float64]
    widths: NDArray[np.float64]
    _terms: tuple[tuple[float, float, float, float], ...] = field(
        init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        centres = check_points(self.centres, "centres", "GaussianBumps")
        k = centres.shape[0]
        amplitudes = np.asarray(self.amplitudes, dtype=np.float64).reshape(-1)
        widths = np.asarray(self.widths, dtype=np.float64).reshape(-1)
        if amplitudes.shape != (k,) or not np.all(np.isfinite(amplitudes)):
            raise ParameterError(
                "amplitudes", "GaussianBumps", f"{k} finite floats", self.amplitudes
            )
        if widths.shape != (k,) or not np.all(np.isfinite(widths)) or np.any(widths <= 0):
            raise ParameterError("widths", "GaussianBumps", f"{k} floats > 0", self.widths)
        object.__setattr__(self, "centres", centres)
        object.__setattr__(self, "amplitudes", amplitudes)
        object.__setattr__(self, "widths", widths)
        # (c_x, c_y, a, w) per bump as floats, for the one-point evaluation :meth:`at`.
        terms = zip(centres[:, 0], centres[:, 1], amplitudes, widths, strict=True)
        object.__setattr__(self, "_terms", tuple(tuple(map(float, t)) for t in terms))

    def __call__(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Evaluate the field.

        Parameters
        ----------
        points : array of shape (n, 2) or (2,)

        Returns
        -------
        values : array of shape (n,)
        """
        p = check_points(points, "points", "GaussianBumps")
        d2 = ((p[:, None, :] - self.centres[None, :, :]) ** 2).sum(axis=-1)
        return np.exp(-d2 / self.widths[None, :]) @ self.amplitudes

    def at(self, x: float, y: float) -> float:
        """The field at one point ``(x, y)`` (same units as the centres), in plain floats.

        Equal to ``self([[x, y]])[0]`` up to rounding, without the array set-up and checks
        that dominate the cost of one point (the simulated sensor samples one point at a time).
        """
        total = 0.0
        for cx, cy, a, w in self._terms:
            total += a * math.exp(-((x - cx) ** 2 + (y - cy) ** 2) / w)
        return total

    def scaled(self, length: float, origin: tuple[float, float] = (0.0, 0.0)) -> GaussianBumps:
        """The same field on a domain scaled by ``length`` and shifted to ``origin``.

        Centres map to ``origin + length * c`` and widths to ``length**2 * w``, so
        ``scaled(L)(origin + L x) == self(x)``.
        """
        return GaussianBumps(
            centres=np.asarray(origin, dtype=np.float64) + length * self.centres,
            amplitudes=self.amplitudes.copy(),
            widths=self.widths * length**2,
        )


def paper_field() -> GaussianBumps:
    """The four-Gaussian field of the paper's experiment on the unit square.

    ``mu(x) = 20 (e^{-|x-m1|^2/0.04} + e^{-|x-m2|^2/0.04}) + 5 (e^{-|x-m3|^2/0.04} + e^{-|x-m4|^2/0.04})``
    with m1 = (0.2, 0.2), m2 = (0.8, 0.8), m3 = (0.8, 0.2), m4 = (0.2, 0.8). (The paper's
    printed exponent for m2 lacks its minus sign; the field's integral over the square,
    5.3337, confirms the intended negative exponent.)
    """
    return GaussianBumps(
        centres=np.array([[0.2, 0.2], [0.8, 0.8], [0.8, 0.2], [0.2, 0.8]]),
        amplitudes=np.array([20.0, 20.0, 5.0, 5.0]),
        widths=np.full(4, 0.04),
    )
