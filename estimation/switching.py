"""The exact posterior while it is affordable, then the local estimator rebuilt from every reading.

A mission cannot know at its start how many readings it will take: an asynchronous fleet reads
all along its paths until the formation settles, so the readings bound of a long mission is
far above what most missions take. :class:`SwitchingGP` keeps the exact posterior (eqs. Esmu,
Varmu) up to ``switch_at`` readings (set from the memory limit by the mission), then builds a
:class:`~ecfleet.estimation.local.LocalGP` with the same prior from all readings held and goes
on with it: memory stays bounded and a short mission is never approximated.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ecfleet.coverage.validation import check_int, check_points, check_values
from ecfleet.estimation.base import FieldEstimator, check_setup
from ecfleet.estimation.exact import ExactGP
from ecfleet.estimation.kernels import SquaredExponential
from ecfleet.estimation.local import MIN_NOISE_RATIO, LocalGP

OWNER = "SwitchingGP"


class SwitchingGP:
    """:class:`~ecfleet.estimation.exact.ExactGP`, replaced by a ``LocalGP`` past ``switch_at`` readings.

    Parameters
    ----------
    kernel : SquaredExponential
        Prior covariance.
    noise_variance : float
        ``sigma^2`` > 0, field units squared. The local estimator uses at least
        ``MIN_NOISE_RATIO * kernel.variance`` (its stability limit).
    grid : array of shape (G, 2)
        Evaluation points, m.
    switch_at : int
        Most readings the exact posterior holds, >= 1; the update that would exceed it
        switches to the local estimator.
    step, radius : optional
        The local estimator's options (see :class:`~ecfleet.estimation.local.LocalGP`).
    """

    def __init__(
        self,
        kernel: SquaredExponential,
        noise_variance: float,
        grid: NDArray[np.float64],
        *,
        switch_at: int,
        step: float | None = None,
        radius: int = 9,
    ) -> None:
        kernel, noise_variance, grid = check_setup(kernel, noise_variance, grid, OWNER)
        self._switch_at = check_int(switch_at, "switch_at", OWNER, minimum=1)
        self._local_options = {"step": step, "radius": radius}
        self._inner: FieldEstimator = ExactGP(kernel, noise_variance, grid)
        self._X = np.zeros((0, 2))
        self._y = np.zeros(0)
        self._watch = np.zeros((0, 2))
        self.switched_after_: int | None = None  # readings held when it switched, or None

    @property
    def switch_at(self) -> int:
        """Most readings the exact posterior holds."""
        return self._switch_at

    @property
    def inner_(self) -> FieldEstimator:
        """The estimator in use: the exact one, or the local one after the switch."""
        return self._inner

    @property
    def kernel(self) -> SquaredExponential:
        """The prior covariance."""
        return self._inner.kernel

    @property
    def noise_variance(self) -> float:
        """The noise variance in use (the local estimator's may be floored)."""
        return self._inner.noise_variance

    @property
    def grid(self) -> NDArray[np.float64]:
        """Evaluation points, shape (G, 2), read-only."""
        return self._inner.grid

    @property
    def mean_(self) -> NDArray[np.float64]:
        """Posterior mean on the grid, shape (G,), read-only."""
        return self._inner.mean_

    @property
    def variance_(self) -> NDArray[np.float64]:
        """Posterior variance on the grid, shape (G,), read-only."""
        return self._inner.variance_

    @property
    def n_measurements_(self) -> int:
        """Readings absorbed."""
        return self._inner.n_measurements_

    @property
    def max_variance_(self) -> float:
        """``max(variance_)``."""
        return self._inner.max_variance_

    @property
    def watched_variance_(self) -> NDArray[np.float64]:
        """Posterior variance at the watched points, shape (P,)."""
        return self._inner.watched_variance_

    def watch(self, points: NDArray[np.float64]) -> None:
        """Keep the variance at ``points`` (P, 2) current, also across the switch."""
        self._watch = check_points(points, "points", f"{OWNER}.watch", allow_empty=True).copy()
        self._inner.watch(self._watch)

    def update(self, points: NDArray[np.float64], values: NDArray[np.float64]) -> None:
        """Absorb ``values`` (b,) at ``points`` (b, 2); switch when the exact one would hold too many."""
        x = check_points(points, "points", f"{OWNER}.update", allow_empty=True)
        y = check_values(values, x.shape[0], "values", f"{OWNER}.update")
        if x.shape[0] == 0:
            return
        if self.switched_after_ is not None:
            self._inner.update(x, y)
            return
        self._X = np.concatenate([self._X, x])
        self._y = np.concatenate([self._y, y])
        if self._X.shape[0] <= self._switch_at:
            self._inner.update(x, y)
            return
        kernel = self._inner.kernel
        noise = max(self._inner.noise_variance, MIN_NOISE_RATIO * kernel.variance)
        local = LocalGP(kernel, noise, self._inner.grid, **self._local_options)  # type: ignore[arg-type]
        local.watch(self._watch)
        local.update(self._X, self._y)
        self._inner, self.switched_after_ = local, self._X.shape[0]
        self._X, self._y = np.zeros((0, 2)), np.zeros(0)  # the local estimator holds them now

    def predict(
        self, points: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Posterior mean and variance at ``points`` (P, 2): two arrays of shape (P,)."""
        return self._inner.predict(points)

    def predict_mean(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Posterior mean at ``points`` (P, 2), shape (P,)."""
        return self._inner.predict_mean(points)

    def variance_gradient(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Gradient of the posterior variance at ``points`` (P, 2), shape (P, 2)."""
        return self._inner.variance_gradient(points)

    def covariance_quadratic(self, weights: NDArray[np.float64]) -> NDArray[np.float64]:
        """The exact estimator's ``covariance_quadratic``; NotImplementedError after the switch."""
        inner = self._inner
        if not isinstance(inner, ExactGP):
            raise NotImplementedError(f"{OWNER}: no posterior covariance after the switch")
        return inner.covariance_quadratic(weights)
