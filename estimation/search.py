"""Multi-start L-BFGS-B of the GP log marginal likelihood over the free log-parameters."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import Bounds, minimize

from ecfleet.estimation.likelihood import KERNEL_PARAMETERS, MarginalLikelihood

# Two candidate optima are distinct when some log-parameter differs by more than this (10 %).
_DISTINCT = 0.1

# L-BFGS-B stopping: a relative likelihood change of 1e-9 (1e-6 nats at 1000 nats) or a
# projected gradient of 1e-4 nats per unit of log-parameter; the statistical error of the
# estimate is orders of magnitude larger.
_FTOL, _GTOL, _MAXITER = 1e-9, 1e-4, 200


class LogObjective:
    """The log likelihood of one set of readings as a function of the free log-parameters.

    Parameters
    ----------
    points : array of shape (n, 2)
    values : array of shape (n,)
    held : dict of str to float
        Fixed values by name (kernel parameters and/or ``"mean"``; a mean not held is profiled).
    free : tuple of str
        The kernel parameters optimised, in the order of ``theta`` (their logs).
    """

    def __init__(
        self,
        points: NDArray[np.float64],
        values: NDArray[np.float64],
        held: dict[str, float],
        free: tuple[str, ...],
    ) -> None:
        self.likelihood = MarginalLikelihood(points, values)
        self.mean = held.get("mean")
        self._held = held
        self._index = [KERNEL_PARAMETERS.index(name) for name in free]

    def values(self, theta: NDArray[np.float64]) -> tuple[float, float, float]:
        """``(lam, w, sigma^2)`` with the free ones at ``exp(theta)``."""
        out = [self._held.get(name, 0.0) for name in KERNEL_PARAMETERS]
        for i, t in zip(self._index, theta, strict=True):
            out[i] = math.exp(t)
        return out[0], out[1], out[2]

    def value(self, theta: NDArray[np.float64]) -> float:
        """The log likelihood at ``theta``, nats (no gradient: one Cholesky factorisation)."""
        lam, w, s2 = self.values(theta)
        return self.likelihood(lam, w, s2, self.mean, gradient=False).value

    def __call__(self, theta: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
        """Negative log likelihood and its gradient in the free log-parameters."""
        lam, w, s2 = self.values(theta)
        result = self.likelihood(lam, w, s2, self.mean)
        assert result.gradient is not None
        return -result.value, -result.gradient[self._index]

    def maximise(
        self, start: NDArray[np.float64], log_b: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], float, int]:
        """L-BFGS-B from ``start`` within ``log_b`` (k, 2): optimum, its likelihood, evaluations."""
        res = minimize(
            self,
            start,
            jac=True,
            method="L-BFGS-B",
            bounds=Bounds(log_b[:, 0], log_b[:, 1]),
            options={"ftol": _FTOL, "gtol": _GTOL, "maxiter": _MAXITER},
        )
        return np.clip(res.x, log_b[:, 0], log_b[:, 1]), -float(res.fun), int(res.nfev)


def multistart(
    problem: LogObjective,
    coarse: LogObjective,
    starts: list[NDArray[np.float64]],
    log_b: NDArray[np.float64],
) -> tuple[NDArray[np.float64], int]:
    """The best optimum found (log-parameters, (k,)) and the likelihood evaluations it took.

    L-BFGS-B from every start on ``coarse`` (a subsample of the readings, or ``problem``
    itself). With a subsample, its optima and the starts themselves are ranked by the
    likelihood of all the readings, and the best two that differ by over 10 % in some
    parameter are polished on all of them: a subsample's sparser readings can miss a short
    length scale (or a low noise) that all the readings show, and then none of its optima is
    in the right basin. Measured on 400 readings of fields drawn from the prior with length
    scales of 1 and 1.2 grid steps (the shortest the bounds allow), along tracks and
    scattered, 120 fits: polishing only the subsample's best optimum fell short of the best
    of 11 L-BFGS-B runs on all the readings 4 times (by up to 26 nats); this never did, at
    about twice the cost (two polishes).
    """
    runs = [coarse.maximise(start, log_b) for start in starts]
    evaluations = sum(run[2] for run in runs)
    if coarse is problem:
        return max(runs, key=lambda run: run[1])[0], evaluations
    pool = sorted([run[0] for run in runs] + starts, key=problem.value, reverse=True)
    evaluations += len(pool)
    chosen = [pool[0]]
    chosen += [t for t in pool[1:] if np.abs(t - pool[0]).max() > _DISTINCT][:1]
    polished = [problem.maximise(t, log_b) for t in chosen]
    best = max(polished, key=lambda run: run[1])
    return best[0], evaluations + sum(run[2] for run in polished)
