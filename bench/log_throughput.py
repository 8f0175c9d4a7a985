"""Mission-log throughput, end to end (method call to bytes on disk): readings/s and grids/s."""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.fleet.gcs.records import Reading
from ecfleet.logs.writer import MissionLog

START = 1_700_000_000_000_000_000


def bench_readings(path: Path, n: int) -> dict[str, float]:
    """Log ``n`` readings (8 vehicles) and close; rate over the whole call-to-disk time."""
    readings = [
        Reading(1 + i % 8, 0.5 * i, 10 * i, 0.01 * i, 1.0 + i % 97, 2.0, -10.0) for i in range(n)
    ]
    t0 = time.perf_counter()
    with MissionLog(path, {"bench": "readings"}, START, queue_size=n + 1) as log:
        for r in readings:
            log.reading(r)
        t_calls = time.perf_counter() - t0
    elapsed = time.perf_counter() - t0
    return {
        "rate": n / elapsed,
        "call_rate": n / t_calls,
        "dropped": log.dropped,
        "bytes": path.stat().st_size,
    }


def bench_grids(path: Path, n: int, rng: np.random.Generator) -> dict[str, float]:
    """Log ``n`` posterior grids with G = 400 points (mean + variance FLOAT32) and close."""
    grid = QuadratureGrid.from_domain(Domain.square(100.0), 5.0)
    assert len(grid) == 400
    mean, var = rng.normal(size=400), rng.uniform(size=400)
    t0 = time.perf_counter()
    with MissionLog(path, {"bench": "grids"}, START, queue_size=n + 1) as log:
        for k in range(n):
            log.estimate(float(k), k, grid, mean + 0.01 * k, var)
    elapsed = time.perf_counter() - t0
    return {"rate": n / elapsed, "dropped": log.dropped, "bytes": path.stat().st_size}


def bench_zero_tail(tmp: Path, n: int, tail_mb: int) -> dict[str, float]:
    """`doctor` and `recover` on a crashed log (``n`` readings) with and without a zero tail.

    A crash after the file grew but before its pages were written leaves zeros; the ratio
    (with tail / without) shows what the tail costs beyond one read of it.
    """
    from ecfleet.logs.integrity import doctor
    from ecfleet.logs.recover import recover

    log = MissionLog(tmp / "crash.mcap", {"bench": "zero-tail"}, START, queue_size=n + 1)
    log.__enter__()
    for i in range(n):
        log.reading(Reading(1, float(i), i, 0.001 * i, 0.0, 0.0, -10.0))
    log.close()
    whole = (tmp / "crash.mcap").read_bytes()
    cut = tmp / "cut.mcap.part"
    cut.write_bytes(whole[: len(whole) - 100])  # no summary: a crashed log
    tailed = tmp / "tailed.mcap.part"
    with tailed.open("wb") as f:
        f.write(cut.read_bytes())
        f.truncate(cut.stat().st_size + tail_mb * 2**20)  # a sparse run of zeros
    times = {}
    for name, path in (("cut", cut), ("tailed", tailed)):
        t0 = time.perf_counter()
        doctor(path)
        t1 = time.perf_counter()
        recover(path, tmp / f"{name}.recovered.mcap")
        times[name] = (t1 - t0, time.perf_counter() - t1)
    return {
        "tail_mb": tail_mb,
        "doctor_s": times["tailed"][0],
        "recover_s": times["tailed"][1],
        "doctor_ratio": times["tailed"][0] / times["cut"][0],
        "recover_ratio": times["tailed"][1] / times["cut"][1],
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--readings", type=int, default=100_000)
    parser.add_argument("--grids", type=int, default=2_000)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--json", action="store_true")
    parser.add_argument(
        "--zero-tail",
        type=int,
        metavar="MB",
        help="only time doctor/recover on a crashed log ending in MB of zeros, against no tail",
    )
    args = parser.parse_args()
    if args.zero_tail is not None:
        with tempfile.TemporaryDirectory() as tmp:
            tail = bench_zero_tail(Path(tmp), args.readings, args.zero_tail)
        print(json.dumps(tail) if args.json else "  ".join(f"{k} {v:.3g}" for k, v in tail.items()))
        return 0
    rng = np.random.default_rng(0)
    runs: dict[str, list[dict[str, float]]] = {"readings": [], "grids": []}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.runs):
            runs["readings"].append(bench_readings(Path(tmp) / f"r{i}.mcap", args.readings))
            runs["grids"].append(bench_grids(Path(tmp) / f"g{i}.mcap", args.grids, rng))
    result = {
        "readings_per_s": statistics.median(r["rate"] for r in runs["readings"]),
        "reading_calls_per_s": statistics.median(r["call_rate"] for r in runs["readings"]),
        "grids_per_s": statistics.median(r["rate"] for r in runs["grids"]),
        "dropped": sum(r["dropped"] for v in runs.values() for r in v),
        "readings": args.readings,
        "grids": args.grids,
        "runs": args.runs,
        "bytes_per_reading": runs["readings"][0]["bytes"] / args.readings,
        "bytes_per_grid": runs["grids"][0]["bytes"] / args.grids,
    }
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"readings  {result['readings_per_s']:>10.0f} msg/s end to end (calls return at "
            f"{result['reading_calls_per_s']:.0f}/s), {result['bytes_per_reading']:.1f} B each on disk"
        )
        print(
            f"grids     {result['grids_per_s']:>10.0f} msg/s end to end (G=400, mean+variance float32), "
            f"{result['bytes_per_grid']:.0f} B each on disk"
        )
        print(f"dropped   {result['dropped']}   (median of {args.runs} runs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
