"""Best-known coverage of a true field: multi-start Lloyd on a fine grid, cached on disk."""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ecfleet.coverage.cost import coverage_cost
from ecfleet.coverage.domain import Domain
from ecfleet.coverage.fields import GaussianBumps
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.coverage.lloyd import MapFn, best_coverage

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


# Over 60 lines: a long docstring and the cache read / compute / write sequence kept in one place.
def best_known(
    domain: Domain,
    field: GaussianBumps,
    n_agents: int,
    cells: int = FINE_CELLS,
    *,
    progress: Callable[[str], None] | None = None,
    workers: int | None = None,
) -> Reference:
    """Best-known true-field coverage for ``n_agents`` agents, computed once and cached.

    The search is multi-start Lloyd (seeded, deterministic) on a fine cell-centred grid,
    its runs spread over a pool of worker threads; the result is cached as JSON keyed by
    the domain, the field, N and the grid, and does not depend on the number of workers.

    Parameters
    ----------
    domain : Domain
    field : GaussianBumps
        The true field mu.
    n_agents : int
        N.
    cells : int
        Fine-grid cells along the longer side of the bounding box.
    progress : callable, optional
        Called with a one-line message (``"best-known cost: Lloyd run 5/27"``) after each
        run of a computation; never called on a cache hit.
    workers : int, optional
        Worker threads; default one per CPU, 1 computes in the calling thread.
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
    report = None
    if progress is not None:
        sink = progress

        def report(done: int, total: int) -> None:
            sink(f"best-known cost: Lloyd run {done}/{total}")

    with _runner(os.cpu_count() or 1 if workers is None else workers) as map_fn:
        result = best_coverage(
            grid,
            density,
            n_agents,
            np.random.default_rng(0),
            starts=STARTS,
            map_fn=map_fn,
            progress=report,
        )
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps({"cost": result.cost, "sites": result.sites.tolist()}))
        tmp.replace(path)
    except OSError:
        pass  # a read-only cache only costs recomputation next time
    return Reference(float(result.cost), result.sites, grid, density)


@contextmanager
def _runner(workers: int) -> Iterator[MapFn | None]:
    """``Executor.map`` of a pool of ``workers`` threads, or None (the builtin map) for 1.

    Threads, not processes: a Lloyd run is large numpy array operations, which release the
    GIL, and threads share the fine grid instead of pickling it to every worker.
    """
    if workers <= 1:
        yield None
        return
    with ThreadPoolExecutor(max_workers=workers) as pool:
        yield pool.map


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
