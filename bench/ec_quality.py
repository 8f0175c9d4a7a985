"""EC quality: coverage cost ratio H/H*, Phase II timing and flight distance, per planner x start x estimator.

Runs SEEDS seeds (from --first-seed) of ``run_simulation`` for every combination of planner
(paper, maxvar), Phase II start (local, global) and estimator (exact, bounded) on the paper
scenario, and planner x start with the bounded estimator on three more scenarios: a rectangle
with a ramp, a hexagon with one narrow plume near an edge and nothing else, N = 16 on the paper
field; a(t) from the maximum variance over X (``max_variance_over = "domain"``). H/H* is
the final positions' cost on the independent 400x400 fine grid over the best-known cost
(computed once per scenario up front and cached). "extra dist" is the median over seeds of
(distance flown with the global start) - (with the local start), same seed, planner and
estimator.

    python bench/ec_quality.py [--seeds 30] [--first-seed 1000] [--workers 2] [--quick] [--json]
"""

from __future__ import annotations

import os

# As the ecfleet command does: single-threaded BLAS on small matrices (set before numpy loads).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import itertools
import json
import statistics
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from ecfleet.estimation.factory import ESTIMATORS
from ecfleet.missions.ec.model import build_model
from ecfleet.missions.ec.planner import PHASE2_STARTS, PLANNERS
from ecfleet.missions.ec.reference import best_known
from ecfleet.missions.files.config import preset_mission, truth_field
from ecfleet.missions.run.simulate import run_simulation

_HEXAGON = [[0.5, 1.0], [0.933, 0.75], [0.933, 0.25], [0.5, 0.0], [0.067, 0.25], [0.067, 0.75]]
SCENARIOS: dict[str, dict[str, Any]] = {
    "paper": {},
    "ramp": {
        "domain": {"vertices": [[0.0, 0.0], [1.5, 0.0], [1.5, 1.0], [0.0, 1.0]]},
        "truth": {"bumps": [{"centre": [2.5, 0.5], "amplitude": 12.0, "width": 4.0}]},
    },
    "plume": {
        "domain": {"vertices": _HEXAGON},
        "truth": {"bumps": [{"centre": [0.85, 0.5], "amplitude": 20.0, "width": 0.006}]},
    },
    "n16": {"vehicles": {"count": 16}},
}


def _spec(scenario: str, planner: str, start: str) -> Any:
    planner_table = {"name": planner, "phase2_start": start, "max_variance_over": "domain"}
    overrides = SCENARIOS[scenario] | {"planner": planner_table}
    return preset_mission("paper", overrides)


def _run(job: tuple[str, str, str, str, int]) -> dict[str, Any]:
    scenario, planner, start, estimator, seed = job
    r = run_simulation(
        _spec(scenario, planner, start), np.random.default_rng(seed), estimator_kind=estimator
    )
    return {
        "ratio": r.coverage_cost_ratio,
        "phase2": r.iterations_to_phase2,
        "distance": r.distance_travelled,
    }


def _row(runs: list[dict[str, Any]], local: list[dict[str, Any]] | None) -> dict[str, Any]:
    ratios = [r["ratio"] for r in runs]
    phase2 = [r["phase2"] for r in runs if r["phase2"] is not None]
    extra = None
    if local is not None:
        extra = statistics.median(
            g["distance"] - b["distance"] for g, b in zip(runs, local, strict=True)
        )
    return {
        "runs": len(runs),
        "reached_phase2": len(phase2),
        "median_ratio": statistics.median(ratios),
        "mean_ratio": statistics.fmean(ratios),
        "max_ratio": max(ratios),
        "within_1pct": sum(x <= 1.01 for x in ratios) / len(ratios),
        "median_iterations_to_phase2": statistics.median(phase2) if phase2 else None,
        "median_extra_distance": extra,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=30)
    parser.add_argument("--first-seed", type=int, default=1000)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--quick", action="store_true", help="paper scenario only")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()

    combos = [
        ("paper", p, s, e) for p, s, e in itertools.product(PLANNERS, PHASE2_STARTS, ESTIMATORS)
    ]
    if not args.quick:
        combos += [
            (sc, p, s, "bounded")
            for sc in SCENARIOS
            if sc != "paper"
            for p, s in itertools.product(PLANNERS, PHASE2_STARTS)
        ]
    for scenario in {c[0] for c in combos}:  # warm the best-known cache once per scenario
        spec = _spec(scenario, "paper", "local")
        best_known(build_model(spec).domain, truth_field(spec.truth), spec.vehicles.count)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    jobs = [c + (s,) for c in combos for s in seeds]
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        results = list(pool.map(_run, jobs, chunksize=4))
    by_combo = {c: results[i * args.seeds : (i + 1) * args.seeds] for i, c in enumerate(combos)}
    rows = []
    for (scenario, planner, start, estimator), runs in by_combo.items():
        local = by_combo[(scenario, planner, "local", estimator)] if start == "global" else None
        rows.append(
            {"scenario": scenario, "planner": planner, "start": start, "estimator": estimator}
            | _row(runs, local)
        )
    if args.json:
        print(json.dumps({"seeds": list(seeds), "rows": rows}))
        return
    print(f"seeds {seeds.start}-{seeds.stop - 1}; H/H* on the 400x400 fine grid")
    print(
        "| scenario | planner | start | estimator | phase II | median H/H* | mean | max "
        "| within 1 % | median it. to II | extra dist |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        extra = "" if r["median_extra_distance"] is None else f"{r['median_extra_distance']:+.2f}"
        print(
            f"| {r['scenario']} | {r['planner']} | {r['start']} | {r['estimator']} "
            f"| {r['reached_phase2']}/{r['runs']} | {r['median_ratio']:.4f} | {r['mean_ratio']:.4f} "
            f"| {r['max_ratio']:.4f} | {100 * r['within_1pct']:.0f} % "
            f"| {r['median_iterations_to_phase2']} | {extra} |"
        )


if __name__ == "__main__":
    main()
