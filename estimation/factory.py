"""Construct a field estimator by name ("exact", "bounded", "local", "switching"), and the rule behind "auto"."""

from __future__ import annotations

from typing import Any

from numpy.typing import NDArray

from ecfleet.coverage.validation import ParameterError, check_int, check_positive
from ecfleet.estimation.base import FieldEstimator
from ecfleet.estimation.bounded import BoundedGP
from ecfleet.estimation.exact import ExactGP
from ecfleet.estimation.kernels import SquaredExponential
from ecfleet.estimation.local import MIN_NOISE_RATIO, LocalGP
from ecfleet.estimation.switching import SwitchingGP

# "auto" is resolved by choose_kind before an estimator is built.
ESTIMATORS = ("auto", "exact", "bounded", "local", "switching")

# Keyword options each kind accepts, beyond kernel, noise_variance and grid.
_OPTIONS = {
    "exact": ("capacity",),
    "bounded": ("inducing", "rank_tolerance"),
    "local": ("step", "radius"),
    "switching": ("switch_at", "step", "radius"),
}

# "auto" keeps the exact posterior while readings x cells stays at or below this: its state
# (the n x G solve, stored at up to twice n) is then <= 0.4 GB and its last update with a
# fleet's batch of b readings costs ~2 b n G <= 4e7 b flops (~0.05 s at b = 32); past it the
# local estimator's per-reading cost and per-area memory win.
AUTO_EXACT_WORK = 20_000_000


def choose_kind(cells: int, readings: int, noise_ratio: float) -> str:
    """The estimator "auto" stands for: ``local`` for large surveys, else ``switching``.

    ``local`` when ``readings * cells > 2e7`` (:data:`AUTO_EXACT_WORK`) and the noise is at
    least :data:`~ecfleet.estimation.local.MIN_NOISE_RATIO` of the prior variance (below it
    the local band is not stable); ``switching`` otherwise: the exact posterior, replaced by
    the local one only if the mission takes more readings than its memory allows.

    Parameters
    ----------
    cells : int
        Grid points (or an upper bound of them), >= 1.
    readings : int
        Most readings the estimator will absorb, >= 0.
    noise_ratio : float
        ``noise_variance / kernel_variance``, > 0.

    Returns
    -------
    str
        ``"switching"`` or ``"local"``.
    """
    cells = check_int(cells, "cells", "choose_kind", minimum=1)
    readings = check_int(readings, "readings", "choose_kind", minimum=0)
    ratio = check_positive(noise_ratio, "noise_ratio", "choose_kind")
    large = readings * cells > AUTO_EXACT_WORK
    return "local" if large and ratio >= MIN_NOISE_RATIO else "switching"


def make_estimator(
    kind: str, kernel: SquaredExponential, noise_variance: float, grid: NDArray[Any], **options: Any
) -> FieldEstimator:
    """Build the estimator ``kind`` with the given prior, noise and grid.

    Parameters
    ----------
    kind : {"exact", "bounded", "local", "switching"}
        ``exact``: :class:`~ecfleet.estimation.exact.ExactGP` (options: ``capacity``).
        ``bounded``: :class:`~ecfleet.estimation.bounded.BoundedGP` (options: ``inducing``,
        ``rank_tolerance``).
        ``local``: :class:`~ecfleet.estimation.local.LocalGP` (options: ``step``, ``radius``).
        ``switching``: :class:`~ecfleet.estimation.switching.SwitchingGP` (options:
        ``switch_at``, required, ``step``, ``radius``).
        ``"auto"`` must be resolved first (:func:`choose_kind`).
    kernel : SquaredExponential
    noise_variance : float
        ``sigma^2`` > 0, field units squared.
    grid : array of shape (G, 2)
    **options
        Passed to the estimator's constructor.

    Returns
    -------
    FieldEstimator

    Raises
    ------
    ParameterError
        If ``kind`` is unknown or "auto", or an option does not belong to it.
    """
    if not isinstance(kind, str) or kind not in _OPTIONS:
        raise ParameterError(
            "kind", "make_estimator", "one of " + ", ".join(repr(k) for k in _OPTIONS), kind
        )
    allowed = _OPTIONS[kind]
    for name in options:
        if name not in allowed:
            raise ParameterError(
                name,
                "make_estimator",
                f"absent (options of {kind!r}: {', '.join(allowed)})",
                options[name],
            )
    if kind == "exact":
        return ExactGP(kernel, noise_variance, grid, **options)
    if kind == "local":
        return LocalGP(kernel, noise_variance, grid, **options)
    if kind == "switching":
        if "switch_at" not in options:
            raise ParameterError("switch_at", "make_estimator", "given for 'switching'", None)
        return SwitchingGP(kernel, noise_variance, grid, **options)
    return BoundedGP(kernel, noise_variance, grid, **options)
