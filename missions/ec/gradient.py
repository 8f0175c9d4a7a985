"""Gradient of a field sampled on the domain's grid, by finite differences that stay inside the domain."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ecfleet.coverage.grid import QuadratureGrid


def grid_gradient(grid: QuadratureGrid, values: NDArray[np.float64]) -> NDArray[np.float64]:
    """Finite-difference gradient of ``values`` on the grid's lattice, shape (rows, cols, 2).

    Central differences where both neighbours lie in the domain, one-sided where only
    one does, zero where neither does. Component 0 is d/d(column 0), component 1 is
    d/d(column 1). Because only points of the domain enter, the gradient near the
    boundary describes the field inside the domain, not its continuation outside.
    """
    lattice = grid.to_lattice(values, fill=np.nan)
    out = np.zeros(lattice.shape + (2,))
    for axis in (0, 1):
        fwd = np.full(lattice.shape, np.nan)
        bwd = np.full(lattice.shape, np.nan)
        lead = [slice(None)] * 2
        lag = [slice(None)] * 2
        lead[axis], lag[axis] = slice(1, None), slice(None, -1)
        diff = lattice[tuple(lead)] - lattice[tuple(lag)]
        fwd[tuple(lag)] = diff  # f(i+1) - f(i) stored at i
        bwd[tuple(lead)] = diff  # f(i) - f(i-1) stored at i
        both = np.isfinite(fwd) & np.isfinite(bwd)
        comp = np.where(
            both,
            0.5 * (fwd + bwd),
            np.where(np.isfinite(fwd), fwd, np.where(np.isfinite(bwd), bwd, 0.0)),
        )
        out[..., axis] = comp / grid.step
    return out


def gradient_at(
    grid: QuadratureGrid, gradient: NDArray[np.float64], points: NDArray[np.float64]
) -> NDArray[np.float64]:
    """The lattice gradient (rows, cols, 2) at the cells containing ``points`` (n, 2); shape (n, 2)."""
    idx = np.floor((points - grid.origin) / grid.step).astype(np.int64)
    idx[:, 0] = np.clip(idx[:, 0], 0, grid.shape[0] - 1)
    idx[:, 1] = np.clip(idx[:, 1], 0, grid.shape[1] - 1)
    return gradient[idx[:, 0], idx[:, 1]]
