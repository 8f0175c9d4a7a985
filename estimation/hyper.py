"""Kernel hyper-parameters learned from the readings: type-II maximum likelihood within bounds.

The model is ``y = m + f(x) + nu`` with ``f ~ GP(0, lam exp(-|a - b|^2 / w))`` (the paper's
kernel, :class:`~ecfleet.estimation.kernels.SquaredExponential`) and ``nu ~ N(0, sigma^2)``.
:func:`fit_hyperparameters` maximises the exact log marginal likelihood
(:class:`~ecfleet.estimation.likelihood.MarginalLikelihood`, Rasmussen & Williams eq. 5.8)
over ``log lam``, ``log w`` and ``log sigma^2`` with scipy's L-BFGS-B and the analytic
gradient (eq. 5.9), the constant mean ``m`` profiled out (its maximum-likelihood value given
the kernel is the GLS mean ``1^T C^{-1} y / 1^T C^{-1} 1``).

Why not scikit-learn's ``GaussianProcessRegressor`` (its optimiser is this same L-BFGS-B): it
has no constant-mean term, only zero or, with ``normalize_y``, the sample mean and a rescaling
of ``y``, so neither the GLS mean nor bounds in field units survive; a fixed mean, or fixed
values next to free ones, would need kernel surgery; its restarts take a ``RandomState`` or a
seed, not the ``numpy.random.Generator`` every pure module here takes; every restart runs on
all the readings, where here they run on a quarter of them (below), which is what keeps a fit
on 400 readings near a tenth of a second; and it would be a dependency for one optimiser call.

Search (:func:`~ecfleet.estimation.search.multistart`). At most ``max_points`` readings enter
the likelihood, a uniform subsample drawn with ``rng`` when there are more: the estimate's
precision is set by how many length scales the readings span and, for the noise, by
``sqrt(2 / n)`` (7 % at 400), so more readings of the same area change it little at O(n^3)
cost. L-BFGS-B runs from a first start (``initial``, or one from the readings' spread) and
from ``restarts`` points log-uniform within the bounds, on a subsample of at most
:data:`COARSE_POINTS` of those readings; the optima and the starts are ranked by the
likelihood of all of them and the best two distinct ones polished on all of them.

Anisotropic kernels are not offered: the fields mapped (plumes, the paper's bumps) are not
elongated along one axis over the whole domain, every estimator and the planner's variance
gradient are built on the radial kernel, and the isotropic fit meets the recovery checks; a
rotated anisotropic kernel would add two parameters to fit on a field that seldom has them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ecfleet.checks import check_int, check_points, check_positive, check_values
from ecfleet.errors import ParameterError
from ecfleet.estimation.kernels import SquaredExponential
from ecfleet.estimation.likelihood import KERNEL_PARAMETERS
from ecfleet.estimation.search import LogObjective, multistart

OWNER = "fit_hyperparameters"

# The kernel's parameters (optimised in log space) and the constant mean (profiled).
PARAMETERS = (*KERNEL_PARAMETERS, "mean")

# Restarts run on at most this many of the readings (a likelihood evaluation with gradient
# costs ~0.3 ms there against ~5 ms at 400); the best optima are polished on all of them.
COARSE_POINTS = 100

# A fitted log-parameter within this of a bound's log is reported as at that bound.
_AT_BOUND = 1e-6


@dataclass(frozen=True)
class Hyperparameters:
    """Prior of the field: a constant mean plus a squared-exponential GP, and the sensor's noise.

    Parameters
    ----------
    variance : float
        ``lam = K(x, x)``, field units squared, > 0.
    width : float
        ``w`` of ``exp(-|a - b|^2 / w)``, length units squared, > 0 (length scale ``sqrt(w / 2)``).
    noise_variance : float
        ``sigma^2``, field units squared, > 0.
    mean : float, default 0.0
        Constant prior mean ``m``, field units.
    """

    variance: float
    width: float
    noise_variance: float
    mean: float = 0.0

    def __post_init__(self) -> None:
        for name in KERNEL_PARAMETERS:
            object.__setattr__(
                self, name, check_positive(getattr(self, name), name, "Hyperparameters")
            )
        object.__setattr__(self, "mean", _check_mean(self.mean, "Hyperparameters"))

    @property
    def length_scale(self) -> float:
        """``sqrt(w / 2)``, length units: the standard deviation of the kernel's Gaussian."""
        return math.sqrt(self.width / 2.0)

    @property
    def kernel(self) -> SquaredExponential:
        """The prior covariance ``K(a, b) = lam exp(-|a - b|^2 / w)``."""
        return SquaredExponential(self.variance, self.width)

    def as_dict(self) -> dict[str, float]:
        """The four values by name (for logs)."""
        return {name: getattr(self, name) for name in PARAMETERS}


@dataclass(frozen=True)
class HyperBounds:
    """Closed intervals ``(low, high)`` of the fitted kernel parameters, ``0 < low <= high``.

    Parameters
    ----------
    variance : tuple of 2 floats
        Field units squared.
    width : tuple of 2 floats
        Length units squared.
    noise_variance : tuple of 2 floats
        Field units squared.
    """

    variance: tuple[float, float]
    width: tuple[float, float]
    noise_variance: tuple[float, float]

    def __post_init__(self) -> None:
        for name in KERNEL_PARAMETERS:
            object.__setattr__(self, name, _check_interval(getattr(self, name), name))

    def log_bounds(self, names: tuple[str, ...]) -> NDArray[np.float64]:
        """``log(low), log(high)`` of the named parameters, shape (k, 2)."""
        pairs = [getattr(self, name) for name in names]
        return np.log(np.array(pairs, dtype=np.float64).reshape(len(names), 2))


def _check_mean(value: Any, owner: str) -> float:
    """Return ``value`` as a float, or raise if it is not a finite number."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ParameterError("mean", owner, "a finite float", value)
    if not math.isfinite(value):
        raise ParameterError("mean", owner, "a finite float", value)
    return float(value)


def _check_interval(value: Any, name: str, owner: str = "HyperBounds") -> tuple[float, float]:
    expected = "a pair (low, high) of floats with 0 < low <= high"
    try:
        low, high = value
    except (TypeError, ValueError):
        raise ParameterError(name, owner, expected, value) from None
    low = check_positive(low, name, owner)
    high = check_positive(high, name, owner)
    if low > high:
        raise ParameterError(name, owner, expected, value)
    return (low, high)


def spread(values: NDArray[np.float64]) -> float:
    """Sample variance of the readings (n,), field units squared (0 for fewer than 2)."""
    return float(np.var(values, ddof=1)) if values.shape[0] > 1 else 0.0


def bounds_for(
    extent: float,
    grid_step: float,
    values: NDArray[np.float64],
    *,
    variance_range: tuple[float, float] = (1e-2, 1e2),
    noise_range: tuple[float, float] = (1e-6, 2.0),
) -> HyperBounds:
    """Bounds of the fitted parameters from the domain, the estimation grid and the readings.

    * Length scale ``sqrt(w / 2)`` from ``grid_step`` to ``extent``: a shorter one is
      structure the grid (and the bounded estimator's inducing points on it) cannot show, a
      longer one is a trend the readings of one domain cannot tell from the constant mean.
      So ``w`` in ``[2 grid_step^2, 2 extent^2]``.
    * ``lam`` within ``variance_range`` times the readings' sample variance ``s^2``: from
      1e-2 (a field 100x weaker than the readings' spread is indistinguishable from noise) to
      1e2 (early readings may cover a small, flat part of a field that varies far more).
    * ``sigma^2`` within ``noise_range`` times ``s^2``: at most twice the readings' spread (all
      of it noise, with room for the sample's scatter); at least 1e-6 of it, the numerical
      floor that keeps ``K + sigma^2 I`` well conditioned (condition number at most
      ``n lam_max / sigma^2_min = 4e10`` at 400 readings, far from the 1e15 where a
      Cholesky factorisation fails), also with duplicate readings.

    Parameters
    ----------
    extent : float
        Diameter of the domain, length units, > 0.
    grid_step : float
        Step of the estimation grid, length units, in (0, extent].
    values : array of shape (n,)
        The readings, field units (n >= 2, not all equal).
    variance_range, noise_range : tuple of 2 floats
        Factors of ``s^2`` for the variance and noise bounds.

    Returns
    -------
    HyperBounds

    Raises
    ------
    ParameterError
        If the readings have no spread (fewer than 2, or all equal): they set no field scale.
    """
    extent = check_positive(extent, "extent", "bounds_for")
    step = check_positive(grid_step, "grid_step", "bounds_for")
    if step > extent:
        raise ParameterError("grid_step", "bounds_for", f"a float in (0, {extent:g}]", grid_step)
    y = check_values(values, np.size(values), "values", "bounds_for")
    s2 = spread(y)
    if not s2 > 0.0:
        raise ParameterError(
            "values", "bounds_for", "readings with a spread (>= 2, not all equal)", y
        )
    v_lo, v_hi = _check_interval(variance_range, "variance_range", "bounds_for")
    n_lo, n_hi = _check_interval(noise_range, "noise_range", "bounds_for")
    return HyperBounds(
        variance=(v_lo * s2, v_hi * s2),
        width=(2.0 * step**2, 2.0 * extent**2),
        noise_variance=(n_lo * s2, n_hi * s2),
    )


@dataclass(frozen=True)
class HyperFit:
    """The outcome of :func:`fit_hyperparameters`.

    Attributes
    ----------
    hyper : Hyperparameters
        The fitted (and fixed) values.
    log_likelihood : float
        Log marginal likelihood of the readings used at ``hyper``, nats.
    n_points : int
        Readings the likelihood was computed on (at most ``max_points``).
    at_bound : tuple of str
        Fitted parameters that ended at a bound (a bound, not the data, set their value).
    evaluations : int
        Likelihood evaluations of every optimiser run, coarse and polish.
    evidence : float
        ``log_likelihood`` less that of the same readings as noise about a constant alone
        (``lam -> 0``, the mean and the noise variance at their maximum-likelihood values
        unless fixed), nats: how much a field with structure explains the readings better
        than no field at all. Near 0 the readings are noise, and the width is not identified.
    """

    hyper: Hyperparameters
    log_likelihood: float
    n_points: int
    at_bound: tuple[str, ...]
    evaluations: int
    evidence: float = math.inf


def fit_hyperparameters(
    points: NDArray[np.float64],
    values: NDArray[np.float64],
    bounds: HyperBounds,
    rng: np.random.Generator,
    *,
    initial: Hyperparameters | None = None,
    fixed: Mapping[str, float] | None = None,
    max_points: int = 400,
    restarts: int = 4,
) -> HyperFit:
    """Maximise the GP log marginal likelihood of the readings (type-II maximum likelihood).

    Parameters
    ----------
    points : array of shape (n, 2)
        Reading locations, length units (n >= 3; duplicates allowed).
    values : array of shape (n,)
        Readings, field units.
    bounds : HyperBounds
        Search box of the free kernel parameters (e.g. from :func:`bounds_for`).
    rng : numpy.random.Generator
        Source of the subsample, the restarts and the coarse subsample (drawn in that
        order); the result is a deterministic function of the inputs and the generator's
        state.
    initial : Hyperparameters, optional
        First start of the optimiser (e.g. the previous fit), moved into ``bounds``; default
        ``lam = s^2 / 2``, ``sigma^2 = s^2 / 10`` from the readings' sample variance ``s^2``
        and ``w`` at the geometric middle of its bounds.
    fixed : mapping of str to float, optional
        Values that are not fitted, by name: ``"variance"``, ``"width"``,
        ``"noise_variance"``, ``"mean"``. They are returned exactly (bounds do not apply to
        them). The mean, unless fixed, is profiled: its GLS value for the fitted kernel.
    max_points : int, default 400
        At most this many readings enter the likelihood (a uniform subsample beyond).
    restarts : int, default 4
        Extra optimiser starts, log-uniform within ``bounds``.

    Returns
    -------
    HyperFit

    Raises
    ------
    ParameterError
        On invalid arguments, fewer than 3 readings, or an unknown name in ``fixed``.
    EstimationError
        If ``K + sigma^2 I`` is not numerically positive definite (only possible with a fixed
        noise variance far below the variance, e.g. with duplicate readings).
    """
    x = check_points(points, "points", OWNER)
    y = check_values(values, x.shape[0], "values", OWNER)
    if x.shape[0] < 3:
        raise ParameterError("points", OWNER, "at least 3 readings", f"{x.shape[0]} readings")
    if not isinstance(bounds, HyperBounds):
        raise ParameterError("bounds", OWNER, "a HyperBounds", bounds)
    if not isinstance(rng, np.random.Generator):
        raise ParameterError("rng", OWNER, "a numpy.random.Generator", rng)
    if initial is not None and not isinstance(initial, Hyperparameters):
        raise ParameterError("initial", OWNER, "a Hyperparameters or None", initial)
    held = check_fixed(fixed, OWNER)
    max_points = check_int(max_points, "max_points", OWNER, minimum=3)
    restarts = check_int(restarts, "restarts", OWNER, minimum=0)

    if x.shape[0] > max_points:
        keep = np.sort(rng.choice(x.shape[0], size=max_points, replace=False))
        x, y = x[keep], y[keep]
    free = tuple(name for name in KERNEL_PARAMETERS if name not in held)
    log_b = bounds.log_bounds(free)
    first = np.clip(_start(initial, y, bounds, free), log_b[:, 0], log_b[:, 1])
    starts = [first, *rng.uniform(log_b[:, 0], log_b[:, 1], size=(restarts, len(free)))]
    problem = coarse = LogObjective(x, y, held, free)
    if x.shape[0] > COARSE_POINTS:
        sub = np.sort(rng.choice(x.shape[0], size=COARSE_POINTS, replace=False))
        coarse = LogObjective(x[sub], y[sub], held, free)
    best, evaluations = multistart(problem, coarse, starts, log_b) if free else (first, 0)
    fitted = dict(zip(KERNEL_PARAMETERS, problem.values(best), strict=True))
    at_bound = []
    for name, t, (lo, hi) in zip(free, best, log_b, strict=True):
        low, high = getattr(bounds, name)
        fitted[name] = min(max(fitted[name], low), high)  # exp(log(bound)) may round past it
        if min(t - lo, hi - t) <= _AT_BOUND:
            at_bound.append(name)
            fitted[name] = low if t - lo <= hi - t else high
    lam, w, s2 = (fitted[name] for name in KERNEL_PARAMETERS)
    result = problem.likelihood(lam, w, s2, held.get("mean"), gradient=False)
    hyper = Hyperparameters(lam, w, s2, mean=result.mean)
    evidence = result.value - _noise_only_log_likelihood(y, held)
    return HyperFit(hyper, result.value, int(x.shape[0]), tuple(at_bound), evaluations, evidence)


def _noise_only_log_likelihood(y: NDArray[np.float64], held: Mapping[str, float]) -> float:
    """Log-likelihood, nats, of readings ``y`` (n,) as ``N(m, sigma^2)`` noise with no field.

    ``m`` and ``sigma^2`` at their maximum-likelihood values (the sample mean, the mean squared
    deviation), or as ``held`` fixes them.
    """
    n = y.shape[0]
    mean = held.get("mean", float(np.mean(y)))
    ss = float(np.sum((y - mean) ** 2))
    s2 = held.get("noise_variance", ss / n)
    if not s2 > 0.0:
        return math.inf  # readings exactly constant: nothing a field could explain better
    return -0.5 * (n * math.log(2.0 * math.pi * s2) + ss / s2)


def check_fixed(fixed: Mapping[str, float] | None, owner: str) -> dict[str, float]:
    """Validate a mapping of parameter names to fixed values; return it as a dict of floats."""
    if fixed is None:
        return {}
    if not isinstance(fixed, Mapping):
        raise ParameterError("fixed", owner, "a mapping of parameter names to floats", fixed)
    out: dict[str, float] = {}
    for name, value in fixed.items():
        if name not in PARAMETERS:
            raise ParameterError(
                "fixed", owner, "keyed by " + ", ".join(repr(p) for p in PARAMETERS), name
            )
        if name == "mean":
            out[name] = _check_mean(value, owner)
        else:
            out[name] = check_positive(value, name, owner)
    return out


def _start(
    initial: Hyperparameters | None,
    y: NDArray[np.float64],
    bounds: HyperBounds,
    free: tuple[str, ...],
) -> NDArray[np.float64]:
    """Log of the first start of the free parameters (not yet moved into the bounds)."""
    if initial is not None:
        guess = initial.as_dict()
    else:
        s2 = spread(y)
        lo, hi = bounds.width
        scale = s2 if s2 > 0.0 else bounds.variance[0]
        guess = {
            "variance": 0.5 * scale,
            "width": math.sqrt(lo * hi),
            "noise_variance": 0.1 * scale,
        }
    return np.log(np.array([guess[name] for name in free], dtype=np.float64))
