"""Time to coverage: the product, a lawnmower survey and GP-UCB coverage, flown under the same kinematics.

For every bench scenario (:mod:`scenarios`) and seed, the product (``ecfleet simulate``), the
lawnmower survey then Lloyd on its map, and the GP-UCB coverage controller (:mod:`peers`), from
the same starts, with the same vehicles, limits and sensor. Per scenario and method: the
median and worst over seeds of the mission time (first EC step to the final formation),
the distance flown and H/H* of the final formation on the true field; for GP-UCB also where
stopping on still vehicles alone would have ended it (time and H/H*). Then the product beside
the lawnmower seed by seed (at equal cost: less time; at equal time: lower cost): when the
product's formation first reaches (and keeps) the lawnmower's final H/H* on that seed, and the
product's H/H* at the lawnmower's mission time. Beside the operator's survey (tracks 1.25
kernel length scales apart) the lawnmower is flown at the spacings of ``--spacings``
(:data:`peers.SPACING_SWEEP`; denser maps finer and flies longer): the lawnmower's time at the
product's H/H* on a seed is the shortest of these surveys whose final H/H* is at or below the
product's, so the comparison at equal cost holds both ways. ``--plot DIR`` draws, one panel
per scenario, the true-field H/H* of the current formation against mission time (every seed,
one colour per method; the other spacings' final formations as crosses) to
``DIR/time_to_coverage.png``.

    python bench/time_to_coverage.py [--seeds 8] [--first-seed 1000] [--workers 2]
                                     [--scenarios paper-n8,plume] [--spacings 0.75,1.5]
                                     [--plot DIR] [--json] [--save FILE]
"""

from __future__ import annotations

import os

# As the ecfleet command does: single-threaded BLAS on small matrices (set before numpy loads).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import json
import math
import statistics
import sys
from pathlib import Path
from typing import Any

import methods
from peers import SPACING_SWEEP, peer
from scenarios import mission

COMPARED = ("product", "lawnmower", "gp-ucb")
_COLOURS = {"product": "tab:blue", "lawnmower": "tab:orange", "gp-ucb": "tab:green"}


def _fmt(pair: tuple[float | None, float | None, int], spec: str) -> str:
    median, worst, _ = pair
    if median is None or worst is None:
        return "- | -"
    return f"{format(median, spec)} | {format(worst, spec)}"


def summarize(rows: list[dict[str, Any]], scenario: str, method: str) -> dict[str, Any]:
    """Median and worst mission time, distance and H/H* of ``method`` on ``scenario``."""
    runs = [r for r in rows if r["scenario"] == scenario and r["method"] == method]
    out: dict[str, Any] = {
        "scenario": scenario,
        "method": method,
        "runs": len(runs),
        "completed": sum(bool(r["completed"]) for r in runs),
        "time_s": methods.median_worst(r["mission_time_s"] for r in runs),
        "distance": methods.median_worst(r["distance_travelled"] for r in runs),
        "ratio": methods.median_worst(r["coverage_cost_ratio"] for r in runs),
    }
    still = [r["first_still"] for r in runs if r.get("first_still")]
    if still:
        out["still_time_s"] = methods.median_worst(s[1] for s in still)
        out["still_ratio"] = methods.median_worst(s[2] for s in still)
    return out


def _ratio_at(curve: list[list[float]], t: float) -> float:
    """H/H* of the formation flown at mission time ``t`` (the last one once the run ended)."""
    value = curve[0][1]
    for time_s, ratio in curve:
        if time_s > t:
            break
        value = ratio
    return value


def _time_to(curve: list[list[float]], target: float) -> float | None:
    """First mission time from which the formation's H/H* stays at or below ``target``."""
    since = None
    for time_s, ratio in curve:
        if ratio <= target:
            since = time_s if since is None else since
        else:
            since = None
    return since


def _is_lawnmower(method: str) -> bool:
    """The operator's survey or one of the spacing sweep's (``lawnmower@S``)."""
    return method == "lawnmower" or method.startswith("lawnmower@")


def _lawnmower_time_at(surveys: list[dict[str, Any]], ratio: float) -> float:
    """The shortest mission time of ``surveys`` (one seed) ending at or below H/H* ``ratio`` (inf: none)."""
    return min(
        (r["mission_time_s"] for r in surveys if r["coverage_cost_ratio"] <= ratio),
        default=math.inf,
    )


def _median_or_none(values: list[float]) -> float | None:
    """The median, None when it is infinite (most runs never got there)."""
    m = statistics.median(values)
    return None if math.isinf(m) else m


def against_lawnmower(rows: list[dict[str, Any]], scenario: str) -> dict[str, Any]:
    """The product beside the lawnmower seed by seed: at equal cost (time), at equal time (cost).

    Per seed: when the product's formation first reached, and kept, the operator's
    lawnmower's final H/H* on that seed (None: never); the product's H/H* at that
    lawnmower's mission time; and the lawnmower's time at the product's final H/H*: the
    shortest survey of every spacing flown on the seed that ends at or below it (None: none
    does). Medians over seeds; a time's median counts a run that never got there as infinite.
    """
    here = [r for r in rows if r["scenario"] == scenario]
    product = {r["seed"]: r for r in here if r["method"] == "product"}
    mower = {r["seed"]: r for r in here if r["method"] == "lawnmower"}
    times, ratios, mower_times = [], [], []
    for seed in sorted(product.keys() & mower.keys()):
        p, m = product[seed], mower[seed]
        if not p.get("curve") or m["mission_time_s"] is None:
            continue
        reached = _time_to(p["curve"], m["coverage_cost_ratio"])
        times.append(math.inf if reached is None else reached)
        ratios.append(_ratio_at(p["curve"], m["mission_time_s"]))
        surveys = [r for r in here if r["seed"] == seed and _is_lawnmower(r["method"])]
        mower_times.append(_lawnmower_time_at(surveys, p["coverage_cost_ratio"]))
    if not times:
        return {}
    return {
        "to_lawnmower_ratio_s": _median_or_none(times),
        "reached": sum(not math.isinf(t) for t in times),
        "ratio_at_lawnmower_time": statistics.median(ratios),
        "lawnmower_at_product_ratio_s": _median_or_none(mower_times),
        "lawnmower_reached": sum(not math.isinf(t) for t in mower_times),
        "seeds": len(times),
    }


def plot(rows: list[dict[str, Any]], names: list[str], out_dir: Path) -> Path:
    """One panel per scenario: H/H* - 1 of the formation against mission time, every run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = min(3, len(names))
    lines = math.ceil(len(names) / cols)
    fig, axes = plt.subplots(lines, cols, figsize=(5 * cols, 3.6 * lines), squeeze=False)
    for ax, name in zip(axes.flat, names, strict=False):
        for method in COMPARED:
            runs = [r for r in rows if r["scenario"] == name and r["method"] == method]
            for k, r in enumerate(runs):
                t = [p[0] for p in r["curve"]]
                excess = [max(p[1] - 1.0, 1e-5) for p in r["curve"]]
                label = method if k == 0 else None
                ax.plot(t, excess, color=_COLOURS[method], lw=0.8, alpha=0.6, label=label)
                ax.plot(t[-1:], excess[-1:], "o", color=_COLOURS[method], ms=3)
        for r in rows:
            if r["scenario"] == name and r["method"].startswith("lawnmower@"):
                excess = max(r["coverage_cost_ratio"] - 1.0, 1e-5)
                ax.plot([r["mission_time_s"]], [excess], "x", color=_COLOURS["lawnmower"], ms=4)
        ax.set_yscale("log")
        ax.set_title(name)
        ax.set_xlabel("mission time, s")
        ax.set_ylabel("H/H* - 1 (true field)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    for ax in axes.flat[len(names) :]:
        ax.set_visible(False)
    fig.tight_layout()
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "time_to_coverage.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main() -> None:
    parser = methods.bench_arguments(__doc__.splitlines()[0])
    parser.add_argument("--plot", metavar="DIR", type=Path)
    parser.add_argument(
        "--spacings",
        default=",".join(f"{s:g}" for s in SPACING_SWEEP),
        help="further lawnmower track spacings, kernel length scales (comma-separated; '' none)",
    )
    args = parser.parse_args()
    names = [n.strip() for n in args.scenarios.split(",") if n.strip()]
    for n in names:
        mission(n)  # unknown names fail here, before any run
    sweep = [f"lawnmower@{s.strip()}" for s in args.spacings.split(",") if s.strip()]
    for m in sweep:
        peer(m)  # and so do spacings that are not numbers
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    head = methods.stamp()  # before the runs: the commit and the load they ran with
    # Every run keeps its curve: the comparison at equal cost and at equal time needs them.
    tasks = [methods.Task(n, s, m, True) for n in names for s in seeds for m in COMPARED]
    tasks += [methods.Task(n, s, m) for n in names for s in seeds for m in sweep]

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
    summaries = [summarize(rows, n, m) for n in names for m in (*COMPARED, *sweep)]
    paired = {n: against_lawnmower(rows, n) for n in names}
    figure = plot(rows, names, args.plot) if args.plot is not None else None
    doc = {"stamp": head, "seeds": seeds, "summaries": summaries, "paired": paired, "rows": rows}
    doc |= {"plot": str(figure)} if figure else {}
    if args.save:
        args.save.write_text(json.dumps(doc))
    if args.json:
        print(json.dumps(doc))
        return
    print(f"{head['command']}  (commit {head['commit']}; {head['machine']})")
    print(f"seeds {seeds[0]}-{seeds[-1]}; median | worst over seeds; H/H* on the true field")
    print(
        "| scenario | method | time s | worst | distance m | worst | H/H* | worst | completed "
        "| GP-UCB stopped when still: time s, H/H* (median) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for s in summaries:
        still = ""
        if "still_time_s" in s:
            still = f"{s['still_time_s'][0]:.1f}, {s['still_ratio'][0]:.4f}"
        print(
            f"| {s['scenario']} | {s['method']} | {_fmt(s['time_s'], '.1f')} "
            f"| {_fmt(s['distance'], '.0f')} | {_fmt(s['ratio'], '.4f')} "
            f"| {s['completed']}/{s['runs']} | {still} |"
        )
    print()
    print(
        "| scenario | product reaches the lawnmower's H/H* at, s (median; seeds that do) "
        "| product's H/H* at the lawnmower's time (median) "
        "| a lawnmower of any spacing flown reaches the product's H/H* at, s (median; seeds) |"
    )
    print("|---|---|---|---|")
    for n in names:
        p = paired[n]
        if not p:
            continue
        reach, mow = p["to_lawnmower_ratio_s"], p["lawnmower_at_product_ratio_s"]
        when = "never (median)" if reach is None else f"{reach:.1f}"
        mowed = "never (median)" if mow is None else f"{mow:.1f}"
        print(
            f"| {n} | {when} ({p['reached']}/{p['seeds']}) | {p['ratio_at_lawnmower_time']:.4f} "
            f"| {mowed} ({p['lawnmower_reached']}/{p['seeds']}) |"
        )
    if figure is not None:
        print(f"plot: {figure}")


if __name__ == "__main__":
    main()
