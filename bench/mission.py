"""The demo scenario over MAVLink at several speed-ups: achieved sim/wall ratio, controller CPU, late setpoints.

For each speed-up, `ecfleet sim` (8 vehicles, the paper example) runs in one process and
`ecfleet mission run` in another, for the first ITERATIONS EC iterations (then land), side by
side in one run. Reported per speed-up: the mission's sim-time / wall-time ratio (log
duration over wall time), controller CPU seconds per EC iteration and per wall second, the
simulator's CPU per wall second, and the fraction of late setpoints.

    python bench/mission.py [--speedups 1 10 20 50] [--iterations 12] [--vehicles 8] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ecfleet.fleet.mavlink.transport import free_udp_base
from ecfleet.logs.reader import MissionLogReader
from ecfleet.missions.examples import example_path

CLI = [sys.executable, "-m", "ecfleet.missions.cli"]


def _cpu_of(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


# Over 60 lines: start both processes, fly, measure CPU of each and read the log, in one place.
def run_one(speedup: float, iterations: int, vehicles: int, workdir: Path) -> dict:
    base = free_udp_base(vehicles, np.random.default_rng())
    text = example_path("paper.toml").read_text()
    text = text.replace("count = 8", f"count = {vehicles}").replace(
        "base_port = 14540", f"base_port = {base}"
    )
    text = text.replace("max_iterations = 600", f"max_iterations = {iterations}")
    mission = workdir / f"mission-{speedup:g}.toml"
    mission.write_text(text)
    with open(workdir / f"sim-{speedup:g}.log", "wb") as sim_log:
        sim = subprocess.Popen(
            CLI + ["sim", "--config", str(mission), "--speedup", str(speedup), "--seed", "1"],
            stdout=sim_log,
            stderr=subprocess.STDOUT,
        )
        try:
            deadline = time.monotonic() + 30
            while "ready" not in (workdir / f"sim-{speedup:g}.log").read_text():
                if time.monotonic() > deadline or sim.poll() is not None:
                    raise RuntimeError("simulator did not start")
                time.sleep(0.05)
            sim_cpu0 = _cpu_of(sim.pid)
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            proc = subprocess.run(
                CLI
                + [
                    "mission",
                    "run",
                    str(mission),
                    "--speedup",
                    str(speedup),
                    "--out",
                    str(workdir / f"out-{speedup:g}"),
                    "--json",
                    "--quiet",
                ],
                capture_output=True,
                text=True,
                check=False,
            )
            wall = time.perf_counter() - t0
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            sim_cpu = _cpu_of(sim.pid) - sim_cpu0
        finally:
            sim.send_signal(signal.SIGINT)
            sim.wait(10)
    if not proc.stdout.strip():
        return {
            "speedup": speedup,
            "failed": proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else "no output",
            "wall_s": wall,
        }
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    ctl_cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    with MissionLogReader(summary["log_path"]) as reader:
        st = reader.summary.statistics
        sim_seconds = (st.message_end_time - st.message_start_time) / 1e9
    its = max(1, summary["iterations_total"])
    return {
        "speedup": speedup,
        "iterations": summary["iterations_total"],
        "wall_s": wall,
        "achieved_ratio": sim_seconds / wall,
        "controller_cpu_per_iteration_s": ctl_cpu / its,
        "controller_cpu_fraction": ctl_cpu / wall,
        "sim_cpu_fraction": sim_cpu / wall,
        "late_setpoint_fraction": summary["late_setpoint_fraction"],
        "vehicles_lost": summary["vehicles_lost"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--speedups", type=float, nargs="+", default=[1.0, 10.0, 20.0, 50.0])
    parser.add_argument("--iterations", type=int, default=12)
    parser.add_argument("--vehicles", type=int, default=8)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rows = [run_one(s, args.iterations, args.vehicles, Path(tmp)) for s in args.speedups]
    if args.json:
        print(json.dumps({"vehicles": args.vehicles, "rows": rows}))
        return
    print(
        f"{args.vehicles} vehicles, paper example, first {args.iterations} EC iterations then land"
    )
    print(
        f"{'speed-up':>8s} {'achieved':>8s} {'wall s':>7s} {'ctl CPU/it s':>12s} "
        f"{'ctl CPU':>7s} {'sim CPU':>7s} {'late sp':>8s} {'lost':>5s}"
    )
    for r in rows:
        if "failed" in r:
            print(f"{r['speedup']:8g}  mission failed after {r['wall_s']:.1f} s: {r['failed']}")
            continue
        print(
            f"{r['speedup']:8g} {r['achieved_ratio']:8.2f} {r['wall_s']:7.1f} "
            f"{r['controller_cpu_per_iteration_s']:12.3f} "
            f"{100 * r['controller_cpu_fraction']:6.0f}% {100 * r['sim_cpu_fraction']:6.0f}% "
            f"{100 * r['late_setpoint_fraction']:7.2f}% {len(r['vehicles_lost']):5d}"
        )


if __name__ == "__main__":
    main()
