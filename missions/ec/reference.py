"""Best-known coverage of a true field: a best-basin search on a fine grid, cached on disk.

On a non-convex domain the cost and the search are geodesic (shortest in-area distances,
:mod:`~ecfleet.coverage.geodesic`), as the product's coverage is.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import json
import os
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ecfleet.coverage.cost import coverage_cost
from ecfleet.coverage.domain import Domain
from ecfleet.coverage.fields import GaussianBumps
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.coverage.lloyd import MapFn
from ecfleet.coverage.search import search_basins

FINE_CELLS = 400  # cells along the longer side of the domain's bounding box (>= 200 required)
# Version 2: the best-basin search (Lloyd chains with swap moves and a stopping rule) replaced
# 24 Lloyd starts on a 2,500-point binned grid, which ranked the basins wrongly at N >= 16.
_CACHE_VERSION = 2
# Names of this process's temporary cache files (next() on a count is atomic under the GIL).
_TMP_NAMES = itertools.count()


@dataclass(frozen=True)
class Reference:
    """The best-known coverage for a (domain, field, N) and the fine grid it was evaluated on.

    ``chains`` and ``hits`` say how the search went: ``hits`` of its ``chains`` chains
    ended in the best basin (see :class:`~ecfleet.coverage.search.BasinSearch`).
    """

    cost: float
    sites: NDArray[np.float64]
    grid: QuadratureGrid
    density: NDArray[np.float64]
    chains: int = 0
    hits: int = 0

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

    The search is :func:`~ecfleet.coverage.search.search_basins` (seeded, deterministic)
    with the budget of :func:`search_budget`, its chains spread over a pool of worker
    threads; the result is cached as JSON keyed by the domain, the field, N, the grid and
    the search's version, and does not depend on the number of workers.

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
        Called with a one-line message (``"best-known cost: chain 5 (at most 16), 2 without
        improvement"``) after each chain of a computation; never called on a cache hit.
    workers : int, optional
        Worker threads; default one per CPU, 1 computes in the calling thread (always on a
        non-convex domain: its geometry is not safe to share between threads).
    """
    if not domain.is_convex:
        # Its own prepared geometry: the caller may go on using ``domain`` in another thread
        # (the mission runner scores in a worker thread while its loop checks the fence).
        domain = Domain.from_vertices(domain.vertices, holes=domain.holes)
    grid = fine_grid(domain, cells)
    density = field(grid.points)
    key = _cache_key(domain, field, n_agents, cells)
    path = cache_dir() / f"best-{key}.json"
    try:
        cached = json.loads(path.read_text())
        sites = np.asarray(cached["sites"], dtype=np.float64)
        chains, hits = int(cached["chains"]), int(cached["hits"])
        return Reference(float(cached["cost"]), sites, grid, density, chains, hits)
    except (OSError, ValueError, KeyError, TypeError):
        pass
    report = None
    if progress is not None:
        sink = progress

        def report(done: int, total: int, quiet: int) -> None:
            sink(f"best-known cost: chain {done} (at most {total}), {quiet} without improvement")

    threads = (os.cpu_count() or 1) if workers is None else workers
    if not domain.is_convex:
        # The geodesic metric's exact visibility checks share the area's prepared GEOS
        # polygon, and GEOS prepared geometries are not thread-safe (libgeos/geos#825: a
        # segmentation fault under concurrent covers): such a search runs in this thread.
        threads = 1
    with _runner(threads) as map_fn:
        search = search_basins(
            grid,
            density,
            n_agents,
            np.random.default_rng(0),
            **search_budget(n_agents),
            map_fn=map_fn,
            progress=report,
        )
    result = search.result
    record = {"cost": result.cost, "sites": result.sites.tolist()}
    with contextlib.suppress(OSError):  # a read-only cache only costs recomputation next time
        _write_whole(path, json.dumps(record | {"chains": search.chains, "hits": search.hits}))
    return Reference(float(result.cost), result.sites, grid, density, search.chains, search.hits)


def _write_whole(path: Path, text: str) -> None:
    """Write ``path`` through a temporary file of this call's own, renamed over it.

    Processes and threads computing the same reference at once (two ``ecfleet simulate``, a
    sweep's workers, parallel test workers) each rename a whole file of their own: a reader
    sees no file, the old one or a new one, never a mix or a part.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{next(_TMP_NAMES)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def search_budget(n_agents: int) -> dict[str, int]:
    """Keyword arguments of :func:`~ecfleet.coverage.search.search_basins` for N agents.

    About 600 exploration points per agent: at 150 (the 2,500-point grid of the first
    version) the basins of N = 16 ranked otherwise than on the fine grid. The chains stop
    after max(3, N / 4) in a row without improvement: the more sites, the more basins within
    a fraction of a percent of each other. Beyond 64 agents (the 200-vehicle survey) a
    single round of 4 chains keeps the one-off cost to minutes.
    """
    many = n_agents > 64
    return {
        "explore_points": max(10_000, 600 * n_agents),
        "min_chains": 4,
        "max_chains": 4 if many else 16,
        "confirm": max(3, n_agents // 4),
        "patience": 10 if many else 15,
        "polished": 8,
        "refine": 5,
    }


@contextlib.contextmanager
def _runner(workers: int) -> Iterator[MapFn | None]:
    """``Executor.map`` of a pool of ``workers`` threads, or None (the builtin map) for 1.

    Threads, not processes: a chain is large numpy array operations, which release the GIL,
    and threads share the fine grid instead of pickling it to every worker.
    """
    if workers <= 1:
        yield None
        return
    with ThreadPoolExecutor(max_workers=workers) as pool:
        yield pool.map


def _cache_key(domain: Domain, field: GaussianBumps, n_agents: int, cells: int) -> str:
    # Holes enter only when there are some, so a convex domain keeps its key (and its cache).
    holes = {"holes": [np.round(h, 12).tolist() for h in domain.holes]} if domain.holes else {}
    payload = json.dumps(
        holes
        | {
            "v": _CACHE_VERSION,
            "vertices": np.round(domain.vertices, 12).tolist(),
            "centres": np.round(field.centres, 12).tolist(),
            "amplitudes": np.round(field.amplitudes, 12).tolist(),
            "widths": np.round(field.widths, 12).tolist(),
            "n": n_agents,
            "cells": cells,
            "search": search_budget(n_agents),
        },
        sort_keys=True,
    )
    return hashlib.sha256(payload.encode()).hexdigest()[:16]
