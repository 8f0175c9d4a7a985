"""Construct a field estimator by name ("exact", "bounded", "local", "switching"), and the rule behind "auto"."""

from __future__ import annotations

from typing import Any

from numpy.typing import NDArray

from ecfleet.errors import ParameterError
from ecfleet.estimation.base import FieldEstimator
from ecfleet.estimation.bounded import BoundedGP
from ecfleet.estimation.exact import ExactGP
from ecfleet.estimation.kernels import SquaredExponential
from ecfleet.estimation.local import LocalGP
from ecfleet.estimation.switching import SwitchingGP

# "auto" is "switching" (the mission sets its switch point from its memory and work limits).
ESTIMATORS = ("auto", "exact", "bounded", "local", "switching")

# Keyword options each kind accepts, beyond kernel, noise_variance and grid.
_OPTIONS = {
    "exact": ("capacity",),
    "bounded": ("inducing", "rank_tolerance"),
    "local": ("step", "radius"),
    "switching": ("switch_at", "step", "radius"),
}

# A switching estimator keeps the exact posterior while readings x cells stays at or below
# this: its state (the n x G solve, stored at up to twice n) is then <= 0.4 GB and the grid
# part of an update with a batch of b readings costs ~2 b n G <= 4e7 b flops (~0.05 s at
# b = 32); past it the local estimator's per-reading cost and per-area memory win.
AUTO_EXACT_WORK = 20_000_000
# ... and while n^2 b, the Cholesky extension of one planning round's batch of b readings,
# stays at or below this (~0.2 s a round).
EXACT_ROUND_WORK = 4_000_000_000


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
        ``"auto"`` must be resolved first (it stands for ``switching``).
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
