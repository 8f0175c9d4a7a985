"""CPU load of `ecfleet sim` for several fleet sizes (from /proc), and the sans-I/O tick cost parked vs flying.

The simulator runs with ``--gcs-port 0`` (the main link only) and one listener socket per vehicle.
``--ground-station-rates`` makes each listener send, before the measurement, the
SET_MESSAGE_INTERVAL commands the ground station sends on connecting (ATTITUDE, VFR_HUD, ALTITUDE,
SYSTEM_TIME, GPS_RAW_INT, MISSION_CURRENT and GLOBAL_POSITION_INT off, LOCAL_POSITION_NED at
10 Hz). Each sans-I/O tick cost is the least of ``--repeat`` runs (the machine is shared: the
least disturbed run is the closest to the cost itself). ``--compare OLD.json`` (an earlier
``--json`` output) adds the ratios old / new.

Usage: .venv/bin/python bench/sim_cpu.py [--vehicles 8 64] [--seconds 10] [--speedup 1]
    [--ground-station-rates] [--repeat 3] [--compare OLD.json] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ecfleet.fleet.mavlink.codec import MavlinkCodec, mavlink
from ecfleet.fleet.mavlink.transport import free_udp_base
from ecfleet.missions.examples import example_path

# Run by path, Python puts bench/ first on sys.path, where a script name (e.g. logging.py)
# would shadow the standard library for every later import: keep the folder off it.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

M = mavlink
# What the ground station asks of every vehicle on connecting: message id -> interval, us (-1 off).
GROUND_STATION_RATES = {
    M.MAVLINK_MSG_ID_ATTITUDE: -1,
    M.MAVLINK_MSG_ID_VFR_HUD: -1,
    M.MAVLINK_MSG_ID_ALTITUDE: -1,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: -1,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: -1,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: -1,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: -1,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 100_000,
}


def _cpu_seconds(pid: int) -> float:
    """utime + stime of a process, seconds (Linux /proc)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    ticks = int(fields[11]) + int(fields[12])
    return ticks / os.sysconf("SC_CLK_TCK")


def _mission_file(folder: Path) -> Path:
    """The paper example with the local estimator, which the mission reader accepts at any fleet size.

    (The exact estimator's memory check refuses 100 vehicles; the simulator never builds it.)
    """
    text = example_path("paper.toml").read_text()
    path = folder / "sim_cpu.toml"
    path.write_text(text.replace('kind = "exact"', 'kind = "local"'))
    return path


def _drain(listeners: list[socket.socket]) -> tuple[int, list[tuple[str, int] | None]]:
    """Datagrams read from every listener, and the address each one last heard from."""
    received, sources = 0, []
    for s in listeners:
        source = None
        try:
            while True:
                _, source = s.recvfrom(2048)
                received += 1
        except BlockingIOError:
            pass
        sources.append(source)
    return received, sources


def _send_ground_station_rates(listeners: list[socket.socket]) -> None:
    """From each listener, SET_MESSAGE_INTERVAL of :data:`GROUND_STATION_RATES` to its vehicle."""
    addresses: list[tuple[str, int] | None] = [None] * len(listeners)
    deadline = time.monotonic() + 10.0
    while None in addresses and time.monotonic() < deadline:
        _, sources = _drain(listeners)
        addresses = [a or s for a, s in zip(addresses, sources, strict=True)]
        time.sleep(0.01)
    if None in addresses:
        raise RuntimeError("some vehicles sent nothing within 10 s")
    gcs = MavlinkCodec(255, 190)
    for i, (s, address) in enumerate(zip(listeners, addresses, strict=True)):
        for msg_id, interval in GROUND_STATION_RATES.items():
            cmd = M.MAVLink_command_long_message(i + 1, 1, 511, 0, msg_id, interval, 0, 0, 0, 0, 0)
            s.sendto(gcs.encode(cmd), address)


# Over 60 lines: one measurement with its set-up and tear-down, kept together so the timed part is visible.
def measure(
    mission: Path, vehicles: int, seconds: float, speedup: float, ground_station: bool
) -> dict[str, float]:
    """Run the simulator with listeners bound on its ports and return its CPU share over ``seconds``."""
    base = free_udp_base(vehicles, np.random.default_rng())
    listeners = []
    for i in range(vehicles):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", base + i))
        s.setblocking(False)
        listeners.append(s)
    with tempfile.TemporaryDirectory() as folder, open(Path(folder) / "stderr", "w+") as err:
        cmd = [
            sys.executable,
            "-m",
            "ecfleet.missions.cli",
            "sim",
            "--config",
            str(mission),
            "--vehicles",
            str(vehicles),
            "--base-port",
            str(base),
            "--gcs-port",
            "0",
            "--speedup",
            str(speedup),
            "--seed",
            "0",
        ]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True)
        try:
            assert proc.stdout is not None
            while not proc.stdout.readline().startswith("ready"):
                if proc.poll() is not None:
                    err.seek(0)
                    raise RuntimeError(err.read())
            if ground_station:
                _send_ground_station_rates(listeners)
            time.sleep(1.0)  # let start-up work settle
            _drain(listeners)
            received = 0
            cpu0, t0 = _cpu_seconds(proc.pid), time.monotonic()
            end = t0 + seconds
            while time.monotonic() < end:
                received += _drain(listeners)[0]
                time.sleep(0.01)
            cpu1, t1 = _cpu_seconds(proc.pid), time.monotonic()
        finally:
            proc.terminate()
            proc.communicate(timeout=10)
            for s in listeners:
                s.close()
    wall = t1 - t0
    return {
        "vehicles": vehicles,
        "speedup": speedup,
        "ground_station_rates": ground_station,
        "seconds": round(wall, 2),
        "cpu_percent_of_one_core": round(100.0 * (cpu1 - cpu0) / wall, 1),
        "datagrams_per_second": round(received / wall, 1),
    }


# Over 60 lines: one measurement loop with its set-up, kept together so the timed part is visible.
def tick_cost(mission: Path, vehicles: int, sim_seconds: float, flying: bool) -> dict[str, float]:
    """CPU seconds the sans-I/O vehicles need per sim second (physics + telemetry encoding, no sockets)."""
    from ecfleet.fleet.sim.simulator import home_of
    from ecfleet.fleet.sim.vehicle import Vehicle
    from ecfleet.missions.files.config import load_mission
    from ecfleet.missions.run.sim_setup import sim_config, sim_overrides

    cfg = sim_config(load_mission(mission, sim_overrides(vehicles=vehicles)))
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


def _ratios(old: dict[str, list[dict[str, float]]], new: dict[str, list[dict[str, float]]]) -> None:
    """Print old / new of every measurement present in both runs."""
    before = {(r["vehicles"], r.get("ground_station_rates", False)): r for r in old["process"]}
    for r in new["process"]:
        o = before.get((r["vehicles"], r["ground_station_rates"]))
        if o is not None:
            print(
                f"{r['vehicles']:3d} vehicles, whole process: {o['cpu_percent_of_one_core']:5.1f} % -> "
                f"{r['cpu_percent_of_one_core']:5.1f} % of one core "
                f"({o['cpu_percent_of_one_core'] / max(r['cpu_percent_of_one_core'], 0.1):.2f}x less)"
            )
    ticks = {(c["vehicles"], c["flying"]): c for c in old["vehicle_ticks"]}
    for c in new["vehicle_ticks"]:
        o = ticks.get((c["vehicles"], c["flying"]))
        if o is not None:
            state = "flying" if c["flying"] else "parked"
            print(
                f"{c['vehicles']:3d} vehicles {state}: {o['cpu_s_per_sim_s']:.4f} -> "
                f"{c['cpu_s_per_sim_s']:.4f} CPU s per sim s "
                f"({o['cpu_s_per_sim_s'] / max(c['cpu_s_per_sim_s'], 1e-6):.2f}x less)"
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicles", type=int, nargs="+", default=[8, 64])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--speedup", type=float, default=1.0)
    parser.add_argument("--ground-station-rates", action="store_true")
    parser.add_argument("--repeat", type=int, default=3, metavar="N")
    parser.add_argument("--compare", type=Path, default=None, metavar="OLD.json")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    gs = args.ground_station_rates
    with tempfile.TemporaryDirectory() as folder:
        mission = _mission_file(Path(folder))
        results = [measure(mission, n, args.seconds, args.speedup, gs) for n in args.vehicles]
        costs = [
            min(
                (tick_cost(mission, n, args.seconds, flying) for _ in range(args.repeat)),
                key=lambda c: c["cpu_s_per_sim_s"],
            )
            for n in args.vehicles
            for flying in (False, True)
        ]
    report = {"process": results, "vehicle_ticks": costs}
    if args.json:
        print(json.dumps(report, indent=2))
        return
    rates = "ground-station rates" if gs else "default rates"
    for r in results:
        print(
            f"{r['vehicles']:3d} vehicles, speedup {r['speedup']:g}: {r['cpu_percent_of_one_core']:5.1f} % of one core"
            f" over {r['seconds']:.1f} s, {r['datagrams_per_second']:.0f} datagrams/s"
            f" (parked, main link only, {rates}, whole process)"
        )
    for c in costs:
        state = "flying" if c["flying"] else "parked"
        print(
            f"{c['vehicles']:3d} vehicles {state}: {c['cpu_s_per_sim_s']:.4f} CPU s per sim s for ticks + encoding"
            f" ({c['messages_per_sim_s']:.0f} messages per sim s, default rates), sans-I/O"
        )
    if args.compare is not None:
        _ratios(json.loads(args.compare.read_text()), report)


if __name__ == "__main__":
    main()
