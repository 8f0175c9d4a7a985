"""Learned hyper-parameters: fit time and recovery on fields drawn from the GP prior, side by side.

Usage: ``python bench/hyper.py [--draws 25] [--repeats 9] [--json]``

* Fit time: :func:`fit_hyperparameters` (default ``max_points = 400``, ``restarts = 4``) on
  readings along 8 straight tracks of setting A, n = 100 ... 2000 readings (above 400 the fit
  uses a subsample of 400): median and fastest CPU seconds, median wall seconds, over
  ``--repeats`` fields (the fastest is the best guide to an idle core).
* Recovery: for each setting (those of ``tests/test_estimation_hyper.py``) and
  each way of taking the readings (8 straight tracks, or uniformly scattered), ``--draws``
  fields drawn from the prior with known parameters, 400 readings each, bounds from
  :func:`bounds_for` (the domain's diameter, the setting's grid step, the readings); per
  parameter the median over draws of the relative error ``|fit / true - 1|`` (the mean's
  error in prior standard deviations, ``|m_fit - m| / sqrt(lam)``), the fraction of draws
  above 0.25, and the median fit time.
* Schedule: a :class:`LearningGP` (exact) fed 2,000 readings in batches of 8 on a 1,600-cell
  grid against a plain exact estimator with the true prior: total CPU seconds, fits and
  rebuilds.
* Dense mean: ``predict_mean`` on a 10,000-point lattice (a grid 5x finer than the
  estimation grid, 200 m x 200 m) at n = 2,000 readings, per estimator kind, against
  ``predict`` on 500 of the points (scaled to 10,000).

Single-threaded BLAS, as the ecfleet command runs. The header stamps the commit, the machine
and its load (the figures are CPU time of this process; wall time on a shared machine is
longer).
"""

from __future__ import annotations

import os

# As the ecfleet command does: single-threaded BLAS on small matrices (set before numpy loads).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import functools
import json
import math
import platform
import statistics
import subprocess
import sys
import time
from typing import Any

import numpy as np

from ecfleet.estimation.factory import make_estimator
from ecfleet.estimation.hyper import Hyperparameters, bounds_for, fit_hyperparameters
from ecfleet.estimation.learning import LearningGP
from ecfleet.estimation.prior import sample_readings, track_points

# name: (domain size north x east, true prior, grid step); length scale sqrt(w / 2).
SETTINGS: dict[str, tuple[tuple[float, float], Hyperparameters, float]] = {
    "A 100 m, l 5 m, noise 0.1 lam": ((100.0, 100.0), Hyperparameters(1.0, 50.0, 0.1, 0.0), 2.5),
    "B 300x200 m, l 10 m, mean 10": ((300.0, 200.0), Hyperparameters(4.0, 200.0, 0.4, 10.0), 5.0),
    "C unit square, l 0.05": ((1.0, 1.0), Hyperparameters(1.0, 0.005, 0.01, 2.0), 0.025),
    "D 300 m, noise 0.25 lam": ((300.0, 300.0), Hyperparameters(2.0, 200.0, 0.5, -3.0), 5.0),
}
NAMES = ("variance", "width", "noise_variance", "mean")


def readings(
    size: tuple[float, float], truth: Hyperparameters, n: int, how: str, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """``n`` readings of a field drawn from ``truth``, along tracks or scattered."""
    if how == "tracks":
        x = track_points(size, n, rng)
    else:
        x = rng.uniform((0.0, 0.0), size, (n, 2))
    return x, sample_readings(truth, x, rng)


def errors(fit: Hyperparameters, truth: Hyperparameters) -> list[float]:
    """Relative errors of the kernel parameters; the mean's in prior standard deviations."""
    kernel = [abs(getattr(fit, k) / getattr(truth, k) - 1.0) for k in NAMES[:3]]
    return [*kernel, abs(fit.mean - truth.mean) / math.sqrt(truth.variance)]


def timed_fit(x: np.ndarray, y: np.ndarray, step: float, extent: float, seed: int) -> tuple:
    """The fit of ``y`` at ``x`` and its CPU and wall seconds."""
    bounds = bounds_for(extent, step, y)
    cpu, wall = time.process_time(), time.perf_counter()
    fit = fit_hyperparameters(x, y, bounds, np.random.default_rng(seed))
    return fit, time.process_time() - cpu, time.perf_counter() - wall


def fit_times(repeats: int) -> list[dict[str, Any]]:
    """Median CPU and wall seconds of a fit against the readings given."""
    size, truth, step = SETTINGS["A 100 m, l 5 m, noise 0.1 lam"]
    rows = []
    for n in (100, 200, 400, 1000, 2000):
        cpu, wall = [], []
        for r in range(repeats):
            x, y = readings(size, truth, n, "tracks", np.random.default_rng([1, n, r]))
            _, c, w = timed_fit(x, y, step, math.hypot(*size), r)
            cpu.append(c)
            wall.append(w)
        rows.append(
            {
                "n": n,
                "cpu_s": statistics.median(cpu),
                "cpu_min_s": min(cpu),
                "wall_s": statistics.median(wall),
            }
        )
    return rows


def recovery(draws: int) -> list[dict[str, Any]]:
    """Per setting and way of reading: median errors, share above 25 %, median fit time."""
    rows = []
    for s, (name, (size, truth, step)) in enumerate(SETTINGS.items()):
        for how in ("tracks", "scattered"):
            errs, cpu = [], []
            for d in range(draws):
                x, y = readings(size, truth, 400, how, np.random.default_rng([2, s, d]))
                fit, c, _ = timed_fit(x, y, step, math.hypot(*size), d)
                errs.append(errors(fit.hyper, truth))
                cpu.append(c)
            e = np.array(errs)
            rows.append(
                {
                    "setting": name,
                    "readings": how,
                    "median_error": dict(zip(NAMES, np.median(e, axis=0).tolist(), strict=True)),
                    "above_25pc": dict(zip(NAMES, (e > 0.25).mean(axis=0).tolist(), strict=True)),
                    "cpu_s": statistics.median(cpu),
                }
            )
    return rows


def schedule() -> dict[str, Any]:
    """LearningGP (exact) against ExactGP with the true prior, 2,000 readings in batches of 8."""
    size, truth, step = (200.0, 200.0), Hyperparameters(2.0, 200.0, 0.5, 3.0), 5.0
    cells = np.arange(step / 2, size[0], step)
    north, east = np.meshgrid(cells, cells, indexing="ij")
    grid = np.column_stack([north.ravel(), east.ravel()])
    rng = np.random.default_rng(3)
    x, y = readings(size, truth, 2000, "tracks", rng)
    order = rng.permutation(2000)  # readings arrive from every track at once
    x, y = x[order], y[order]
    initial = Hyperparameters(1.0, 800.0, 1.0)
    bounds = functools.partial(bounds_for, math.hypot(*size), step)
    learning = LearningGP("exact", grid, initial, bounds, np.random.default_rng(4))
    plain = make_estimator("exact", truth.kernel, truth.noise_variance, grid)
    out: dict[str, Any] = {}
    for name, est, offset in (("learning", learning, 0.0), ("plain", plain, truth.mean)):
        cpu = time.process_time()
        for i in range(0, 2000, 8):
            est.update(x[i : i + 8], y[i : i + 8] - offset)
        out[f"{name}_cpu_s"] = time.process_time() - cpu
    out["fits"] = len(learning.history_)
    out["rebuilds"] = sum(bool(r.changed) for r in learning.history_)
    out["final"] = learning.hyper_.as_dict()
    out["truth"] = truth.as_dict()
    return out


def dense_mean() -> list[dict[str, Any]]:
    """predict_mean on a 100 x 100 lattice at n = 2,000 against predict, per kind."""
    side, step = 200.0, 5.0
    cells = np.arange(step / 2, side, step)
    north, east = np.meshgrid(cells, cells, indexing="ij")
    grid = np.column_stack([north.ravel(), east.ravel()])
    fine = np.arange(step / 10, side, step / 5)[::2]  # 100 per axis
    north, east = np.meshgrid(fine, fine, indexing="ij")
    lattice = np.column_stack([north.ravel(), east.ravel()])
    truth = Hyperparameters(2.0, 200.0, 0.5)
    rng = np.random.default_rng(5)
    x, y = readings((side, side), truth, 2000, "tracks", rng)
    rows = []
    for kind in ("exact", "bounded", "local"):
        est = make_estimator(kind, truth.kernel, truth.noise_variance, grid)
        est.update(x, y)
        est.predict_mean(lattice[:1])  # the solve cached after an update, once
        cpu = time.process_time()
        mean = est.predict_mean(lattice)
        t_mean = time.process_time() - cpu
        cpu = time.process_time()
        both = est.predict(lattice[::20])[0]
        t_predict = (time.process_time() - cpu) * 20
        diff = float(np.abs(both - mean[::20]).max())
        rows.append({"kind": kind, "predict_mean_s": t_mean, "predict_s": t_predict, "diff": diff})
    return rows


def stamp() -> dict[str, Any]:
    """Commit, machine and load of this run."""
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = "unknown"
    return {
        "command": " ".join(["python", *sys.argv]),
        "commit": commit,
        "machine": f"{platform.machine()} {platform.processor() or platform.system()}, "
        f"{os.cpu_count()} cores",
        "load_average": os.getloadavg(),
        "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS", "default"),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--draws", type=int, default=25, help="fields per recovery setting")
    parser.add_argument("--repeats", type=int, default=9, help="fits per timed size")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    result = {
        "stamp": stamp(),
        "fit_time": fit_times(args.repeats),
        "recovery": recovery(args.draws),
        "schedule": schedule(),
        "dense_mean": dense_mean(),
    }
    result["stamp"]["load_average_end"] = os.getloadavg()
    if args.json:
        json.dump(result, sys.stdout)
        print()
        return 0
    st = result["stamp"]
    print(
        f"{st['command']} at {st['commit']} on {st['machine']}, BLAS threads {st['blas_threads']}"
    )
    print(
        f"load average {st['load_average'][0]:.1f} at start, {st['load_average_end'][0]:.1f} at end"
    )
    print(
        f"fit time (setting A, 8 tracks; above 400 readings a subsample of 400), "
        f"{args.repeats} fields: median (fastest)"
    )
    for row in result["fit_time"]:
        print(
            f"  n = {row['n']:5d}: {1e3 * row['cpu_s']:6.0f} ({1e3 * row['cpu_min_s']:4.0f}) ms "
            f"CPU, {1e3 * row['wall_s']:6.0f} ms wall"
        )
    print(
        f"recovery, {args.draws} fields per row, 400 readings: median |error| "
        "(share of fields above 0.25)   fit CPU"
    )
    print(f"  {'setting':32} {'readings':9} " + " ".join(f"{n:>15}" for n in NAMES))
    for row in result["recovery"]:
        cells = " ".join(
            f"{row['median_error'][n]:7.3f} ({row['above_25pc'][n]:4.2f})" for n in NAMES
        )
        print(f"  {row['setting']:32} {row['readings']:9} {cells} {1e3 * row['cpu_s']:6.0f} ms")
    sc = result["schedule"]
    print(
        f"LearningGP(exact), 2000 readings in batches of 8 on 1600 cells: {sc['learning_cpu_s']:.1f} s "
        f"CPU against {sc['plain_cpu_s']:.1f} s for ExactGP with the true prior; "
        f"{sc['fits']} fits, {sc['rebuilds']} rebuilds"
    )
    fin, tru = sc["final"], sc["truth"]
    print("  final " + ", ".join(f"{n} {fin[n]:.3g} (true {tru[n]:.3g})" for n in NAMES))
    print("predict_mean on a 100 x 100 lattice at n = 2000 (CPU), against predict (scaled):")
    for row in result["dense_mean"]:
        print(
            f"  {row['kind']:8} {1e3 * row['predict_mean_s']:8.1f} ms, predict "
            f"{1e3 * row['predict_s']:9.0f} ms, max |diff| {row['diff']:.1e}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
