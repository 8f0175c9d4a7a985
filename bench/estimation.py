"""Per-iteration update cost of the GP estimators against the paper's literal re-solve, side by side.

Usage: ``python bench/estimation.py [--json] [--repeats R] [--exact-20000] [--survey-only]``

Each EC iteration adds 8 measurements (one per agent) to an estimator that already holds n, on
the paper's 441-point grid (21 x 21 nodes of step 0.05 on the unit square, ``lam = 1``,
``w = 0.02``). The state for n is built in one batch (untimed); then the three methods are
timed in turn within each repeat, so machine load hits them alike:

* ``literal``: :func:`posterior_direct` with all n + 8 points (a full re-solve);
* ``exact``: :meth:`ExactGP.update` with 8 points;
* ``bounded``: :meth:`BoundedGP.update` with 8 points.

One exact/bounded sample is the mean of 8 consecutive updates (so the bounded estimator's
periodic fold of queued downdates is included), the table shows the median over repeats.
``exact`` at n = 20000 needs its 20000 x 20000 factor (3.2 GB, ~10 GB peak while building) and
about a minute to build, so it only runs with ``--exact-20000``; ``literal`` stops at 3200.
On a loaded machine numpy's default multi-threaded BLAS makes small products erratic (threads
wait for descheduled siblings); ``OPENBLAS_NUM_THREADS=1`` gives stable side-by-side numbers.
The script also measures the bounded estimator's error against the exact one on the paper
scenario (see :mod:`ecfleet.estimation.bounded`).

Surveys (``--survey-only`` runs just these): the local estimator's error against the exact one
on the mid-size survey of :mod:`ecfleet.estimation.local` (200 m x 200 m, 5 m cells,
``w = 200 m^2``, 32 vehicles, 30 iterations), the per-iteration update + predict time of
exact, bounded and local there side by side, and the local estimator alone on 1 km x 1 km
(40,000 cells), 200 vehicles, 60 iterations (12,000 readings): CPU seconds per iteration
(first and last 10) and the peak resident memory of a fresh process that only builds and
feeds it.
"""

from __future__ import annotations

import os

# As the ecfleet command does: single-threaded BLAS on small matrices (set before numpy loads).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time

import numpy as np

from ecfleet.coverage.fields import paper_field
from ecfleet.estimation.bounded import ERROR_BOUNDS, BoundedGP
from ecfleet.estimation.direct import posterior_direct
from ecfleet.estimation.exact import ExactGP
from ecfleet.estimation.kernels import SquaredExponential
from ecfleet.estimation.local import ERROR_BOUNDS as LOCAL_BOUNDS
from ecfleet.estimation.local import LocalGP

KERNEL = SquaredExponential(1.0, 0.02)
NOISE = 1e-2
BATCH = 8
STREAK = 8  # consecutive updates per exact/bounded sample
SIZES = (200, 800, 3200, 20000)
LITERAL_MAX = 3200


def unit_grid(step: float = 0.05) -> np.ndarray:
    """Nodes of step ``step`` on the unit square, shape (G, 2), [north, east]."""
    s = np.linspace(0.0, 1.0, round(1 / step) + 1)
    north, east = np.meshgrid(s, s, indexing="ij")
    return np.column_stack([north.ravel(), east.ravel()])


def measurements(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` noisy samples of the paper's field at uniform points of the unit square."""
    x = rng.uniform(0.0, 1.0, (n, 2))
    return x, paper_field()(x) + rng.normal(0.0, np.sqrt(NOISE), n)


def time_streak(est: ExactGP | BoundedGP, batches: list[tuple[np.ndarray, np.ndarray]]) -> float:
    """Mean seconds per update over consecutive 8-point updates."""
    t0 = time.perf_counter()
    for x, y in batches:
        est.update(x, y)
    return (time.perf_counter() - t0) / len(batches)


def time_literal(x: np.ndarray, y: np.ndarray, grid: np.ndarray) -> float:
    """Seconds for one full re-solve with all points."""
    t0 = time.perf_counter()
    posterior_direct(KERNEL, NOISE, x, y, grid)
    return time.perf_counter() - t0


def bench_size(
    n: int, repeats: int, with_exact: bool, rng: np.random.Generator, grid: np.ndarray
) -> dict[str, float]:
    """Median per-update seconds of each method with ``n`` measurements held."""
    x, y = measurements(rng, n)
    new = [[measurements(rng, BATCH) for _ in range(STREAK)] for _ in range(repeats)]
    bounded = BoundedGP(KERNEL, NOISE, grid)
    bounded.update(x, y)
    exact = None
    if with_exact:
        exact = ExactGP(KERNEL, NOISE, grid, capacity=n + BATCH * STREAK * (repeats + 1))
        exact.update(x, y)
    samples: dict[str, list[float]] = {"literal": [], "exact": [], "bounded": []}
    x_lit, y_lit = np.vstack([x, new[0][0][0]]), np.concatenate([y, new[0][0][1]])
    if exact is not None:  # warm-up streaks (first-call allocations), not timed
        time_streak(exact, new[0])
    time_streak(bounded, new[0])
    for r in range(repeats):
        if n <= LITERAL_MAX:
            samples["literal"].append(time_literal(x_lit, y_lit, grid))
        if exact is not None:
            samples["exact"].append(time_streak(exact, new[r]))
        samples["bounded"].append(time_streak(bounded, new[r]))
    return {k: statistics.median(v) for k, v in samples.items() if v}


def accuracy(seeds: int) -> list[dict[str, float]]:
    """Worst bounded-vs-exact grid error on the paper scenario, per documented noise level."""
    grid, field = unit_grid(), paper_field()
    rows = []
    for s2, mean_bound, var_bound in ERROR_BOUNDS:
        worst_mean = worst_var = 0.0
        for seed in range(seeds):
            rng = np.random.default_rng(seed)
            exact, bounded = ExactGP(KERNEL, s2, grid), BoundedGP(KERNEL, s2, grid)
            pos = rng.uniform(0.0, 1.0, (8, 2))
            for _ in range(50):
                step = np.abs(rng.normal(0.1, 0.05, 8))
                theta = rng.uniform(0.0, 2 * np.pi, 8)
                pos = 1.0 - np.abs(
                    1.0
                    - np.abs(pos + step[:, None] * np.column_stack([np.cos(theta), np.sin(theta)]))
                )
                y = field(pos) + rng.normal(0.0, np.sqrt(s2), 8)
                exact.update(pos, y)
                bounded.update(pos, y)
                worst_mean = max(worst_mean, float(np.abs(bounded.mean_ - exact.mean_).max()))
                worst_var = max(worst_var, float(np.abs(bounded.variance_ - exact.variance_).max()))
        rows.append(
            {
                "noise_variance": s2,
                "max_mean_diff": worst_mean,
                "mean_bound": mean_bound,
                "max_var_diff": worst_var,
                "var_bound": var_bound * KERNEL.variance,
            }
        )
    return rows


SURVEY_KERNEL = SquaredExponential(1.0, 200.0)  # length scale 10 m


def survey(
    rng: np.random.Generator, side: float, vehicles: int, iterations: int, step: float = 5.0
) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
    """Cell centres of a ``side`` m square and per-iteration readings of a 20-bump field.

    The vehicles walk a reflected random walk, step lengths ~ N(0.075 side, 0.0375 side)
    (15 m and 7.5 m on the 200 m survey, as the tests).
    """
    c = np.arange(step / 2, side, step)
    north, east = np.meshgrid(c, c, indexing="ij")
    grid = np.column_stack([north.ravel(), east.ravel()])
    centres = rng.uniform(0.0, side, (20, 2))
    amplitude = rng.uniform(2.0, 20.0, 20)
    x = rng.uniform(0.0, side, (vehicles, 2))
    batches = []
    for _ in range(iterations):
        length = np.abs(rng.normal(0.075 * side, 0.0375 * side, vehicles))
        theta = rng.uniform(0.0, 2 * np.pi, vehicles)
        x = side - np.abs(
            side - np.abs(x + length[:, None] * np.column_stack([np.cos(theta), np.sin(theta)]))
        )
        d2 = ((x[:, None, :] - centres[None]) ** 2).sum(axis=-1)
        batches.append((x.copy(), (amplitude * np.exp(-d2 / (side * side / 50))).sum(axis=1)))
    return grid, batches


def survey_accuracy(seeds: int) -> list[dict[str, float]]:
    """Worst local-vs-exact grid error on the mid-size survey, per documented noise level."""
    rows = []
    for s2, mean_bound, var_bound in LOCAL_BOUNDS:
        worst_mean = worst_var = 0.0
        for seed in range(seeds):
            rng = np.random.default_rng(seed)
            grid, batches = survey(rng, 200.0, 32, 30)
            exact, local = ExactGP(SURVEY_KERNEL, s2, grid), LocalGP(SURVEY_KERNEL, s2, grid)
            for x, y in batches:
                y = y + rng.normal(0.0, np.sqrt(s2), len(y))
                exact.update(x, y)
                local.update(x, y)
                worst_mean = max(worst_mean, float(np.abs(local.mean_ - exact.mean_).max()))
                worst_var = max(worst_var, float(np.abs(local.variance_ - exact.variance_).max()))
        rows.append(
            {
                "noise_variance": s2,
                "max_mean_diff": worst_mean,
                "mean_bound": mean_bound,
                "max_var_diff": worst_var,
                "var_bound": var_bound * SURVEY_KERNEL.variance,
            }
        )
    return rows


def survey_times(
    side: float, vehicles: int, iterations: int, kinds: tuple[str, ...]
) -> dict[str, list[float]]:
    """CPU seconds of update + predict (at the vehicles) per iteration of each estimator kind.

    CPU time of this process (single-threaded BLAS), so other work on a shared machine does
    not count; on an idle machine it is the wall time.
    """
    grid, batches = survey(np.random.default_rng(7), side, vehicles, iterations)
    build = {"exact": ExactGP, "bounded": BoundedGP, "local": LocalGP}
    out: dict[str, list[float]] = {}
    for kind in kinds:
        est = build[kind](SURVEY_KERNEL, 0.25, grid)
        seconds = []
        for x, y in batches:
            t0 = time.process_time()
            est.update(x, y)
            est.predict(x)
            seconds.append(time.process_time() - t0)
        out[kind] = seconds
    return out


def survey_1km_child() -> None:
    """In a fresh process: feed LocalGP the 1 km survey; print per-iteration seconds and peak RSS."""
    seconds = survey_times(1000.0, 200, 60, ("local",))["local"]
    peak_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    json.dump({"seconds": seconds, "peak_rss_bytes": 1024 * peak_kib}, sys.stdout)


def survey_1km() -> dict[str, float]:
    """The 1 km / 200 vehicles / 60 iterations case in a subprocess (its own peak memory)."""
    out = subprocess.run(
        [sys.executable, __file__, "--survey-1km-child"], capture_output=True, text=True, check=True
    )
    child = json.loads(out.stdout)
    s = child["seconds"]
    return {
        "cells": 40000,
        "readings": 12000,
        "first10_s_per_iteration": statistics.mean(s[:10]),
        "last10_s_per_iteration": statistics.mean(s[-10:]),
        "max_s_per_iteration": max(s),
        "peak_rss_bytes": child["peak_rss_bytes"],
    }


def surveys(seeds: int) -> dict[str, object]:
    """The survey figures: mid-size accuracy and side-by-side times, and the 1 km case."""
    mid = survey_times(200.0, 32, 30, ("exact", "bounded", "local"))
    per_iteration = {k: statistics.mean(v) for k, v in mid.items()}
    last10 = {k: statistics.mean(v[-10:]) for k, v in mid.items()}
    return {
        "mid_accuracy": survey_accuracy(seeds),
        "mid_s_per_iteration": per_iteration,
        "mid_last10_s_per_iteration": last10,
        "mid_exact_over_local_last10": last10["exact"] / last10["local"],
        "mid_bounded_over_local_last10": last10["bounded"] / last10["local"],
        "km": survey_1km(),
    }


def print_surveys(result: dict[str, object], seeds: int) -> None:
    """The survey figures as text."""
    print(f"local vs exact on the 200 m survey (960 readings, {seeds} seeds): worst grid error")
    for row in result["mid_accuracy"]:  # type: ignore[attr-defined]
        print(
            f"  noise {row['noise_variance']:g}: |mean diff| {row['max_mean_diff']:.2e} "
            f"(bound {row['mean_bound']:g}), |var diff| {row['max_var_diff']:.2e} "
            f"(bound {row['var_bound']:g})"
        )
    mid, last = result["mid_s_per_iteration"], result["mid_last10_s_per_iteration"]
    print("update + predict per iteration on the 200 m survey (CPU ms, mean / last 10):")
    for kind in ("exact", "bounded", "local"):
        print(f"  {kind:8} {1e3 * mid[kind]:8.1f} / {1e3 * last[kind]:8.1f}")  # type: ignore[index]
    print(
        f"  exact / local = {result['mid_exact_over_local_last10']:.2f}, "
        f"bounded / local = {result['mid_bounded_over_local_last10']:.2f} (last 10)"
    )
    km = result["km"]
    print(
        "local on 1 km x 1 km (40000 cells), 200 vehicles, 60 iterations: "
        f"{1e3 * km['first10_s_per_iteration']:.0f} CPU ms per iteration (first 10), "  # type: ignore[index]
        f"{1e3 * km['last10_s_per_iteration']:.0f} ms (last 10), "  # type: ignore[index]
        f"max {1e3 * km['max_s_per_iteration']:.0f} ms; peak RSS "  # type: ignore[index]
        f"{km['peak_rss_bytes'] / 2**20:.0f} MiB"  # type: ignore[index]
    )


# Over 60 lines: a benchmark driver that runs and prints every case side by side in one pass.
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--repeats", type=int, default=9, help="samples per method and n")
    parser.add_argument("--exact-20000", action="store_true", help="also run exact at n = 20000")
    parser.add_argument("--seeds", type=int, default=10, help="seeds of the accuracy scenario")
    parser.add_argument("--survey-only", action="store_true", help="run only the survey cases")
    parser.add_argument("--survey-1km-child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.survey_1km_child:
        survey_1km_child()
        return 0
    if args.survey_only:
        result_surveys = surveys(args.seeds)
        if args.json:
            json.dump(result_surveys, sys.stdout)
            print()
        else:
            print_surveys(result_surveys, args.seeds)
        return 0
    rng = np.random.default_rng(12345)
    grid = unit_grid()
    table = []
    for n in SIZES:
        with_exact = n <= LITERAL_MAX or args.exact_20000
        for method, seconds in bench_size(n, args.repeats, with_exact, rng, grid).items():
            table.append({"method": method, "n": n, "seconds": seconds})
    t = {(row["method"], row["n"]): row["seconds"] for row in table}
    result = {
        "grid_points": int(grid.shape[0]),
        "batch": BATCH,
        "noise_variance": NOISE,
        "repeats": args.repeats,
        "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS", "default"),
        "bounded_rank": BoundedGP(KERNEL, NOISE, grid).rank_,
        "table": table,
        "bounded_flatness": t["bounded", 20000] / t["bounded", 200],
        "exact_speedup_3200": t["literal", 3200] / t["exact", 3200],
        "bounded_speedup_3200": t["literal", 3200] / t["bounded", 3200],
        "exact_20000": "measured" if ("exact", 20000) in t else "skipped (run with --exact-20000)",
        "accuracy": accuracy(args.seeds),
        "surveys": surveys(args.seeds),
    }
    if args.json:
        json.dump(result, sys.stdout)
        print()
        return 0
    print(
        f"update with {BATCH} new measurements, G = {grid.shape[0]}, median of "
        f"{args.repeats} (ms per update; speedup = literal / method at the same n; "
        f"BLAS threads: {result['blas_threads']})"
    )
    print(
        f"{'n':>7} {'literal':>10} {'exact':>10} {'bounded':>10} {'exact x':>9} {'bounded x':>10}"
    )
    for n in SIZES:
        lit, ex, bd = t.get(("literal", n)), t.get(("exact", n)), t[("bounded", n)]
        cells = [f"{1e3 * v:10.3f}" if v is not None else f"{'-':>10}" for v in (lit, ex, bd)]
        sx = f"{lit / ex:9.1f}" if lit and ex else f"{'-':>9}"
        sb = f"{lit / bd:10.1f}" if lit else f"{'-':>10}"
        print(f"{n:>7} {' '.join(cells)} {sx} {sb}")
    print(
        f"bounded flatness t(20000)/t(200) = {result['bounded_flatness']:.2f} "
        f"(rank {result['bounded_rank']}); exact at 20000: {result['exact_20000']}"
    )
    print(
        "bounded vs exact on the paper scenario (400 measurements, "
        f"{args.seeds} seeds): worst grid error"
    )
    for row in result["accuracy"]:
        print(
            f"  noise {row['noise_variance']:g}: |mean diff| {row['max_mean_diff']:.2e} "
            f"(bound {row['mean_bound']:g}), |var diff| {row['max_var_diff']:.2e} "
            f"(bound {row['var_bound']:g})"
        )
    print_surveys(result["surveys"], args.seeds)  # type: ignore[arg-type]
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
