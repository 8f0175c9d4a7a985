"""A field estimator that learns its prior: refits the hyper-parameters on a schedule and rebuilds."""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ecfleet.checks import check_int, check_nonnegative, check_points, check_positive, check_values
from ecfleet.errors import ParameterError
from ecfleet.estimation.base import (
    EstimationWarning,
    FieldEstimator,
    WrappingEstimator,
    read_only,
)
from ecfleet.estimation.factory import make_estimator
from ecfleet.estimation.hyper import (
    HyperBounds,
    HyperFit,
    Hyperparameters,
    check_fixed,
    fit_hyperparameters,
    spread,
)
from ecfleet.estimation.likelihood import KERNEL_PARAMETERS
from ecfleet.estimation.local import MIN_NOISE_RATIO

OWNER = "LearningGP"

# Smallest noise variance / variance each inner estimator is built with. local: the band's
# stability limit. exact and bounded: 1e-4 keeps Kbar + s2 I conditioned well enough (about
# 1e4 times the readings within a length scale) for posterior variances to stay within the
# round-off the estimators tolerate (1e-9 lam) with thousands of readings; a real sensor's
# noise is far above it, so a fit below it is an interpolating fit, not a measurement.
NOISE_FLOORS = {"exact": 1e-4, "bounded": 1e-4, "switching": 1e-4, "local": MIN_NOISE_RATIO}

# Evidence (nats of log-likelihood over noise alone) below which a fit has identified no width:
# twice the log-likelihood ratio of a field (lam and w: 2 more parameters) over noise alone
# is chi-square with 2 degrees of freedom under noise; 7 nats is its 0.1 % tail (13.8 / 2).
MIN_EVIDENCE = 7.0

BoundsRule = HyperBounds | Callable[[NDArray[np.float64]], HyperBounds]


@dataclass(frozen=True)
class HyperRefit:
    """One scheduled or requested fit of a :class:`LearningGP`, for logs.

    Attributes
    ----------
    readings : int
        Readings held when the fit ran.
    fit : HyperFit or None
        The fit (its ``hyper`` is the maximum-likelihood value), or None when it was skipped
        because the readings had no spread yet (all equal: no field scale to bound).
    before, after : Hyperparameters
        The prior in use before and after (``after == before`` unless something changed).
    changed : tuple of str
        Parameters that changed by more than the tolerance; the inner estimator was rebuilt
        from every reading if and only if this is not empty.
    noise_floored : bool
        Whether the inner estimator uses ``NOISE_FLOORS[kind] * variance`` instead of the
        (smaller) fitted noise variance.
    """

    readings: int
    fit: HyperFit | None
    before: Hyperparameters
    after: Hyperparameters
    changed: tuple[str, ...]
    noise_floored: bool


class LearningGP(WrappingEstimator):
    """A :class:`~ecfleet.estimation.base.FieldEstimator` whose prior is fitted to its readings.

    Wraps an inner estimator of any kind (:func:`~ecfleet.estimation.factory.make_estimator`)
    built with the current :class:`Hyperparameters`. The inner estimator sees the readings
    minus the constant prior mean ``m``; ``mean_``, :meth:`predict` and :meth:`predict_mean`
    add it back, so far from every reading the estimate reverts to ``m``, not to 0.

    Schedule (in :meth:`update`): the first fit runs once ``first_fit`` readings are held,
    each later one once the readings held reach ``growth`` times those of the previous fit;
    :meth:`refit` runs one at once (and restarts the schedule from there). A fit that moves a
    parameter by more than ``tolerance`` (relative; the mean: times the prior standard
    deviation) adopts all the fitted values and rebuilds the inner estimator from every
    reading held, with the new kernel and noise, and re-applies the :meth:`watch` points;
    otherwise the prior in use stays. Every fit is recorded in :attr:`history_`.

    Everything is a deterministic function of the constructor's arguments (``rng``'s seed)
    and the readings: the generator is only used by the fits (subsample and restarts).

    Robustness of the rebuilt estimators: the noise variance they are built with is at least
    ``NOISE_FLOORS[kind]`` times the variance (with an :class:`EstimationWarning` when that
    lifts a fitted or fixed value; ``local``: its band's stability limit ``MIN_NOISE_RATIO``;
    ``switching``: its local part at least ``MIN_NOISE_RATIO``, doubled whenever its band fails,
    see :mod:`~ecfleet.estimation.switching`).
    ``bounded``: the rank tolerance is relative to the largest eigenvalue of ``Kuu``, so it
    holds for any ``lam`` and ``w``; a longer length scale drops more eigen-directions (a
    cheaper basis), and :func:`bounds_for`'s shortest one, a grid step, keeps the inducing
    grid within a length scale, where its documented error holds. ``local``: its default node
    spacing ``sqrt(w / 8)`` follows the width, so its memory grows as ``1 / w`` (pass
    ``step`` to pin it).

    Parameters
    ----------
    kind : {"exact", "bounded", "local"}
        The inner estimator.
    grid : array of shape (G, 2)
        Evaluation points of ``mean_`` and ``variance_``.
    initial : Hyperparameters
        The prior in use until the first fit, and that fit's first start.
    bounds : HyperBounds or callable
        Search box of the fits, or a function of the held readings' values (n,) returning it
        at each fit (e.g. ``functools.partial(bounds_for, extent, grid_step)``).
    rng : numpy.random.Generator
        Source of the fits' subsamples and restarts.
    fixed : mapping of str to float, optional
        Parameters never fitted (by name, as for :func:`fit_hyperparameters`); they override
        ``initial`` and never change.
    first_fit : int, default 50
        Readings held before the first fit (>= 3): fewer rarely constrain a length scale.
    growth : float, default 1.5
        Factor of readings between fits (> 1). Geometric, so all the fits and rebuilds of a
        mission cost a constant factor of the last one (``1 / (1 - growth^-2) = 1.8`` at 1.5
        for the exact estimator's O(n^2 G) rebuild).
    tolerance : float, default 0.05
        Smallest change that rebuilds (>= 0; 0 rebuilds at every fit that moves anything).
    max_points, restarts : int
        Passed to :func:`fit_hyperparameters`.
    **options
        Passed to :func:`make_estimator` at every build (e.g. ``capacity``, ``inducing``).
    """

    def __init__(
        self,
        kind: str,
        grid: NDArray[np.float64],
        initial: Hyperparameters,
        bounds: BoundsRule,
        rng: np.random.Generator,
        *,
        fixed: Mapping[str, float] | None = None,
        first_fit: int = 50,
        growth: float = 1.5,
        tolerance: float = 0.05,
        max_points: int = 400,
        restarts: int = 4,
        **options: Any,
    ) -> None:
        if not isinstance(initial, Hyperparameters):
            raise ParameterError("initial", OWNER, "a Hyperparameters", initial)
        if not (isinstance(bounds, HyperBounds) or callable(bounds)):
            raise ParameterError("bounds", OWNER, "a HyperBounds or a callable", bounds)
        if not isinstance(rng, np.random.Generator):
            raise ParameterError("rng", OWNER, "a numpy.random.Generator", rng)
        self._fixed = check_fixed(fixed, OWNER)
        self._first = check_int(first_fit, "first_fit", OWNER, minimum=3)
        self._growth = check_positive(growth, "growth", OWNER)
        if self._growth <= 1.0:
            raise ParameterError("growth", OWNER, "a float > 1", growth)
        self._tolerance = check_nonnegative(tolerance, "tolerance", OWNER)
        self._max_points = check_int(max_points, "max_points", OWNER, minimum=3)
        self._restarts = check_int(restarts, "restarts", OWNER, minimum=0)
        self._kind, self._options, self._bounds, self._rng = kind, options, bounds, rng
        self._hyper = replace(initial, **self._fixed)
        self._grid = grid
        self._watch = np.zeros((0, 2))
        self._start_store()
        self._spread = _Spread()
        self._next = self._first
        self._history: list[HyperRefit] = []
        self._inner, self._floored = self._build(self._hyper)
        self._grid = self._inner.grid  # validated, read-only

    # -- the prior and its history ----------------------------------------------------------

    @property
    def hyper_(self) -> Hyperparameters:
        """The prior in use: fixed values, the last adopted fit, or ``initial``."""
        return self._hyper

    @property
    def learns_variance_(self) -> bool:
        """Whether the kernel variance lam is fitted (not fixed by the caller)."""
        return "variance" not in self._fixed

    @property
    def learns_width_(self) -> bool:
        """Whether the kernel width w is fitted (not fixed by the caller)."""
        return "width" not in self._fixed

    @property
    def readings_variance_(self) -> float:
        """Sample variance of every reading held (field units squared; 0 with fewer than 2).

        The spread the field and the noise actually show where the fleet has measured:
        a kernel too smooth for the field is fitted with a variance lam well above it.
        """
        return self._spread.variance

    @property
    def history_(self) -> tuple[HyperRefit, ...]:
        """Every fit so far, oldest first."""
        return tuple(self._history)

    @property
    def next_fit_(self) -> int:
        """Readings held at which :meth:`update` runs the next scheduled fit."""
        return self._next

    @property
    def mean_(self) -> NDArray[np.float64]:
        """Posterior mean on the grid, shape (G,), read-only (prior: ``hyper_.mean``)."""
        return read_only(self._inner.mean_ + self._hyper.mean)

    def watch(self, points: NDArray[np.float64]) -> None:
        """Keep the variance at ``points`` (P, 2) current, also across rebuilds."""
        p = check_points(points, "points", "LearningGP.watch", allow_empty=True)
        self._watch = p.copy()
        self._inner.watch(self._watch)

    def update(self, points: NDArray[np.float64], values: NDArray[np.float64]) -> None:
        """Absorb readings ``values`` (b,) at ``points`` (b, 2), and fit when the schedule says.

        Raises
        ------
        EstimationError
            From the inner estimator (see its ``update``).
        """
        x = check_points(points, "points", "LearningGP.update", allow_empty=True)
        y = check_values(values, x.shape[0], "values", "LearningGP.update")
        if x.shape[0] == 0:
            return
        self._store(x, y)
        self._spread.add(y)
        record = None
        try:
            if self._n >= self._next:
                record = self._run_fit(self._rng)
        finally:
            # Unless the inner estimator was rebuilt from every reading (these included), it
            # absorbs them, also when the fit failed.
            if record is None or not record.changed:
                self._inner.update(x, y - self._hyper.mean)

    def refit(self, rng: np.random.Generator | None = None) -> HyperRefit:
        """Fit now on every reading held (with ``rng``, default the estimator's own generator).

        Returns
        -------
        HyperRefit
            Also appended to :attr:`history_`.

        Raises
        ------
        ParameterError
            With fewer than 3 readings held.
        """
        if rng is not None and not isinstance(rng, np.random.Generator):
            raise ParameterError("rng", "LearningGP.refit", "a numpy.random.Generator", rng)
        if self._n < 3:
            raise ParameterError("n_measurements_", "LearningGP.refit", ">= 3", self._n)
        return self._run_fit(self._rng if rng is None else rng)

    def predict(
        self, points: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Posterior mean (p,) and variance (p,) at ``points`` (p, 2)."""
        mean, var = self._inner.predict(points)
        return mean + self._hyper.mean, var

    def covariance_quadratic(self, weights: NDArray[np.float64]) -> NDArray[np.float64]:
        """``diag(W^T C W)`` of the inner estimator's posterior covariance on the grid (W: (G, m)).

        Raises
        ------
        NotImplementedError
            If the inner estimator keeps no covariance to ask (the local and bounded ones).
        """
        inner = getattr(self._inner, "covariance_quadratic", None)
        if inner is None:
            raise NotImplementedError(f"{type(self._inner).__name__} has no covariance_quadratic")
        return np.asarray(inner(weights), dtype=np.float64)

    def predict_mean(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """Posterior mean (p,) at ``points`` (p, 2), the inner estimator's fast path."""
        return self._inner.predict_mean(points) + self._hyper.mean

    # -- internals ----------------------------------------------------------------------------

    def _run_fit(self, rng: np.random.Generator) -> HyperRefit:
        """Fit on the held readings, adopt and rebuild if it changed, record, reschedule."""
        x, y = self._held()
        self._next = max(self._n + 1, math.ceil(self._growth * self._n))
        before, fit = self._hyper, None
        if isinstance(self._bounds, HyperBounds) or spread(y) > 0.0:
            bounds = self._bounds if isinstance(self._bounds, HyperBounds) else self._bounds(y)
            fit = fit_hyperparameters(
                x,
                y,
                bounds,
                rng,
                initial=before,
                fixed=self._fixed,
                max_points=self._max_points,
                restarts=self._restarts,
            )
        adopted = None if fit is None else _identified(fit, before)
        changed = () if adopted is None else self._changes(before, adopted)
        if adopted is not None and changed:
            inner, floored = self._build(adopted)
            inner.watch(self._watch)
            inner.update(x, y - adopted.mean)
            self._hyper, self._inner, self._floored = adopted, inner, floored
        record = HyperRefit(self._n, fit, before, self._hyper, changed, self._floored)
        self._history.append(record)
        return record

    def _changes(self, old: Hyperparameters, new: Hyperparameters) -> tuple[str, ...]:
        """Names of the parameters that moved by more than the tolerance."""
        tol = self._tolerance
        out = [
            name
            for name in KERNEL_PARAMETERS
            if abs(math.log(getattr(new, name) / getattr(old, name))) > math.log1p(tol)
        ]
        if abs(new.mean - old.mean) > tol * math.sqrt(new.variance):
            out.append("mean")
        return tuple(out)

    def _build(self, hyper: Hyperparameters) -> tuple[FieldEstimator, bool]:
        """A fresh inner estimator for ``hyper``, and whether its noise is the floor."""
        floor = NOISE_FLOORS.get(self._kind, 0.0) * hyper.variance
        noise = max(hyper.noise_variance, floor)
        if noise > hyper.noise_variance:
            warnings.warn(
                f"{OWNER}: noise variance {hyper.noise_variance:.3g} is below the {self._kind} "
                f"estimator's floor; using {noise:.3g} ({NOISE_FLOORS[self._kind]:g} x variance)",
                EstimationWarning,
                stacklevel=3,
            )
        inner = make_estimator(self._kind, hyper.kernel, noise, self._grid, **self._options)
        return inner, noise > hyper.noise_variance


def _identified(fit: HyperFit, before: Hyperparameters) -> Hyperparameters:
    """The fitted prior, keeping the width in use when the readings show no field to measure it.

    With an :attr:`HyperFit.evidence` below :data:`MIN_EVIDENCE` the readings are noise about a
    constant as far as the likelihood can tell (an empty-looking field, or the first readings
    of a flat part of one): the likelihood is flat in the width, and the width the optimiser
    returns (often a bound) describes nothing. The variance, noise and mean fitted are kept;
    the width stays the one in use (the domain's first guess until a field is seen), so the
    planner does not explore a blank map at the resolution of the grid.
    """
    if fit.evidence < MIN_EVIDENCE:
        return replace(fit.hyper, width=before.width)
    return fit.hyper


class _Spread:
    """Running sample variance of a stream of values (sums shifted by the first value, so exact
    to round-off whatever the values' offset)."""

    def __init__(self) -> None:
        self._n = 0
        self._shift = 0.0
        self._sum = 0.0
        self._sum2 = 0.0

    def add(self, y: NDArray[np.float64]) -> None:
        """Take in the values ``y`` (b,)."""
        if y.shape[0] == 0:
            return
        if self._n == 0:
            self._shift = float(y[0])
        d = y - self._shift
        self._n += y.shape[0]
        self._sum += float(d.sum())
        self._sum2 += float(d @ d)

    @property
    def variance(self) -> float:
        """The sample variance so far (0 with fewer than 2 values)."""
        if self._n < 2:
            return 0.0
        mean = self._sum / self._n
        return max(0.0, (self._sum2 - self._n * mean * mean) / (self._n - 1))
