"""Argument checks at the boundary of the pure packages: one message shape, :class:`ParameterError`."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ecfleet.errors import ParameterError

__all__ = ["check_int", "check_nonnegative", "check_points", "check_positive", "check_values"]


def check_positive(value: Any, parameter: str, owner: str) -> float:
    """Return ``value`` as a float, or raise if it is not a finite number > 0."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ParameterError(parameter, owner, "a float > 0", value)
    if not math.isfinite(value) or value <= 0:
        raise ParameterError(parameter, owner, "a float > 0", value)
    return float(value)


def check_nonnegative(value: Any, parameter: str, owner: str) -> float:
    """Return ``value`` as a float, or raise if it is not a finite number >= 0."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ParameterError(parameter, owner, "a float >= 0", value)
    if not math.isfinite(value) or value < 0:
        raise ParameterError(parameter, owner, "a float >= 0", value)
    return float(value)


def check_int(value: Any, parameter: str, owner: str, minimum: int = 1) -> int:
    """Return ``value`` as an int, or raise if it is not an integer >= ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ParameterError(parameter, owner, f"an int >= {minimum}", value)
    return int(value)


def check_points(
    value: Any, parameter: str, owner: str, allow_empty: bool = False
) -> NDArray[np.float64]:
    """Return ``value`` as a finite float array of shape (n, 2), or raise.

    A single point of shape (2,) is accepted and returned as shape (1, 2).
    """
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParameterError(parameter, owner, "an array of shape (n, 2)", value) from None
    if arr.ndim == 1 and arr.shape[0] == 2:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ParameterError(parameter, owner, "an array of shape (n, 2)", f"shape {arr.shape}")
    if not allow_empty and arr.shape[0] == 0:
        raise ParameterError(parameter, owner, "a non-empty array of shape (n, 2)", "0 points")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(parameter, owner, "finite (no NaN or inf)", "non-finite values")
    return arr


def check_values(value: Any, n: int, parameter: str, owner: str) -> NDArray[np.float64]:
    """Return ``value`` as a finite float array of shape (n,), or raise."""
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ParameterError(parameter, owner, f"an array of shape ({n},)", value) from None
    if arr.shape[0] != n:
        raise ParameterError(parameter, owner, f"an array of shape ({n},)", f"shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(parameter, owner, "finite (no NaN or inf)", "non-finite values")
    return arr
