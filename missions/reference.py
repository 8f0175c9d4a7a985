"""Best-known coverage of a true field: multi-start Lloyd on a fine grid, cached on disk."""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ecfleet.coverage.cost import coverage_cost
from ecfleet.coverage.domain import Domain
from ecfleet.coverage.fields import GaussianBumps
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.coverage.lloyd import best_coverage

FINE_CELLS = 400  # cells along the longer side of the domain's bounding box (>= 200 required)
STARTS = 24
_CACHE_VERSION = 1


@dataclass(frozen=True)
class Reference:
    """The best-known coverage for a (domain, field, N) and the fine grid it was evaluated on."""

    cost: float
    sites: NDArray[np.float64]
    grid: QuadratureGrid
    density: NDArray[np.float64]

    def cost_of(self, positions: NDArray[np.float64]) -> float:
        """True-field coverage cost H of ``positions`` (N, 2) on the fine grid."""
        return coverage_cost(self.grid, self.density, positions)


def cache_dir() -> Path:
    """``$ECFLEET_CACHE_DIR``, else ``$XDG_CACHE_HOME/ecfleet``, else ``~/.cache/ecfleet``."""
    if os.environ.get("ECFLEET_CACHE_DIR"):
        return Path(os.environ["ECFLEET_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "ecfleet"


def fine_grid(domain: Domain, cells: int = FINE_CELLS) -> QuadratureGrid:
    """Cell-centred grid with ``cells`` cells along the longer side of the domain's bounding box."""
    b = domain.bounds
    return QuadratureGrid.from_domain(domain, max(b[2] - b[0], b[3] - b[1]) / cells)


def best_known(
    domain: Domain, field: GaussianBumps, n_agents: int, cells: int = FINE_CELLS
) -> Reference:
    """Best-known true-field coverage for ``n_agents`` agents, computed once and cached.

    The search is multi-start Lloyd (seeded, deterministic) on a fine cell-centred grid;
    the result is cached as JSON keyed by the domain, the field, N and the grid.
    """
    grid = fine_grid(domain, cells)
    density = field(grid.points)
    key = _cache_key(domain, field, n_agents, cells)
    path = cache_dir() / f"best-{key}.json"
    try:
        cached = json.loads(path.read_text())
        sites = np.asarray(cached["sites"], dtype=np.float64)
        return Reference(float(cached["cost"]), sites, grid, density)
    except (OSError, ValueError, KeyError):
        pass
    result = best_coverage(grid, density, n_agents, np.random.default_rng(0), starts=STARTS)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps({"cost": result.cost, "sites": result.sites.tolist()}))
        tmp.replace(path)
    except OSError:
        pass  # a read-only cache only costs recomputation next time
    return Reference(float(result.cost), result.sites, grid, density)


def _cache_key(domain: Domain, field: GaussianBumps, n_agents: int, cells: int) -> str:
    payload = json.dumps(
        {
            "v": _CACHE_VERSION,
            "vertices": np.round(domain.vertices, 12).tolist(),
            "centres": np.round(field.centres, 12).tolist(),
            "amplitudes": np.round(field.amplitudes, 12).tolist(),
            "widths": np.round(field.widths, 12).tolist(),
            "n": n_agents,
            "cells": cells,
            "starts": STARTS,
        },
        sort_keys=True,
    )
    return hashlib.sha256(payload.encode()).hexdigest()[:16]
