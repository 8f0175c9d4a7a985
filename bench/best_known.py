"""Best-known coverage: the best-basin search against the 24-start search it replaced and a much longer one.

Per scenario (paper field at N = 8, 16, 32 on the unit square; a narrow plume in a hexagon; one
strong bump and eight weak ones; a 200 m x 20 m strip; a triangle; the two non-convex areas of
the EC quality bench, an L with two holes and a U with one, where the cost is geodesic), on
the 400 x 400 fine grid
of :func:`~ecfleet.missions.ec.reference.fine_grid`, with ``--workers`` threads:

* ``old``: the first version of ``best_known``: ``best_coverage`` with 24 starts from seed 0
  (every start on the grid binned to 2,500 points, the best 3 polished on the fine grid);
* ``new``: ``search_basins`` with ``search_budget(N)``, as ``best_known`` runs it now;
* ``--long``: an independent, much longer search: other seeds, 3 x the most chains (never
  stopping early), twice the patience, an exploration grid with twice the points and twice
  the final descent (about 10 x the work of the new search's longest run);
* ``--scenarios "survey 1 km N=200"``: the paper field scaled to 1 km with N = 200 (the
  200-vehicle survey), old and new only.

Each row gives the cost H*, wall and CPU seconds (CPU of this process: all its threads), the
new search's improvement over the old in %, how many of its chains reached the best basin, and
with ``--long`` the new cost's excess over the long search's (relative). ``--planner`` times the
planner's global Phase II start instead (``best_coverage`` as ``ECPlanner`` calls it, on the
mission's estimation grid and true field, from random positions): its Lloyd iteration relabelling
only the points near moved sites (now) against relabelling every point at every step (before),
alternating, median CPU ms, with identical results asserted.

    python bench/best_known.py [--scenarios NAME ...] [--long] [--workers 2] [--json]
    python bench/best_known.py --planner [--repeats 9]
"""

from __future__ import annotations

import os

# As the ecfleet command does: single-threaded BLAS on small matrices (set before numpy loads).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import statistics
import sys
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

import ecfleet.coverage.lloyd as lloyd_module
from ecfleet.coverage.domain import Domain
from ecfleet.coverage.fields import GaussianBumps, paper_field
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.coverage.lloyd import best_coverage
from ecfleet.coverage.sampling import sample_uniform
from ecfleet.coverage.search import search_basins
from ecfleet.coverage.voronoi import nearest
from ecfleet.missions.ec.reference import fine_grid, search_budget
from ecfleet.missions.files.config import load_mission, preset_mission, truth_field

_HEXAGON = [[0.5, 1.0], [0.933, 0.75], [0.933, 0.25], [0.5, 0.0], [0.067, 0.25], [0.067, 0.75]]
_WEAK = [[0.15, 0.15], [0.5, 0.12], [0.85, 0.2], [0.12, 0.55], [0.88, 0.6], [0.2, 0.88]]
_WEAK += [[0.55, 0.85], [0.85, 0.88]]


def _bumps(centres: list, amplitudes: list, widths: list) -> GaussianBumps:
    return GaussianBumps(np.array(centres, float), np.array(amplitudes, float), np.array(widths))


# name -> (domain, true field, N)
SCENARIOS: dict[str, tuple[Domain, GaussianBumps, int]] = {
    "paper N=8": (Domain.square(), paper_field(), 8),
    "paper N=16": (Domain.square(), paper_field(), 16),
    "paper N=32": (Domain.square(), paper_field(), 32),
    "plume hexagon N=8": (
        Domain.from_vertices(_HEXAGON),
        _bumps([[0.85, 0.5]], [20.0], [0.006]),
        8,
    ),
    "strong+8 weak N=8": (
        Domain.square(),
        _bumps([[0.45, 0.5], *_WEAK], [20.0] + [2.0] * 8, [0.01] + [0.004] * 8),
        8,
    ),
    "strip 200x20 m N=8": (
        Domain.from_vertices([[0, 0], [200, 0], [200, 20], [0, 20]]),
        _bumps([[40, 10], [130, 6], [175, 14]], [10.0, 6.0, 3.0], [300.0, 500.0, 200.0]),
        8,
    ),
    "triangle N=8": (
        Domain.from_vertices([[0, 0], [100, 0], [30, 90]]),
        _bumps([[30, 20], [60, 15], [32, 60]], [8.0, 5.0, 4.0], [200.0, 150.0, 300.0]),
        8,
    ),
}


def _from_mission(name: str) -> tuple[Domain, GaussianBumps, int]:
    """The domain, true field and N of the EC quality bench's scenario ``name``."""
    here = str(Path(__file__).resolve().parent)
    if here not in sys.path:  # the bench's modules, also when this file is loaded by path
        sys.path.insert(0, here)
    from scenarios import mission

    spec = mission(name)
    assert spec.truth is not None
    return spec.domain(), truth_field(spec.truth), spec.vehicles.count


SCENARIOS |= {
    "L two holes N=6 (geodesic)": _from_mission("l-holes"),
    "U one hole N=6 (geodesic)": _from_mission("u-hole"),
}
# The 200-vehicle survey: old and new only (``--scenarios "survey 1 km N=200"``).
SURVEY = {"survey 1 km N=200": (Domain.square(1000.0), paper_field().scaled(1000.0), 200)}


def long_budget(n_agents: int) -> dict[str, int]:
    """The independent search: about 10 x the work of ``search_budget`` at its most."""
    b = search_budget(n_agents)
    chains = 3 * b["max_chains"]
    return b | {
        "min_chains": 8,
        "max_chains": chains,
        "confirm": chains + 1,  # never stop early
        "patience": 2 * b["patience"],
        "explore_points": 2 * b["explore_points"],
        "polished": 8,
        "refine": 10,
    }


def _timed(fn: Callable[[], Any]) -> tuple[Any, float, float]:
    wall, cpu = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - wall, time.process_time() - cpu


def scenario_row(
    name: str, domain: Domain, field: GaussianBumps, n: int, workers: int, long: bool
) -> dict[str, Any]:
    grid = fine_grid(domain)
    mu = field(grid.points)
    # GEOS prepared geometries are not thread-safe (libgeos/geos#825): as best_known does, a
    # non-convex area's search runs in one thread.
    with ThreadPoolExecutor(max_workers=workers if domain.is_convex else 1) as pool:
        old, old_wall, old_cpu = _timed(
            lambda: best_coverage(grid, mu, n, np.random.default_rng(0), starts=24, map_fn=pool.map)
        )
        new, new_wall, new_cpu = _timed(
            lambda: search_basins(
                grid, mu, n, np.random.default_rng(0), **search_budget(n), map_fn=pool.map
            )
        )
        row = {
            "scenario": name,
            "old_cost": old.cost,
            "old_wall_s": old_wall,
            "old_cpu_s": old_cpu,
            "new_cost": new.result.cost,
            "new_wall_s": new_wall,
            "new_cpu_s": new_cpu,
            "improvement_pct": 100.0 * (1.0 - new.result.cost / old.cost),
            "chains": new.chains,
            "hits": new.hits,
        }
        if long:
            ref, long_wall, long_cpu = _timed(
                lambda: search_basins(
                    grid, mu, n, np.random.default_rng(1), **long_budget(n), map_fn=pool.map
                )
            )
            row |= {
                "long_cost": ref.result.cost,
                "long_wall_s": long_wall,
                "long_cpu_s": long_cpu,
                "new_over_long": new.result.cost / ref.result.cost - 1.0,
            }
    return row


def _full_relabel(
    points: np.ndarray, x: np.ndarray, labels: np.ndarray, d2: np.ndarray, moved: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The Lloyd step before: every point relabelled against every site."""
    return nearest(points, x)


def _global_start(spec: Any) -> tuple[int, Callable[[], Any]]:
    """Grid size and a call of ``best_coverage`` as the planner's global Phase II start makes it."""
    domain = spec.domain()
    grid = QuadratureGrid.from_domain(domain, spec.estimator.grid_step)
    mu = truth_field(spec.truth)(grid.points)
    n = spec.vehicles.count
    start = sample_uniform(domain, n, np.random.default_rng(0))

    def call() -> Any:
        return best_coverage(
            grid,
            mu,
            n,
            np.random.default_rng(1),
            starts=spec.planner.global_starts,
            tol=spec.planner.phase2_tolerance / domain.diameter,
            initial=start[None],
        )

    return len(grid), call


def planner_rows(repeats: int) -> list[dict[str, Any]]:
    """The global Phase II start's search on three missions, new and old relabelling."""
    root = Path(__file__).resolve().parent.parent
    missions = {
        "paper preset N=8": preset_mission("paper"),
        "paper preset N=16": preset_mission("paper", {"vehicles": {"count": 16}}),
        "survey 1 km N=200": load_mission(root / "missions/examples/survey-1km.toml"),
    }
    rows = []
    incremental = lloyd_module._relabel
    for name, spec in missions.items():
        points, call = _global_start(spec)
        times: dict[str, list[float]] = {"new": [], "old": []}
        results = {}
        for _ in range(repeats):  # alternate, so a change of load hits both
            for label, relabel in (("new", incremental), ("old", _full_relabel)):
                lloyd_module._relabel = relabel  # type: ignore[assignment]
                results[label], _, cpu = _timed(call)
                times[label].append(1e3 * cpu)
        lloyd_module._relabel = incremental
        assert np.array_equal(results["new"].sites, results["old"].sites)
        new, old = statistics.median(times["new"]), statistics.median(times["old"])
        rows.append({"mission": name, "points": points, "new_ms": new, "old_ms": old})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", choices=[*SCENARIOS, *SURVEY], default=None)
    parser.add_argument("--long", action="store_true", help="add the independent long search")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--planner", action="store_true", help="time the global Phase II start")
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if args.planner:
        rows = planner_rows(args.repeats)
        if args.json:
            print(json.dumps(rows))
            return
        print("| mission | grid points | CPU ms now | CPU ms before | before / now |")
        print("|---|---|---|---|---|")
        for r in rows:
            print(
                f"| {r['mission']} | {r['points']} | {r['new_ms']:.1f} | {r['old_ms']:.1f} "
                f"| {r['old_ms'] / r['new_ms']:.2f} |"
            )
        return
    table = SCENARIOS | SURVEY
    rows = []
    for name in args.scenarios or SCENARIOS:
        long = args.long and name not in SURVEY
        rows.append(scenario_row(name, *table[name], args.workers, long))
        if not args.json:
            print(json.dumps(rows[-1]), flush=True)
    if args.json:
        print(json.dumps(rows))
        return
    print(
        "| scenario | H* old | H* new | better by | chains (best basin) | old s | new s |", end=""
    )
    print(" H* long | new / long - 1 |" if args.long else "")
    print("|---|---|---|---|---|---|---|" + ("---|---|" if args.long else ""))
    for r in rows:
        line = (
            f"| {r['scenario']} | {r['old_cost']:.7g} | {r['new_cost']:.7g} "
            f"| {r['improvement_pct']:.3f} % | {r['chains']} ({r['hits']}) "
            f"| {r['old_wall_s']:.0f} ({r['old_cpu_s']:.0f} CPU) "
            f"| {r['new_wall_s']:.0f} ({r['new_cpu_s']:.0f} CPU) |"
        )
        if "long_cost" in r:
            line += f" {r['long_cost']:.7g} | {r['new_over_long']:+.1e} |"
        print(line)


if __name__ == "__main__":
    main()
