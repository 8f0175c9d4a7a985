"""Optimal assignment of agents to a set of target sites (least total squared travel)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment

from ecfleet.checks import check_points
from ecfleet.errors import ParameterError


def match_sites(positions: ArrayLike, sites: ArrayLike) -> NDArray[np.intp]:
    """The permutation sending each agent to one site with the least summed squared distance.

    Solves ``min_pi sum_i |x_i - s_pi(i)|^2`` over permutations ``pi`` exactly (Hungarian
    method, :func:`scipy.optimize.linear_sum_assignment`); squared distances favour many
    short moves over one long one.

    Parameters
    ----------
    positions : array_like of shape (N, 2)
        Current agent positions x.
    sites : array_like of shape (N, 2)
        Target sites s, as many as agents.

    Returns
    -------
    perm : int array of shape (N,)
        A permutation of ``range(N)``: agent i goes to ``sites[perm[i]]``.
    """
    owner = "match_sites"
    x = check_points(positions, "positions", owner)
    s = check_points(sites, "sites", owner)
    if s.shape != x.shape:
        raise ParameterError("sites", owner, f"an array of shape {x.shape}", f"shape {s.shape}")
    cost = ((x[:, None, :] - s[None, :, :]) ** 2).sum(axis=-1)
    rows, cols = linear_sum_assignment(cost)
    perm = np.empty(x.shape[0], dtype=np.intp)
    perm[rows] = cols
    return perm
