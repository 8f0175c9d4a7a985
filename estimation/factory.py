"""Construct a field estimator by name ("exact" or "bounded"), e.g. from a mission file."""

from __future__ import annotations

from typing import Any

from numpy.typing import NDArray

from ecfleet.coverage.validation import ParameterError
from ecfleet.estimation.base import FieldEstimator
from ecfleet.estimation.bounded import BoundedGP
from ecfleet.estimation.exact import ExactGP
from ecfleet.estimation.kernels import SquaredExponential

ESTIMATORS = ("exact", "bounded")

# Keyword options each kind accepts, beyond kernel, noise_variance and grid.
_OPTIONS = {"exact": ("capacity",), "bounded": ("inducing", "rank_tolerance")}


def make_estimator(
    kind: str, kernel: SquaredExponential, noise_variance: float, grid: NDArray[Any], **options: Any
) -> FieldEstimator:
    """Build the estimator ``kind`` with the given prior, noise and grid.

    Parameters
    ----------
    kind : {"exact", "bounded"}
        ``exact``: :class:`~ecfleet.estimation.exact.ExactGP` (options: ``capacity``).
        ``bounded``: :class:`~ecfleet.estimation.bounded.BoundedGP` (options: ``inducing``,
        ``rank_tolerance``).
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
        If ``kind`` is unknown or an option does not belong to it.
    """
    if not isinstance(kind, str) or kind not in ESTIMATORS:
        raise ParameterError(
            "kind", "make_estimator", "one of " + ", ".join(repr(k) for k in ESTIMATORS), kind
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
    return BoundedGP(kernel, noise_variance, grid, **options)
