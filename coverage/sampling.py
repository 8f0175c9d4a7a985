"""Points of a domain: uniform random samples (from an injected numpy Generator) and boundary samples."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ecfleet.checks import check_int, check_positive
from ecfleet.coverage.domain import Domain
from ecfleet.coverage.grid import pull_inside
from ecfleet.errors import ParameterError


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
    vertices and the interior split points, edge by edge in the domain's vertex order: the
    outline first, then each hole's ring (a hole's edge is boundary too).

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
    edges = []
    for start in (domain.vertices, *domain.holes):
        end = np.roll(start, -1, axis=0)
        pieces = np.maximum(1, np.ceil(np.linalg.norm(end - start, axis=1) / h - 1e-9))
        edges += [
            a + np.arange(m)[:, None] / m * (b - a)
            for a, b, m in zip(start, end, pieces.astype(int), strict=True)
        ]
    return pull_inside(domain, np.concatenate(edges))  # split points may round off outside


def start_formation(domain: Domain, count: int, spacing: float) -> NDArray[np.float64]:
    """Default start points of a fleet: ``count`` points ``spacing`` apart around the centroid.

    An east-west line through the centroid when it fits inside the domain (the spawn line of a
    fleet set out in a row), otherwise the ``count`` points of a square lattice of side
    ``spacing`` centred on the centroid that are nearest to it among those inside the domain.

    Parameters
    ----------
    domain : Domain
    count : int
        Number of points (>= 1).
    spacing : float
        Distance between neighbouring points (> 0), in the domain's units.

    Returns
    -------
    points : array of shape (count, 2)
        Inside the domain, pairwise at least ``spacing`` apart.

    Raises
    ------
    ParameterError
        If the domain cannot hold ``count`` points ``spacing`` apart on the lattice.
    """
    owner = "start_formation"
    count = check_int(count, "count", owner)
    spacing = check_positive(spacing, "spacing", owner)
    c = domain.centroid
    offsets = spacing * (np.arange(count) - (count - 1) / 2.0)
    line = np.column_stack([np.full(count, c[0]), c[1] + offsets])
    if np.all(domain.contains(line)):
        return line
    lo, hi = np.array(domain.bounds[:2]), np.array(domain.bounds[2:])
    reach = np.ceil(np.max(np.abs(np.concatenate([hi - c, c - lo]))) / spacing)
    k = np.arange(-reach, reach + 1)
    lattice = c + spacing * np.stack(np.meshgrid(k, k, indexing="ij"), axis=-1).reshape(-1, 2)
    inside = lattice[domain.contains(lattice)]
    if inside.shape[0] < count:
        raise ParameterError(
            "count",
            owner,
            f"at most {inside.shape[0]} points {spacing:g} apart in this domain",
            count,
        )
    order = np.lexsort((inside[:, 1], inside[:, 0], np.linalg.norm(inside - c, axis=1)))
    return np.ascontiguousarray(inside[order[:count]], dtype=np.float64)


def sample_separated(
    domain: Domain, n: int, rng: np.random.Generator, spacing: float, attempts: int = 200
) -> NDArray[np.float64]:
    """``n`` uniform random points of ``domain``, each at least ``spacing`` from the others.

    Dart throwing: each point is drawn uniformly until it clears the earlier ones (at most
    ``attempts`` draws per point). ``spacing = 0`` is :func:`sample_uniform`.

    Raises
    ------
    ParameterError
        If a point finds no room in ``attempts`` draws (the domain is too crowded).
    """
    owner = "sample_separated"
    spacing = float(spacing)
    if spacing <= 0.0:
        return sample_uniform(domain, n, rng)
    points: list[NDArray[np.float64]] = []
    for _ in range(check_int(n, "n", owner, minimum=0)):
        for _ in range(attempts):
            p = sample_uniform(domain, 1, rng)[0]
            if all(float(np.hypot(*(p - q))) >= spacing for q in points):
                points.append(p)
                break
        else:
            raise ParameterError("n", owner, f"points that fit {spacing:g} apart in this domain", n)
    return np.array(points, dtype=np.float64).reshape(-1, 2)
