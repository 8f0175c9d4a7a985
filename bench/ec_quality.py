"""EC quality: the product against GP-UCB coverage and true-field Lloyd, from the same starts and seeds.

For every bench scenario (:mod:`scenarios`) and seed, the product (``ecfleet simulate`` with the
scenario's minimal mission and that seed), the GP-UCB coverage peer and true-field Lloyd
(:mod:`peers`), all scored on the true field against the best-known cost H*. Per scenario and
method: the median and worst H/H* over seeds, iterations to Phase II (GP-UCB: to plain Lloyd)
and in all (true-field Lloyd: its updates), distance flown and mission time (medians), and on
how many seeds the product's H/H* is below GP-UCB's.

    python bench/ec_quality.py [--seeds 8] [--first-seed 1000] [--workers 2]
                               [--scenarios paper-n8,strip] [--json] [--save FILE]
"""

from __future__ import annotations

import os

# As the ecfleet command does: single-threaded BLAS on small matrices (set before numpy loads).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import json
import sys
from typing import Any

import methods
from scenarios import mission

COMPARED = ("product", "gp-ucb", "true-lloyd")


def _fmt(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def summarize(rows: list[dict[str, Any]], scenario: str) -> list[dict[str, Any]]:
    """One summary per method of ``scenario`` (medians, worst H/H*, product-vs-GP-UCB count)."""
    mine = [r for r in rows if r["scenario"] == scenario]
    by = {
        m: sorted((r for r in mine if r["method"] == m), key=lambda r: r["seed"]) for m in COMPARED
    }
    out = []
    for m, runs in by.items():
        ratio, worst, _ = methods.median_worst(r["coverage_cost_ratio"] for r in runs)
        to_two, _, reached = methods.median_worst(r["iterations_to_phase2"] for r in runs)
        summary: dict[str, Any] = {
            "scenario": scenario,
            "method": m,
            "runs": len(runs),
            "completed": sum(bool(r["completed"]) for r in runs),
            "median_ratio": ratio,
            "worst_ratio": worst,
            "reached_phase2": reached,
            "median_iterations_to_phase2": to_two,
            "median_iterations": methods.median_worst(r["iterations"] for r in runs)[0],
            "median_distance": methods.median_worst(r["distance_travelled"] for r in runs)[0],
            "median_time_s": methods.median_worst(r["mission_time_s"] for r in runs)[0],
        }
        if m == "product":
            pairs = list(zip(runs, by["gp-ucb"], strict=True))
            summary["beats_gp_ucb"] = sum(
                p["coverage_cost_ratio"] < g["coverage_cost_ratio"] for p, g in pairs
            )
        out.append(summary)
    return out


def main() -> None:
    parser = methods.bench_arguments(__doc__.splitlines()[0])
    args = parser.parse_args()
    names = [n.strip() for n in args.scenarios.split(",") if n.strip()]
    for n in names:
        mission(n)  # unknown names fail here, before any run
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    head = methods.stamp()  # before the runs: the commit and the load they ran with
    tasks = [methods.Task(n, s, m) for n in names for s in seeds for m in COMPARED]

    def progress(done: int, total: int, row: dict[str, Any]) -> None:
        print(
            f"\r{done}/{total} runs ({row['scenario']} {row['method']} seed {row['seed']}: "
            f"{row['wall_s']:.0f} s)   ",
            end="",
            file=sys.stderr,
            flush=True,
        )

    rows = methods.run_all(tasks, args.workers, progress)
    print(file=sys.stderr)
    summaries = [s for n in names for s in summarize(rows, n)]
    doc = {"stamp": head, "seeds": seeds, "summaries": summaries, "rows": rows}
    if args.save:
        args.save.write_text(json.dumps(doc))
    if args.json:
        print(json.dumps(doc))
        return
    print(f"{head['command']}  (commit {head['commit']}; {head['machine']})")
    print(
        f"seeds {seeds[0]}-{seeds[-1]}; H/H* of the final formation on the true field (best_known H*)"
    )
    print(
        "| scenario | method | median H/H* | worst | it. to II | it. total | distance m "
        "| time s | completed | product < GP-UCB |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for s in summaries:
        beats = f"{s['beats_gp_ucb']} of {s['runs']}" if "beats_gp_ucb" in s else ""
        to_two = _fmt(s["median_iterations_to_phase2"], "g")
        if s["method"] != "true-lloyd":
            to_two += f" ({s['reached_phase2']}/{s['runs']})"
        print(
            f"| {s['scenario']} | {s['method']} | {_fmt(s['median_ratio'], '.4f')} "
            f"| {_fmt(s['worst_ratio'], '.4f')} | {to_two} | {_fmt(s['median_iterations'], 'g')} "
            f"| {_fmt(s['median_distance'], '.0f')} | {_fmt(s['median_time_s'], '.1f')} "
            f"| {s['completed']}/{s['runs']} | {beats} |"
        )


if __name__ == "__main__":
    main()
