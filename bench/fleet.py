"""Fleet link load: N simulated vehicles in a separate process, the Fleet streaming 20 Hz setpoints.

For each fleet size the simulator (FleetSimulator) runs in a child process at
speed-up 1; this process binds the fleet's ports, arms every vehicle, takes off,
switches to OFFBOARD and then, during a measurement window, streams setpoints
at 20 Hz while re-targeting every vehicle once a second (as a planner would).
Reported per size: CPU use of each side (% of one core, from getrusage and
/proc/<pid>/stat; the fleet side includes its setpoint stream process), the fraction of late
setpoints (more than 1.5 periods after the previous one to the same vehicle), and message
rates in and out.

Run: ``.venv/bin/python bench/fleet.py [--sizes 8 32 64] [--window 12] [--json]``
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import math
import multiprocessing as mp
import os
import resource
import sys
import time
from multiprocessing.connection import Connection

import numpy as np

from ecfleet.fleet.gcs.child_setpoints import ChildSetpoints
from ecfleet.fleet.gcs.link import Fleet, FleetConfig, VehicleEndpoint
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.sim.config import SimConfig, VehicleSpec
from ecfleet.missions.run.sim_setup import example_sim_config
from ecfleet.records import Setpoint

TICKS = os.sysconf("SC_CLK_TCK")


def _sim_config(n: int, base_port: int) -> SimConfig:
    """The shipped example's simulator (origin, field, limits) with ``n`` vehicles 3 m apart.

    The vehicles are set here rather than through the mission file, whose own checks
    (estimator memory for that many vehicles) have nothing to do with the link.
    """
    base = example_sim_config(n_vehicles=1, base_port=base_port)
    spawn = base.vehicles[0]
    vehicles = tuple(
        VehicleSpec(
            i + 1, base_port + i, spawn.start_north, spawn.start_east + 3.0 * (i - (n - 1) / 2)
        )
        for i in range(n)
    )
    return dataclasses.replace(base, vehicles=vehicles)


def _run_simulator(n: int, base_port: int, seed: int, conn: Connection) -> None:
    """Child process: fly the simulator until the parent says stop (or closes the pipe)."""
    from ecfleet.fleet.sim.simulator import FleetSimulator

    async def main() -> None:
        clock = ScaledClock(1.0)
        async with FleetSimulator(
            _sim_config(n, base_port), clock=clock, rng=np.random.default_rng(seed)
        ) as sim:
            await sim.wait_ready(timeout=30.0)
            conn.send("ready")
            await asyncio.to_thread(conn.recv)  # until the parent says stop

    asyncio.run(main())


def _proc_cpu(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` (Linux /proc)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS


def _fleet_cpu(fleet: Fleet) -> float:
    """CPU seconds of this process and of the fleet link's setpoint stream process, if any."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    driver = fleet.setpoints
    process = driver.process if isinstance(driver, ChildSetpoints) else None
    stream = _proc_cpu(process.pid) if process is not None and process.pid else 0.0
    return r.ru_utime + r.ru_stime + stream


async def _gather(coros: list) -> int:
    """Run all, return how many failed (the bench reports failures instead of stopping)."""
    results = await asyncio.gather(*coros, return_exceptions=True)
    failed = [r for r in results if isinstance(r, BaseException)]
    for r in failed[:3]:
        print(f"  warning: {type(r).__name__}: {r}", file=sys.stderr)
    return len(failed)


# Over 60 lines: one scripted flight whose phases are timed together; split, they would not share state.
async def _fly(n: int, base_port: int, window: float, seed: int) -> dict:
    cfg = _sim_config(n, base_port)
    clock = ScaledClock(1.0)
    rng = np.random.default_rng(seed)
    fc = FleetConfig(
        tuple(VehicleEndpoint(v.system_id, cfg.host, v.port) for v in cfg.vehicles),
        cfg.origin,
        setpoint_rate_hz=20.0,
    )
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_run_simulator, args=(n, base_port, seed, child), daemon=False)
    async with Fleet(fc, clock) as fleet:
        proc.start()
        try:
            await fleet.wait_connected(timeout=60.0)
            ids = fleet.vehicle_ids
            failed = await _gather([fleet.arm(v) for v in ids])
            failed += await _gather([fleet.takeoff(v, 2.5) for v in ids])
            alt = {v: 5.0 + 0.25 * i for i, v in enumerate(ids)}
            failed += await _gather(
                [
                    fleet.start_offboard(
                        Setpoint(v, fleet.telemetry(v).north, fleet.telemetry(v).east, -alt[v])
                    )
                    for v in ids
                ]
            )
            s0, cpu0, sim0, t0 = (
                _snapshot(fleet),
                _fleet_cpu(fleet),
                _proc_cpu(proc.pid),
                time.monotonic(),
            )
            end = t0 + window
            while time.monotonic() < end:
                for v in ids:
                    n_, e_ = rng.uniform(0.0, 100.0, size=2)
                    fleet.set_target(Setpoint(v, float(n_), float(e_), -alt[v]))
                await clock.sleep(1.0)
            s1, cpu1, sim1, t1 = (
                _snapshot(fleet),
                _fleet_cpu(fleet),
                _proc_cpu(proc.pid),
                time.monotonic(),
            )
            offboard = sum(fleet.state(v).mode == "OFFBOARD" for v in ids)
        finally:
            parent.send("stop")
            await asyncio.to_thread(proc.join, 20.0)
            if proc.is_alive():
                proc.terminate()
    dt = t1 - t0
    sent = s1["sent"] - s0["sent"]
    return {
        "vehicles": n,
        "window_s": round(dt, 2),
        "offboard_at_end": offboard,
        "setup_failures": failed,
        "fleet_cpu_pct": round(100.0 * (cpu1 - cpu0) / dt, 1),
        "sim_cpu_pct": round(100.0 * (sim1 - sim0) / dt, 1),
        "setpoints_per_s": round(sent / dt, 1),
        "late_fraction": round((s1["late"] - s0["late"]) / sent, 4) if sent else math.nan,
        "max_send_gap_s": round(s1["max_gap"], 3),
        "msgs_in_per_s": round((s1["in"] - s0["in"]) / dt, 1),
        "msgs_out_per_s": round((s1["out"] - s0["out"]) / dt, 1),
        "msgs_in_per_vehicle_s": round((s1["in"] - s0["in"]) / dt / n, 1),
        "bad_frames": s1["bad"],
    }


def _snapshot(fleet: Fleet) -> dict:
    s = fleet.stats
    return {
        "sent": s.setpoints_sent,
        "late": s.late_setpoints,
        "in": s.messages_in,
        "out": s.messages_out,
        "bad": s.bad_frames,
        "max_gap": s.max_send_gap,
    }


COLUMNS = [
    ("vehicles", "N"),
    ("fleet_cpu_pct", "fleet CPU %"),
    ("sim_cpu_pct", "sim CPU %"),
    ("setpoints_per_s", "setpoints/s"),
    ("late_fraction", "late frac"),
    ("max_send_gap_s", "max gap s"),
    ("msgs_in_per_s", "in msg/s"),
    ("msgs_out_per_s", "out msg/s"),
    ("offboard_at_end", "offboard"),
]


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print a table (or JSON)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[8, 32, 64])
    parser.add_argument("--window", type=float, default=12.0, help="measurement window, s")
    parser.add_argument("--base-port", type=int, default=24540)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    rows = []
    for n in args.sizes:
        rows.append(asyncio.run(_fly(n, args.base_port, args.window, args.seed)))
        if not args.json:
            print(f"  measured N={n}", file=sys.stderr)
    if args.json:
        print(
            json.dumps(
                {"cpus": os.cpu_count(), "speedup": 1.0, "rate_hz": 20.0, "rows": rows}, indent=2
            )
        )
        return 0
    print(f"fleet link load, speed-up 1, 20 Hz setpoints, {os.cpu_count()} CPUs")
    print("  ".join(f"{h:>11}" for _, h in COLUMNS))
    for r in rows:
        print("  ".join(f"{r[k]:>11}" for k, _ in COLUMNS))
    return 0


if __name__ == "__main__":
    sys.exit(main())
