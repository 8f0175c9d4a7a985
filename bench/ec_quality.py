"""EC quality: coverage cost ratio H/H*, Phase II timing and flight distance, per planner x start x estimator.

Runs SEEDS seeds (from --first-seed) of ``ecfleet sweep``'s runs, on a local Dask cluster, for
every combination of planner (paper, maxvar), Phase II start (local, global) and estimator (exact, bounded) on the paper
scenario, and planner x start with the bounded estimator on three more scenarios: a rectangle
with a ramp, a hexagon with one narrow plume near an edge and nothing else, N = 16 on the paper
field; a(t) from the maximum variance over X (``max_variance_over = "domain"``). H/H* is
the final positions' cost on the independent 400x400 fine grid over the best-known cost
(computed once per scenario and cached). "extra dist" is the median over seeds of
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
from typing import Any

from ecfleet.estimation.factory import ESTIMATORS
from ecfleet.missions.ec.planner import PHASE2_STARTS, PLANNERS
from ecfleet.missions.files.config import preset_mission
from ecfleet.missions.run.sweep import SweepJob, job_params, run_sweep, summarize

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


def _spec(scenario: str, planner: str, start: str, estimator: str) -> Any:
    planner_table = {"name": planner, "phase2_start": start, "max_variance_over": "domain"}
    overrides = SCENARIOS[scenario] | {"planner": planner_table, "estimator": {"kind": estimator}}
    return preset_mission("paper", overrides)


def main() -> None:
    from distributed import Client, LocalCluster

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
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    jobs = []
    for combo in combos:
        spec = _spec(*combo)
        jobs += [SweepJob(spec, s, job_params(spec, combo[0])) for s in seeds]
    cluster = LocalCluster(
        n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=None
    )
    with cluster, Client(cluster) as client:
        results = run_sweep(jobs, client)
    by_combo = {c: results[i * args.seeds : (i + 1) * args.seeds] for i, c in enumerate(combos)}
    rows = []
    for (scenario, planner, start, estimator), runs in by_combo.items():
        extra = None
        if start == "global":
            local = by_combo[(scenario, planner, "local", estimator)]
            extra = statistics.median(
                g["distance_travelled"] - b["distance_travelled"]
                for g, b in zip(runs, local, strict=True)
            )
        rows.append(
            {"scenario": scenario, "planner": planner, "start": start, "estimator": estimator}
            | summarize(runs)
            | {"median_extra_distance": extra}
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
