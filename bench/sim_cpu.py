"""CPU load of `ecfleet sim` for several fleet sizes (from /proc), and the sans-I/O tick cost parked vs flying.

Usage: .venv/bin/python bench/sim_cpu.py [--vehicles 8 64] [--seconds 10] [--speedup 1] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from ecfleet.fleet.mavlink.transport import free_udp_base

# Run by path, Python puts bench/ first on sys.path, where a script name (e.g. logging.py)
# would shadow the standard library for every later import: keep the folder off it.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]


def _cpu_seconds(pid: int) -> float:
    """utime + stime of a process, seconds (Linux /proc)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    ticks = int(fields[11]) + int(fields[12])
    return ticks / os.sysconf("SC_CLK_TCK")


def measure(vehicles: int, seconds: float, speedup: float) -> dict[str, float]:
    """Run the simulator with listeners bound on its ports and return its CPU share over ``seconds``."""
    base = free_udp_base(vehicles, np.random.default_rng())
    listeners = []
    for i in range(vehicles):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", base + i))
        s.setblocking(False)
        listeners.append(s)
    cmd = [
        sys.executable,
        "-m",
        "ecfleet.missions.cli",
        "sim",
        "--vehicles",
        str(vehicles),
        "--base-port",
        str(base),
        "--speedup",
        str(speedup),
        "--seed",
        "0",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        while not proc.stdout.readline().startswith("ready"):
            if proc.poll() is not None:
                raise RuntimeError(proc.stderr.read())
        time.sleep(1.0)  # let start-up work settle
        received = 0
        cpu0, t0 = _cpu_seconds(proc.pid), time.monotonic()
        end = t0 + seconds
        while time.monotonic() < end:
            for s in listeners:
                try:
                    while True:
                        s.recv(2048)
                        received += 1
                except BlockingIOError:
                    pass
            time.sleep(0.01)
        cpu1, t1 = _cpu_seconds(proc.pid), time.monotonic()
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        for s in listeners:
            s.close()
    wall = t1 - t0
    return {
        "vehicles": vehicles,
        "speedup": speedup,
        "seconds": round(wall, 2),
        "cpu_percent_of_one_core": round(100.0 * (cpu1 - cpu0) / wall, 1),
        "datagrams_per_second": round(received / wall, 1),
    }


# Over 60 lines: one measurement loop with its set-up, kept together so the timed part is visible.
def tick_cost(vehicles: int, sim_seconds: float, flying: bool) -> dict[str, float]:
    """CPU seconds the sans-I/O vehicles need per sim second (physics + telemetry encoding, no sockets)."""
    import numpy as np

    from ecfleet.fleet.mavlink.codec import MavlinkCodec, mavlink
    from ecfleet.fleet.sim.simulator import home_of
    from ecfleet.fleet.sim.vehicle import Vehicle
    from ecfleet.missions.run.sim_setup import example_sim_config

    cfg = example_sim_config(n_vehicles=vehicles)
    fleet, codecs = [], []
    for spec, rng in zip(cfg.vehicles, np.random.default_rng(0).spawn(vehicles), strict=True):
        v = Vehicle(
            spec.system_id,
            (spec.start_north, spec.start_east),
            home_of(cfg, spec),
            cfg.limits,
            0.0,
            field=cfg.field,
            noise_std=cfg.noise_std,
            rng=rng,
        )
        fleet.append(v)
        codecs.append(MavlinkCodec(spec.system_id, 1))
    gcs, now, sent = MavlinkCodec(255, 190), 0.0, 0
    parsers = [MavlinkCodec(v.system_id, 1) for v in fleet]

    def command(v: Vehicle, parser: MavlinkCodec, msg: mavlink.MAVLink_message) -> None:
        for m in parser.feed(gcs.encode(msg)):
            v.handle(m, now)

    if flying:
        for v, p in zip(fleet, parsers, strict=True):
            command(
                v,
                p,
                mavlink.MAVLink_command_long_message(v.system_id, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
            )
    t0 = time.process_time()
    for k in range(int(sim_seconds / 0.02)):
        now = (k + 1) * 0.02
        for v, codec, p in zip(fleet, codecs, parsers, strict=True):
            if flying and k % 5 == 0:  # a 10 Hz setpoint stream on a 20 m circle
                a = 0.1 * now + v.system_id
                sp = mavlink.MAVLink_set_position_target_local_ned_message(
                    0,
                    v.system_id,
                    1,
                    1,
                    0x09F8,
                    20 * np.cos(a),
                    20 * np.sin(a),
                    -10.0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                )
                command(v, p, sp)
                if k == 50:
                    command(
                        v,
                        p,
                        mavlink.MAVLink_command_long_message(
                            v.system_id, 1, 176, 0, 129, 6, 0, 0, 0, 0, 0
                        ),
                    )
            for m in v.tick(now):
                codec.encode(m)
                sent += 1
    cpu = time.process_time() - t0
    return {
        "vehicles": vehicles,
        "flying": flying,
        "cpu_s_per_sim_s": round(cpu / sim_seconds, 4),
        "messages_per_sim_s": round(sent / sim_seconds, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicles", type=int, nargs="+", default=[8, 64])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--speedup", type=float, default=1.0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    results = [measure(n, args.seconds, args.speedup) for n in args.vehicles]
    costs = [tick_cost(n, args.seconds, flying) for n in args.vehicles for flying in (False, True)]
    if args.json:
        print(json.dumps({"process": results, "vehicle_ticks": costs}, indent=2))
        return
    for r in results:
        print(
            f"{r['vehicles']:3d} vehicles, speedup {r['speedup']:g}: {r['cpu_percent_of_one_core']:5.1f} % of one core"
            f" over {r['seconds']:.1f} s, {r['datagrams_per_second']:.0f} datagrams/s (parked, whole process)"
        )
    for c in costs:
        state = "flying" if c["flying"] else "parked"
        print(
            f"{c['vehicles']:3d} vehicles {state}: {c['cpu_s_per_sim_s']:.4f} CPU s per sim s for ticks + encoding"
            f" ({c['messages_per_sim_s']:.0f} messages per sim s), sans-I/O"
        )


if __name__ == "__main__":
    main()
