"""The product and its peers as one kind of bench run, run over scenarios x seeds in parallel processes.

A run is (scenario, seed, method); its row holds the figures of
:class:`~ecfleet.missions.ec.core.ECSummary` that every method has: H/H*, mission time,
distance, readings, iterations (and, with ``curve``, the true-field H/H* of the formation
against mission time). The product is :func:`~ecfleet.missions.run.simulate.run_simulation`
exactly as ``ecfleet simulate`` flies the scenario's mission with that seed; the peers are
:mod:`peers`. Runs go to a :class:`concurrent.futures.ProcessPoolExecutor` (spawned workers,
single-threaded BLAS): each run is independent and CPU-bound, and the best-known costs that
score them are computed once per scenario in the parent first, so workers read them from the
disk cache instead of computing the same one at once.
"""

from __future__ import annotations

import os

# Single-threaded BLAS in this process and the spawned workers (set before numpy loads).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import multiprocessing
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from peers import PEERS, peer
from scenarios import mission, scenario_names

from ecfleet.missions.ec.reference import Reference, best_known
from ecfleet.missions.files.config import MissionSpec, truth_field
from ecfleet.missions.run.simulate import run_simulation

__all__ = ["METHODS", "Task", "median_worst", "reference_of", "run_all", "run_task", "stamp"]

METHODS = ("product", *PEERS)
# Seconds between two points of a coverage-against-time curve.
CURVE_PERIOD = 0.5


@dataclass(frozen=True)
class Task:
    """One bench run: ``method`` on ``scenario`` with ``seed``; ``curve`` keeps H/H* over time."""

    scenario: str
    seed: int
    method: str
    curve: bool = False


def reference_of(spec: MissionSpec) -> Reference:
    """The best-known coverage that scores ``spec`` (disk-cached; what the product scores with)."""
    assert spec.truth is not None
    domain = spec.domain()
    return best_known(domain, truth_field(spec.truth), spec.vehicles.count)


def run_task(task: Task) -> dict[str, Any]:
    """Run ``task`` and return its row (JSON values)."""
    spec = mission(task.scenario)
    rng = np.random.default_rng(task.seed)
    start = time.perf_counter()
    times: list[float] = []
    formations: list[NDArray[np.float64]] = []
    if task.method == "product":

        def trace(t: float, x: NDArray[np.float64]) -> None:
            times.append(t)
            formations.append(x.copy())

        s = run_simulation(spec, rng, trace=trace if task.curve else None)
        row: dict[str, Any] = {
            "coverage_cost_ratio": s.coverage_cost_ratio,
            "mission_time_s": s.mission_time_s,
            "distance_travelled": s.distance_travelled,
            "readings": s.readings,
            "iterations": s.iterations_total,
            "iterations_to_phase2": s.iterations_to_phase2,
            "completed": s.completed,
        }
    else:
        r = peer(task.method)(spec, rng)
        row = r.as_dict()
        row.pop("final_positions")
        row.pop("method")
        row |= {"iterations_to_phase2": r.iterations_to_lloyd}
        times, formations = list(r.trace_times), list(r.trace_positions)
    row |= {"scenario": task.scenario, "seed": task.seed, "method": task.method}
    row["wall_s"] = time.perf_counter() - start
    if task.curve:
        row["curve"] = _curve(reference_of(spec), times, formations)
    return row


def _curve(
    ref: Reference, times: Sequence[float], formations: Sequence[NDArray[np.float64]]
) -> list[list[float]]:
    """``[[t, H/H*], ...]`` of the formations, at most one point per :data:`CURVE_PERIOD`."""
    out: list[list[float]] = []
    for k, (t, x) in enumerate(zip(times, formations, strict=True)):
        last = k == len(times) - 1
        if out and t - out[-1][0] < CURVE_PERIOD - 1e-9 and not last:
            continue
        out.append([float(t), ref.cost_of(x) / ref.cost])
    return out


def run_all(
    tasks: Iterable[Task],
    workers: int,
    progress: Callable[[int, int, dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Run ``tasks`` over ``workers`` processes; rows in task order.

    The best-known cost of every scenario is computed (or read from the cache) first, here.
    """
    tasks = list(tasks)
    for name in dict.fromkeys(t.scenario for t in tasks):
        reference_of(mission(name))
    # Larger fleets first: the longest runs start early and the pool drains evenly.
    order = sorted(range(len(tasks)), key=lambda i: -mission(tasks[i].scenario).vehicles.count)
    rows: list[dict[str, Any] | None] = [None] * len(tasks)
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        futures = {pool.submit(run_task, tasks[i]): i for i in order}
        for done, future in enumerate(as_completed(futures), start=1):
            row = future.result()
            rows[futures[future]] = row
            if progress is not None:
                progress(done, len(tasks), row)
    return [r for r in rows if r is not None]


def median_worst(values: Iterable[float | None]) -> tuple[float | None, float | None, int]:
    """Median and largest of the values that are not None, and how many there were."""
    v = [x for x in values if x is not None]
    if not v:
        return None, None, 0
    return statistics.median(v), max(v), len(v)


def stamp() -> dict[str, Any]:
    """What a bench figure is stamped with: the command, the commit, the machine and its load."""
    here = os.path.dirname(os.path.abspath(__file__))
    try:
        commit = subprocess.run(
            ["git", "describe", "--always", "--dirty"],
            cwd=here,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = "unknown"
    return {
        "command": "python " + " ".join(["bench/" + os.path.basename(sys.argv[0]), *sys.argv[1:]]),
        "commit": commit,
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}",
        "load_average": [round(x, 2) for x in os.getloadavg()],
    }


def bench_arguments(description: str) -> argparse.ArgumentParser:
    """The options every scenario benchmark takes: seeds, workers, scenarios, --json, --save."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--first-seed", type=int, default=1000)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--scenarios", default=",".join(scenario_names()))
    parser.add_argument("--json", action="store_true", help="print the JSON document instead")
    parser.add_argument("--save", metavar="FILE", type=Path, help="also write the JSON document")
    return parser
