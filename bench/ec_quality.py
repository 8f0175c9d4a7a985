"""EC quality on the paper preset: coverage cost ratio, phase-II iterations and run time per planner.

Runs SEEDS seeds of ``ecfleet simulate --preset paper`` for every planner (and estimator) side by
side and prints median / mean coverage_cost_ratio, the fraction of runs within 1 % of the best-known
cost, median iterations_to_phase2 and median wall time per run (the cached best-known computation
is done once up front and excluded).

    python bench/ec_quality.py [--seeds 20] [--estimator bounded] [--json]
"""

from __future__ import annotations

import os

# As the ecfleet command does: single-threaded BLAS on small matrices (set before numpy loads).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import statistics
import time

import numpy as np

from ecfleet.missions.config import preset_mission, truth_field
from ecfleet.missions.planner import PLANNERS
from ecfleet.missions.reference import best_known
from ecfleet.missions.setup import build_model
from ecfleet.missions.simulate import run_simulation


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--estimator", default="bounded", choices=["exact", "bounded"])
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()

    base = preset_mission("paper")
    model = build_model(base)
    best_known(model.domain, truth_field(base.truth), base.vehicles.count)  # warm the cache

    rows = {}
    for planner in PLANNERS:
        spec = preset_mission("paper", {"planner": {"name": planner}})
        ratios, phase2, walls, totals, reached = [], [], [], [], 0
        for seed in range(args.seeds):
            t0 = time.perf_counter()
            r = run_simulation(spec, np.random.default_rng(seed), estimator_kind=args.estimator)
            walls.append(time.perf_counter() - t0)
            ratios.append(r.coverage_cost_ratio)
            totals.append(r.iterations_total)
            if r.iterations_to_phase2 is not None:
                reached += 1
                phase2.append(r.iterations_to_phase2)
        rows[planner] = {
            "runs": args.seeds,
            "reached_phase2": reached,
            "median_ratio": statistics.median(ratios),
            "mean_ratio": statistics.fmean(ratios),
            "max_ratio": max(ratios),
            "within_1pct": sum(r <= 1.01 for r in ratios) / len(ratios),
            "median_iterations_to_phase2": statistics.median(phase2) if phase2 else None,
            "median_iterations_total": statistics.median(totals),
            "median_wall_s": statistics.median(walls),
        }
    if args.json:
        print(json.dumps({"estimator": args.estimator, "planners": rows}))
        return
    print(f"paper preset, {args.seeds} seeds, estimator={args.estimator}")
    header = (
        f"{'planner':8s} {'phase II':>8s} {'median H/H*':>11s} {'mean H/H*':>9s} {'max H/H*':>8s} "
        f"{'<=1%':>5s} {'med it->II':>10s} {'med it':>6s} {'med wall s':>10s}"
    )
    print(header)
    for name, r in rows.items():
        print(
            f"{name:8s} {r['reached_phase2']:>4d}/{r['runs']:<3d} {r['median_ratio']:11.4f} "
            f"{r['mean_ratio']:9.4f} {r['max_ratio']:8.4f} {r['within_1pct']:5.2f} "
            f"{r['median_iterations_to_phase2']!s:>10s} {r['median_iterations_total']!s:>6s} "
            f"{r['median_wall_s']:10.3f}"
        )
    paper, fast = rows["paper"], rows["maxvar"]
    if paper["median_iterations_to_phase2"] and fast["median_iterations_to_phase2"]:
        print(
            f"maxvar reaches phase II in "
            f"{fast['median_iterations_to_phase2'] / paper['median_iterations_to_phase2']:.2f}x "
            "the paper planner's iterations (median)"
        )


if __name__ == "__main__":
    main()
