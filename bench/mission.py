"""Missions over real UDP, side by side: the demo at several speed-ups and a 200-vehicle survey.

Rows (each a fresh `ecfleet sim` process and an `ecfleet mission run` process):

- ``demo``: the paper example (8 vehicles, 100 m) at each ``--speedups``, the first
  ``--iterations`` EC iterations, then land;
- ``survey``: ``--survey-vehicles`` vehicles (200) at speed-up 1 on a 1 km x 1 km domain
  (5 m grid, kernel width 200 m^2, the paper field scaled by 10, no estimator kind: the
  ``auto`` rule picks it), ``--survey-iterations`` EC iterations, then land.

Ports: every row draws a base port whose whole range is free, below the kernel's ephemeral
range (the simulator's sockets bind ephemeral ports) and away from 14550, where the
simulator's PX4-like GCS link sends.

Each row runs twice (``--stream both``): with the setpoint stream's process allowed to ask for
real-time priority (the default, granted where the system lets it: root, ``CAP_SYS_NICE``,
``ulimit -r``), and with ``[link] realtime_stream = false`` (a short fair-scheduler slice, what
any user gets on Linux 6.12 and later).

Reported per row: the mission's sim-time / wall-time ratio (log duration over wall time),
controller CPU per EC iteration and per wall second (all its threads and its child processes:
the EC worker and the setpoint stream), the simulators' CPU per wall second, late setpoints
(and their ratio to the 1 % target), vehicles lost, and the scheduling the stream process was
granted. ``--compare OLD.json`` (an earlier ``--json`` output) adds the ratios new / old of
late setpoints and controller CPU per row.

    python bench/mission.py [--speedups 5 10 20] [--iterations 12] [--survey-vehicles 200]
        [--survey-iterations 4] [--only demo|survey] [--stream realtime|fair|both]
        [--compare OLD.json] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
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
from ecfleet.missions.run.sim_setup import default_starts

# Run by path, Python puts bench/ first on sys.path: keep the folder off it.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

CLI = [sys.executable, "-m", "ecfleet.missions.cli"]
TARGET_LATE = 0.01
PORT_LOW = 20000  # the whole range below the ephemeral ports, so no simulator socket takes one


def _ephemeral_low() -> int:
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def _ticks(path: str) -> float:
    with open(path) as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _threads(pid: int) -> dict[str, float]:
    """CPU seconds of each thread of ``pid`` and of its child processes (the EC worker), by thread id.

    Ended threads are missing: the caller keeps the largest sample of each.
    """
    out: dict[str, float] = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            out[task.name] = _ticks(str(task / "stat"))
            children = (task / "children").read_text().split()
        except (OSError, ValueError, IndexError):
            continue  # the thread ended meanwhile
        for child in children:
            try:
                out.update(_threads(int(child)))
            except OSError:
                continue
    return out


def demo_text(vehicles: int, iterations: int, base: int) -> str:
    """The paper example with ``vehicles`` vehicles from ``base``, stopped after ``iterations``."""
    text = example_path("paper.toml").read_text()
    text = text.replace("count = 8", f"count = {vehicles}")
    text = text.replace("base_port = 14540", f"base_port = {base}")
    return text.replace("max_iterations = 600", f"max_iterations = {iterations}")


def survey_text(vehicles: int, iterations: int, base: int) -> str:
    """The paper example scaled to 1 km x 1 km (grid and kernel kept), no estimator kind."""
    text = demo_text(vehicles, iterations, base)
    text = text.replace(
        "[100.0, 0.0], [100.0, 100.0], [0.0, 100.0]",
        "[1000.0, 0.0], [1000.0, 1000.0], [0.0, 1000.0]",
    )
    text = text.replace('kind = "exact"\n', "")
    text = text.replace("altitude_step = 2.0", "altitude_step = 0.2")
    for n, e in ((20, 20), (80, 80), (80, 20), (20, 80)):
        text = text.replace(f"centre = [{n}.0, {e}.0]", f"centre = [{10 * n}.0, {10 * e}.0]")
    return text.replace("width = 400.0", "width = 40000.0")


def split_texts(text: str, vehicles: int, base: int, parts: int) -> list[str]:
    """``text`` cut into ``parts`` simulator files: consecutive system ids, their ports and spawns.

    Every part keeps the spawn point the whole fleet gives its vehicles (the default line).
    """
    if parts <= 1:
        return [text]
    starts = default_starts([(0.0, 0.0), (1000.0, 0.0), (1000.0, 1000.0), (0.0, 1000.0)], vehicles)
    out = []
    for ids in np.array_split(np.arange(vehicles), parts):
        lines = (
            f"count = {len(ids)}\n"
            f"system_ids = {[int(i) + 1 for i in ids]}\n"
            f"ports = {[base + int(i) for i in ids]}\n"
            f"starts = {[[float(starts[i, 0]), float(starts[i, 1])] for i in ids]}\n"
        )
        out.append(text.replace(f"count = {vehicles}\n", lines))
    return out


def _start_sims(
    texts: list[str], speedup: float, tag: str, workdir: Path
) -> list[subprocess.Popen]:
    sims = []
    for j, text in enumerate(texts):
        path = workdir / f"{tag}-sim{j}.toml"
        path.write_text(text)
        with open(workdir / f"{tag}-sim{j}.log", "wb") as log:
            sims.append(
                subprocess.Popen(
                    CLI
                    + [
                        "sim",
                        "--config",
                        str(path),
                        "--speedup",
                        str(speedup),
                        "--seed",
                        str(j + 1),
                        "--gcs-port",  # as the demo: no second (QGroundControl) link per vehicle
                        "0",
                    ],
                    stdout=log,
                    stderr=subprocess.STDOUT,
                )
            )
    deadline = time.monotonic() + 120
    for j, sim in enumerate(sims):
        while "ready" not in (workdir / f"{tag}-sim{j}.log").read_text():
            if time.monotonic() > deadline or sim.poll() is not None:
                raise RuntimeError(f"simulator {j} did not start")
            time.sleep(0.05)
    return sims


def _stop(sims: list[subprocess.Popen]) -> None:
    for sim in sims:
        sim.send_signal(signal.SIGINT)
    for sim in sims:
        try:
            sim.wait(30)
        except subprocess.TimeoutExpired:
            sim.kill()
            sim.wait()


# Over 60 lines: start the processes, fly, sample the controller's threads, read the log, in one place.
def with_stream(text: str, stream: str) -> str:
    """``text`` with the stream's scheduling: ``realtime`` (the default) or ``fair`` (not asked)."""
    if stream == "realtime":
        return text
    assert "[link]" not in text
    return text + "\n[link]\nrealtime_stream = false\n"


def _stream_scheduling(reader: MissionLogReader) -> str:
    """What the stream process was granted, from its ``stream_process`` event ("-" if none)."""
    for m in reader.messages("/events"):
        if m.data["name"] == "stream_process":
            return str(m.data["message"]).rsplit(", ", 1)[-1].rstrip(")")
    return "-"


def run_one(
    name: str,
    text: str,
    sim_texts: list[str],
    speedup: float,
    vehicles: int,
    workdir: Path,
    stream: str = "realtime",
) -> dict:
    tag = f"{name}-{speedup:g}-{stream}"
    mission = workdir / f"{tag}.toml"
    mission.write_text(with_stream(text, stream))
    row: dict = {"scenario": name, "vehicles": vehicles, "speedup": speedup, "stream": stream}
    row["sim_processes"] = len(sim_texts)
    sims = _start_sims(sim_texts, speedup, tag, workdir)
    try:
        sim_cpu0 = sum(_ticks(f"/proc/{sim.pid}/stat") for sim in sims)
        t0 = time.perf_counter()
        proc = subprocess.Popen(
            CLI
            + ["mission", "run", str(mission), "--speedup", str(speedup)]
            + ["--out", str(workdir / f"out-{tag}"), "--json", "--quiet"]
            + ["--connect-timeout", str(60.0 * speedup)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        threads: dict[str, float] = {}
        while proc.poll() is None:  # CPU times only grow: the largest sample of each thread
            try:
                for k, v in _threads(proc.pid).items():
                    threads[k] = max(v, threads.get(k, 0.0))
            except OSError:
                break
            time.sleep(0.2)
        stdout, stderr = proc.communicate()
        wall = time.perf_counter() - t0
        sim_cpu = sum(_ticks(f"/proc/{sim.pid}/stat") for sim in sims) - sim_cpu0
    finally:
        _stop(sims)
    row["wall_s"] = wall
    if not stdout.strip():
        row["failed"] = stderr.strip().splitlines()[-1] if stderr.strip() else "no output"
        return row
    summary = json.loads(stdout.strip().splitlines()[-1])
    ctl_cpu = sum(threads.values())
    with MissionLogReader(summary["log_path"]) as reader:
        st = reader.summary.statistics
        sim_seconds = (st.message_end_time - st.message_start_time) / 1e9
        row["scheduling"] = _stream_scheduling(reader)
    its = max(1, summary["iterations_total"])
    return row | {
        "iterations": summary["iterations_total"],
        "achieved_ratio": sim_seconds / wall,
        "controller_cpu_per_iteration_s": ctl_cpu / its,
        "controller_cpu_fraction": ctl_cpu / wall,
        "sim_cpu_fraction": sim_cpu / wall,
        "late_setpoint_fraction": summary["late_setpoint_fraction"],
        "vehicles_lost": summary["vehicles_lost"],
        "error": summary.get("error"),
    }


def _key(row: dict) -> tuple[str, float, str]:
    return row["scenario"], row["speedup"], row.get("stream", "realtime")


def print_rows(rows: list[dict], old: dict[tuple[str, float, str], dict]) -> None:
    print(
        f"{'scenario':>8s} {'N':>4s} {'speed-up':>8s} {'achieved':>8s} {'wall s':>7s} "
        f"{'ctl CPU/it s':>12s} {'ctl CPU':>7s} {'sim CPU':>7s} {'late sp':>8s} "
        f"{'late/1%':>7s} {'lost':>4s}  {'stream scheduling':<30s}"
        + (f" {'late new/old':>12s} {'CPU new/old':>11s}" if old else "")
    )
    for r in rows:
        head = f"{r['scenario']:>8s} {r['vehicles']:4d} {r['speedup']:8g}"
        if "failed" in r:
            print(f"{head}  mission failed after {r['wall_s']:.1f} s: {r['failed']}")
            continue
        late = r["late_setpoint_fraction"]
        line = (
            f"{head} {r['achieved_ratio']:8.2f} {r['wall_s']:7.1f} "
            f"{r['controller_cpu_per_iteration_s']:12.3f} "
            f"{100 * r['controller_cpu_fraction']:6.0f}% "
            f"{100 * r['sim_cpu_fraction']:6.0f}% {100 * late:7.2f}% {late / TARGET_LATE:7.2f} "
            f"{len(r['vehicles_lost']):4d}  {r.get('scheduling', '-'):<30s}"
        )
        before = old.get(_key(r))
        if before is not None and "failed" not in before:
            was = before["late_setpoint_fraction"]
            ratio = f"{late / was:12.3f}" if was > 0 else f"{'-':>12s}"
            cpu = r["controller_cpu_fraction"] / before["controller_cpu_fraction"]
            line += f" {ratio} {cpu:11.2f}"
        print(line)
        if r.get("error"):
            print(f"{'':>8s} mission error: {r['error']}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--speedups", type=float, nargs="+", default=[5.0, 10.0, 20.0])
    parser.add_argument("--iterations", type=int, default=12)
    parser.add_argument("--vehicles", type=int, default=8, help="vehicles of the demo rows")
    parser.add_argument("--survey-vehicles", type=int, default=200)
    parser.add_argument("--survey-iterations", type=int, default=4)
    parser.add_argument(
        "--survey-sims",
        type=int,
        default=2,
        help="`ecfleet sim` processes sharing the survey's vehicles (one cannot step 200 in real time)",
    )
    parser.add_argument("--only", choices=("demo", "survey"), default=None)
    parser.add_argument(
        "--stream",
        choices=("realtime", "fair", "both"),
        default="both",
        help="the stream process may ask for real-time priority, or not ([link] realtime_stream)",
    )
    parser.add_argument("--compare", type=Path, default=None, metavar="OLD.json")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    rng = np.random.default_rng()
    high = min(_ephemeral_low(), 60000)
    streams = ("realtime", "fair") if args.stream == "both" else (args.stream,)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        if args.only != "survey":
            for s in args.speedups:
                for stream in streams:
                    base = free_udp_base(args.vehicles, rng, low=PORT_LOW, high=high)
                    text = demo_text(args.vehicles, args.iterations, base)
                    row = run_one("demo", text, [text], s, args.vehicles, Path(tmp), stream)
                    rows.append(row)
        if args.only != "demo":
            n = args.survey_vehicles
            for stream in streams:
                base = free_udp_base(n, rng, low=PORT_LOW, high=high)
                text = survey_text(n, args.survey_iterations, base)
                sims = split_texts(text, n, base, args.survey_sims)
                rows.append(run_one("survey", text, sims, 1.0, n, Path(tmp), stream))
    if args.json:
        print(json.dumps({"rows": rows}))
        return
    old = {}
    if args.compare is not None:
        old = {_key(r): r for r in json.loads(args.compare.read_text())["rows"]}
    print(
        f"demo: paper example, first {args.iterations} EC iterations then land; survey: "
        f"1 km x 1 km, {args.survey_iterations} EC iterations then land (late target 1 %)"
    )
    print_rows(rows, old)


if __name__ == "__main__":
    main()
