"""Missions through lossy links: completion, H/H*, vehicles dropped and command retries per loss rate.

Every run flies the shipped paper example (8 vehicles) against the simulator in one process,
over in-memory links on virtual time (deterministic for its seed; the figures do not depend
on the machine's load), with ``ecfleet sim --loss P`` applied to what the vehicles send and,
independently, to what they receive. Per run: completed, H/H*, EC iterations, vehicles
dropped, not-down vehicles, command retransmissions, datagrams dropped; then one summary line
per loss rate, and the check that at 20 % every run completes with a median H/H* within 2 %
of the loss-free median.

    python bench/loss.py [--seeds 5] [--vehicles 8] [--losses 0 0.2 0.4] [--workers 1] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from ecfleet.fleet.mavlink.transport import Faults
from ecfleet.missions.ec.reference import best_known
from ecfleet.missions.examples import example_path
from ecfleet.missions.files.config import load_mission
from ecfleet.missions.run.inmemory import fly_in_memory
from ecfleet.missions.run.outcome import abort_reason

FIRST_SEED = 3000  # never used in development


def run_one(seed: int, loss: float, vehicles: int, workdir: str) -> dict[str, Any]:
    """Fly one mission; return its row."""
    spec = load_mission(example_path("paper.toml"), {"vehicles": {"count": vehicles}})
    wall = time.perf_counter()
    flight = fly_in_memory(
        spec,
        Path(workdir) / f"loss{loss:g}-seed{seed}",
        seed,
        faults=Faults(loss=loss),
        reference=best_known,
    )
    s = flight.summary
    return {
        "seed": seed,
        "loss": loss,
        "completed": bool(s["completed"]) and flight.error is None,
        "ratio": s["coverage_cost_ratio"],
        "iterations": s["iterations_total"],
        "dropped": s["vehicles_lost"],
        "not_down": s["vehicles_not_down"],
        "retries": flight.retries,
        "datagrams_dropped": flight.sent["dropped"] + flight.received["dropped"],
        "error": None if flight.error is None else abort_reason(flight.error),
        "wall_s": time.perf_counter() - wall,
    }


def _median(values: list[float]) -> float:
    return statistics.median(values) if values else float("nan")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--vehicles", type=int, default=8)
    p.add_argument("--losses", type=float, nargs="+", default=[0.0, 0.2, 0.4])
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--json", action="store_true", help="one JSON object per run, then the summary")
    args = p.parse_args()
    seeds = range(FIRST_SEED, FIRST_SEED + args.seeds)
    jobs = [(seed, loss) for loss in args.losses for seed in seeds]
    with tempfile.TemporaryDirectory() as tmp, ProcessPoolExecutor(args.workers) as pool:
        futures = [pool.submit(run_one, s, loss, args.vehicles, tmp) for s, loss in jobs]
        rows = []
        for future in futures:
            row = future.result()
            rows.append(row)
            if args.json:
                print(json.dumps(row), flush=True)
            else:
                ratio = "   -  " if row["ratio"] is None else f"{row['ratio']:.4f}"
                print(
                    f"loss {row['loss']:4.2f} seed {row['seed']}: "
                    f"{'completed' if row['completed'] else 'stopped  '} H/H* {ratio} "
                    f"it {row['iterations']:3d} dropped {row['dropped']} not down "
                    f"{row['not_down']} retries {row['retries']:3d} datagrams lost "
                    f"{row['datagrams_dropped']:6d} ({row['wall_s']:.0f} s)"
                    + (f" -- {row['error']}" if row["error"] else ""),
                    flush=True,
                )
    summary = _summarise(rows, args.losses)
    print(json.dumps(summary) if args.json else summary["line"])
    return 0 if summary["ok"] else 1


def _summarise(rows: list[dict[str, Any]], losses: list[float]) -> dict[str, Any]:
    per: dict[float, dict[str, Any]] = {}
    for loss in losses:
        mine = [r for r in rows if r["loss"] == loss]
        ratios = [r["ratio"] for r in mine if r["completed"] and r["ratio"] is not None]
        per[loss] = {
            "completed": sum(r["completed"] for r in mine),
            "runs": len(mine),
            "median_ratio": _median(ratios),
            "dropped": sum(len(r["dropped"]) for r in mine),
            "not_down": sum(len(r["not_down"]) for r in mine),
            "median_retries": _median([r["retries"] for r in mine]),
        }
    base = per.get(0.0, {}).get("median_ratio", float("nan"))
    at20 = per.get(0.2)
    ok = (
        at20 is not None
        and at20["completed"] == at20["runs"]
        and abs(at20["median_ratio"] / base - 1.0) <= 0.02
    )
    parts = [
        f"loss {loss:g}: {v['completed']}/{v['runs']} complete, median H/H* "
        f"{v['median_ratio']:.4f}, {v['dropped']} dropped, {v['not_down']} not down, "
        f"median retries {v['median_retries']:g}"
        for loss, v in per.items()
    ]
    verdict = "OK" if ok else "NOT MET"
    line = "; ".join(parts) + f" -- 20 % within 2 % of the loss-free median: {verdict}"
    return {"per_loss": {str(k): v for k, v in per.items()}, "ok": ok, "line": line}


if __name__ == "__main__":
    raise SystemExit(main())
