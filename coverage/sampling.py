"""Random points in a domain, drawn from an injected numpy Generator."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.validation import ParameterError, check_int


def sample_uniform(domain: Domain, n: int, rng: np.random.Generator) -> NDArray[np.float64]:
    """``n`` independent points uniformly distributed on ``domain``.

    Rejection sampling in the bounding box, in vectorised batches sized from the
    acceptance rate (area / box area).

    Parameters
    ----------
    domain : Domain
    n : int
        Number of points (>= 0).
    rng : numpy.random.Generator

    Returns
    -------
    points : array of shape (n, 2)
        Inside the closed domain.
    """
    owner = "sample_uniform"
    if not isinstance(domain, Domain):
        raise ParameterError("domain", owner, "a Domain", domain)
    n = check_int(n, "n", owner, minimum=0)
    if not isinstance(rng, np.random.Generator):
        raise ParameterError("rng", owner, "a numpy.random.Generator", rng)
    lo = np.array(domain.bounds[:2])
    span = np.array(domain.bounds[2:]) - lo
    acceptance = domain.area / float(span[0] * span[1])
    batches: list[NDArray[np.float64]] = []
    have = 0
    while have < n:  # batches, each expected to fill the remainder; rarely more than one
        size = math.ceil((n - have) / acceptance * 1.1) + 8
        candidates = lo + span * rng.random((size, 2))
        accepted = candidates[domain.contains(candidates)]
        batches.append(accepted)
        have += accepted.shape[0]
    if not batches:
        return np.empty((0, 2), dtype=np.float64)
    return np.concatenate(batches)[:n]
