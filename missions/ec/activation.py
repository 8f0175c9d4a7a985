"""The exploration weight a(t) as a function of the maximum posterior variance (paper, Example 1)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ecfleet.checks import check_positive
from ecfleet.errors import ParameterError

ACTIVATIONS = ("linear", "power", "smoothstep")


def make_activation(
    name: str, prior_variance: float, power: float = 2.0
) -> Callable[[float], float]:
    """Return ``a(max_variance)``, the exploration weight of Phase I.

    Every shape satisfies the paper's four conditions on ``v = max_x V(x)``:
    continuous, monotonically increasing, ``a(lambda) = 1`` and ``a(0) = 0``
    (``lambda`` is the prior variance ``K(x, x)``).

    Parameters
    ----------
    name : {"linear", "power", "smoothstep"}
        ``linear``: ``a = v / lambda``; ``power``: ``a = (v / lambda) ** power``;
        ``smoothstep``: ``a = 3 s^2 - 2 s^3`` with ``s = v / lambda``.
    prior_variance : float
        ``lambda`` > 0.
    power : float
        Exponent of the ``power`` shape, > 0.

    Returns
    -------
    callable
        ``a(max_variance) -> float`` in [0, 1]; inputs outside [0, lambda] are clipped.
    """
    lam = check_positive(prior_variance, "prior_variance", "make_activation")
    p = check_positive(power, "power", "make_activation")
    if name not in ACTIVATIONS:
        raise ParameterError("activation", "make_activation", f"one of {ACTIVATIONS}", name)
    return Activation(name, lam, p)


@dataclass(frozen=True)
class Activation:
    """``a(max_variance)`` of one shape (see :func:`make_activation`); a plain object, so it pickles."""

    name: str
    prior_variance: float
    power: float

    def __call__(self, max_variance: float) -> float:
        s = float(np.clip(max_variance / self.prior_variance, 0.0, 1.0))
        if self.name == "linear":
            return s
        if self.name == "power":
            return float(s**self.power)
        return s * s * (3.0 - 2.0 * s)  # smoothstep
