"""The field-estimator contract (posterior mean and variance on a grid) and its errors."""

from __future__ import annotations

import warnings
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from ecfleet.checks import check_points, check_positive
from ecfleet.errors import ParameterError, RunFailure, parameter_message
from ecfleet.estimation.kernels import SquaredExponential

# A posterior variance below -ROUNDOFF * lam is not round-off: the factorisation has failed.
ROUNDOFF = 1e-9


class EstimationError(RunFailure):
    """An estimator cannot continue: lost positive definiteness or a non-round-off negative variance.

    A failure at run time, not bad input, although its message has the shared shape and names
    the parameter whose value would avoid it (usually ``noise_variance``).

    Attributes
    ----------
    parameter : str
        The parameter whose value would avoid the failure.
    owner : str
        The estimator that failed.
    """

    def __init__(self, parameter: str, owner: str, expected: str, got: Any) -> None:
        self.parameter = parameter
        self.owner = owner
        super().__init__(parameter_message(parameter, owner, expected, got))


class EstimationWarning(RuntimeWarning):
    """An estimator repaired a value within round-off (e.g. clipped a tiny negative variance)."""


@runtime_checkable
class FieldEstimator(Protocol):
    """Gaussian-process posterior of the field on a fixed grid, updated batch by batch.

    Zero prior mean (a learned constant for :class:`~ecfleet.estimation.learning.LearningGP`),
    kernel ``K``, measurements ``y = mu(x) + nu`` with ``nu ~ N(0, noise_variance)``. After
    :meth:`update`, ``mean_`` and ``variance_`` hold the posterior mean (paper eq. Esmu) and
    variance (paper eq. Varmu) on ``grid``.
    """

    @property
    def kernel(self) -> SquaredExponential:
        """The prior covariance ``K``."""
        ...

    @property
    def noise_variance(self) -> float:
        """``sigma^2``, the measurement-noise variance in field units squared."""
        ...

    @property
    def grid(self) -> NDArray[np.float64]:
        """Evaluation points, shape (G, 2), read-only."""
        ...

    @property
    def mean_(self) -> NDArray[np.float64]:
        """Posterior mean on the grid, shape (G,), read-only (prior: zeros)."""
        ...

    @property
    def variance_(self) -> NDArray[np.float64]:
        """Posterior variance on the grid, shape (G,), read-only (prior: ``lam`` everywhere)."""
        ...

    @property
    def n_measurements_(self) -> int:
        """Number of measurements absorbed so far."""
        ...

    @property
    def max_variance_(self) -> float:
        """``max(variance_)``, the quantity Phase I drives down."""
        ...

    @property
    def watched_variance_(self) -> NDArray[np.float64]:
        """Posterior variance at the :meth:`watch` points, shape (P,), read-only (P = 0 unwatched)."""
        ...

    def watch(self, points: NDArray[np.float64]) -> None:
        """Keep the posterior variance at ``points`` (P, 2) up to date at every update, as on the grid.

        Replaces any earlier watch set. Costs what P more grid points would, which for a few
        points is far less than :meth:`predict` after each update.
        """
        ...

    def update(self, points: NDArray[np.float64], values: NDArray[np.float64]) -> None:
        """Absorb a batch of measurements: ``points`` (b, 2), ``values`` (b,); b == 0 is a no-op."""
        ...

    def predict(
        self, points: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Posterior mean (p,) and variance (p,) at arbitrary ``points`` (p, 2)."""
        ...

    def predict_mean(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Posterior mean (p,) at arbitrary ``points`` (p, 2): :meth:`predict`'s mean, cheaper.

        For dense quadrature of the mean (e.g. on a grid finer than :attr:`grid`): each
        estimator's cheapest exact path, never the cost of the variance.
        """
        ...

    def variance_gradient(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Gradient (p, 2) of the posterior variance at ``points`` (p, 2), per length unit."""
        ...


def check_kernel(kernel: Any, owner: str) -> SquaredExponential:
    """Return ``kernel`` or raise if it is not a :class:`SquaredExponential`."""
    if not isinstance(kernel, SquaredExponential):
        raise ParameterError("kernel", owner, "a SquaredExponential", kernel)
    return kernel


def check_setup(
    kernel: Any, noise_variance: Any, grid: Any, owner: str
) -> tuple[SquaredExponential, float, NDArray[np.float64]]:
    """Validate the three common constructor arguments; return the grid as a read-only copy."""
    kernel = check_kernel(kernel, owner)
    noise = check_positive(noise_variance, "noise_variance", owner)
    grid_arr = check_points(grid, "grid", owner).copy()
    grid_arr.flags.writeable = False
    return kernel, noise, grid_arr


def read_only(arr: NDArray[np.float64]) -> NDArray[np.float64]:
    """A non-writeable view of ``arr`` (the estimator keeps writing to ``arr`` itself)."""
    view = arr.view()
    view.flags.writeable = False
    return view


def clip_variance(var: NDArray[np.float64], lam: float, owner: str) -> NDArray[np.float64]:
    """Clip round-off negatives of a posterior variance to 0, in place; return ``var``.

    Raises
    ------
    EstimationError
        If any value is below ``-ROUNDOFF * lam``: that is a numerical failure, not round-off.
    """
    low = var.min(initial=0.0)
    if low >= 0.0:
        return var
    if low < -ROUNDOFF * lam:
        raise EstimationError(
            "noise_variance",
            owner,
            f"large enough for a stable factorisation (variance >= -{ROUNDOFF:g} * lam)",
            f"a posterior variance of {low:.3e}",
        )
    negative = var < 0.0
    warnings.warn(
        f"{owner}: clipped {int(negative.sum())} posterior variance(s) in "
        f"[{low:.1e}, 0) to 0 (round-off)",
        EstimationWarning,
        stacklevel=3,
    )
    var[negative] = 0.0
    return var


class GridPosterior:
    """Read-only state shared by the estimators: prior, noise, grid and the posterior on it.

    Subclasses set ``_kernel``, ``_s2``, ``_grid``, ``_mean``, ``_var`` and ``_n``.
    """

    _kernel: SquaredExponential
    _s2: float
    _grid: NDArray[np.float64]
    _mean: NDArray[np.float64]
    _var: NDArray[np.float64]
    _watch_var: NDArray[np.float64]
    _n: int

    @property
    def kernel(self) -> SquaredExponential:
        """The prior covariance ``K``."""
        return self._kernel

    @property
    def noise_variance(self) -> float:
        """``sigma^2``, field units squared."""
        return self._s2

    @property
    def grid(self) -> NDArray[np.float64]:
        """Evaluation points, shape (G, 2), read-only."""
        return self._grid

    @property
    def mean_(self) -> NDArray[np.float64]:
        """Posterior mean on the grid, shape (G,) (eq. Esmu)."""
        return read_only(self._mean)

    @property
    def variance_(self) -> NDArray[np.float64]:
        """Posterior variance on the grid, shape (G,) (eq. Varmu)."""
        return read_only(self._var)

    @property
    def watched_variance_(self) -> NDArray[np.float64]:
        """Posterior variance at the watched points, shape (P,)."""
        return read_only(self._watch_var)

    @property
    def n_measurements_(self) -> int:
        """Number of measurements absorbed."""
        return self._n

    @property
    def max_variance_(self) -> float:
        """``max(variance_)``."""
        return float(self._var.max())


class WrappingEstimator:
    """A field estimator that holds every reading and answers through the estimator it wraps.

    :class:`~ecfleet.estimation.learning.LearningGP` (which rebuilds its inner estimator when
    the prior changes) and :class:`~ecfleet.estimation.switching.SwitchingGP` (which replaces
    it at the switch) share this: the readings they rebuild from, and the posterior of the
    estimator in use. Subclasses set ``_inner`` and start the store with :meth:`_start_store`;
    they override what they change (e.g. a prior mean added to the inner posterior mean).
    """

    _inner: FieldEstimator
    _X: NDArray[np.float64]
    _y: NDArray[np.float64]
    _n: int

    def _start_store(self) -> None:
        """No readings held yet."""
        self._X = np.zeros((0, 2))  # capacity doubles when full
        self._y = np.zeros(0)
        self._n = 0

    def _store(self, x: NDArray[np.float64], y: NDArray[np.float64]) -> None:
        """Append readings ``y`` (b,) at ``x`` (b, 2) to the held ones."""
        need = self._n + x.shape[0]
        if need > self._y.shape[0]:
            cap = max(need, 2 * self._y.shape[0], 64)
            self._X = np.concatenate([self._X[: self._n], np.zeros((cap - self._n, 2))])
            self._y = np.concatenate([self._y[: self._n], np.zeros(cap - self._n)])
        self._X[self._n : need] = x
        self._y[self._n : need] = y
        self._n = need

    def _held(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Every reading held: points (n, 2) and values (n,), views of the store."""
        return self._X[: self._n], self._y[: self._n]

    @property
    def inner_(self) -> FieldEstimator:
        """The estimator in use."""
        return self._inner

    @property
    def kernel(self) -> SquaredExponential:
        """The prior covariance in use."""
        return self._inner.kernel

    @property
    def noise_variance(self) -> float:
        """The inner estimator's noise variance (it may be floored or inflated)."""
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
        """Readings absorbed (all are held)."""
        return self._n

    @property
    def max_variance_(self) -> float:
        """``max(variance_)``."""
        return self._inner.max_variance_

    @property
    def watched_variance_(self) -> NDArray[np.float64]:
        """Posterior variance at the watched points, shape (P,)."""
        return self._inner.watched_variance_

    def predict(
        self, points: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Posterior mean and variance at ``points`` (P, 2): two arrays of shape (P,)."""
        return self._inner.predict(points)

    def predict_mean(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Posterior mean at ``points`` (P, 2), shape (P,)."""
        return self._inner.predict_mean(points)

    def variance_gradient(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Gradient of the posterior variance at ``points`` (P, 2), shape (P, 2), per length unit."""
        return self._inner.variance_gradient(points)
