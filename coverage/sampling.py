"""Points of a domain: uniform random samples (from an injected numpy Generator) and boundary samples."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.grid import pull_inside
from ecfleet.coverage.validation import ParameterError, check_int, check_positive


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


def boundary_points(domain: Domain, spacing: float) -> NDArray[np.float64]:
    """Points along the boundary of ``domain``, every vertex included, at most ``spacing`` apart.

    Each edge is split into ``ceil(length / spacing)`` equal pieces; the points are the
    vertices and the interior split points, edge by edge in the domain's vertex order.

    Parameters
    ----------
    domain : Domain
    spacing : float
        Largest distance between consecutive points along an edge (> 0).

    Returns
    -------
    points : array of shape (P, 2)
        On the closed boundary (``domain.contains`` is True for each).
    """
    owner = "boundary_points"
    if not isinstance(domain, Domain):
        raise ParameterError("domain", owner, "a Domain", domain)
    h = check_positive(spacing, "spacing", owner)
    start = domain.vertices
    end = np.roll(start, -1, axis=0)
    pieces = np.maximum(1, np.ceil(np.linalg.norm(end - start, axis=1) / h - 1e-9)).astype(int)
    edges = [
        a + np.arange(m)[:, None] / m * (b - a) for a, b, m in zip(start, end, pieces, strict=True)
    ]
    return pull_inside(domain, np.concatenate(edges))  # split points may round off outside
