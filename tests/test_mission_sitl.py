"""SITL-style integration: `ecfleet sim` as a separate process, `ecfleet mission run` as a real UDP client."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import shapely

from ecfleet.fleet.mavlink.codec import mavlink
from ecfleet.fleet.mavlink.transport import first_busy_udp_port
from ecfleet.logs.integrity import doctor
from ecfleet.logs.reader import MissionLogReader
from ecfleet.missions.cli import main
from ecfleet.missions.examples import example_path

from support.ports import free_udp_base
from support.simproc import Sim

# Every test that starts `ecfleet sim` or a mission over real UDP is marked slow (a SITL run in
# real, scaled time); the mission-file checks before any socket stay in the fast loop.
SPEEDUP = 10.0
CLI = [sys.executable, "-m", "ecfleet.missions.cli"]


def with_fields(text: str, table: str, **fields: object) -> str:
    """``text`` (a mission file) with ``key = value`` set in ``[table]``.

    A key the table has is replaced, another is added at the top of the table, and a table
    the file lacks is appended: the example files say only what an operator knows, so a test
    sets what it needs rather than editing text that may not be there.
    """
    lines = text.splitlines()
    header = f"[{table}]"
    if header not in lines:
        lines += ["", header]
    start = lines.index(header) + 1
    end = next((i for i in range(start, len(lines)) if lines[i].startswith("[")), len(lines))
    for key, value in fields.items():
        line = f"{key} = {json.dumps(value)}"  # str, int, float, bool: TOML as JSON writes them
        found = [i for i in range(start, end) if re.match(rf"{key}\s*=", lines[i])]
        if found:
            lines[found[0]] = line
        else:
            lines.insert(start, line)
            end += 1
    return "\n".join(lines) + "\n"


def mission_file(
    tmp_path: Path,
    base_port: int,
    count: int,
    extra: str = "",
    planner: str | None = None,
    fields: dict[str, dict[str, object]] | None = None,
) -> Path:
    """The paper example for ``count`` vehicles from ``base_port``.

    ``planner`` names the planner (default: the example's own, ``info``); ``fields`` sets
    values by table (``{"mission": {"sampling": "arrival"}}``).
    """
    text = example_path("paper.toml").read_text()
    text = text.replace("count = 8", f"count = {count}").replace(
        "base_port = 14540", f"base_port = {base_port}"
    )
    tables = dict(fields or {})
    if planner is not None:
        tables["planner"] = {"name": planner} | tables.get("planner", {})
    for table, values in tables.items():
        text = with_fields(text, table, **values)
    path = tmp_path / "mission.toml"
    path.write_text(text + extra)
    return path


def mission_command(
    path: Path, out: Path, seed: int, *extra: str, speedup: float = SPEEDUP
) -> list[str]:
    """`ecfleet mission run` of ``path`` at the tests' speed-up, with the JSON summary on stdout."""
    run = ["mission", "run", str(path), "--speedup", str(speedup), "--out", str(out)]
    return [*CLI, *run, "--json", "--seed", str(seed), *extra]


def run_mission(
    path: Path, out: Path, seed: int, timeout: float = 400, speedup: float = SPEEDUP
) -> tuple[dict, subprocess.CompletedProcess[str]]:
    proc = subprocess.run(
        mission_command(path, out, seed, "--quiet", speedup=speedup),
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )
    assert proc.stdout.strip(), proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1]), proc


def start_mission(path: Path, out: Path, seed: int) -> subprocess.Popen[str]:
    """`ecfleet mission run` in the background, printing its progress lines (one per iteration) on stderr."""
    return subprocess.Popen(
        mission_command(path, out, seed),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, as a terminal gives a command
    )


def wait_for_iteration(mission: subprocess.Popen[str], k: int) -> list[str]:
    """Read the mission's progress lines until iteration ``k`` is reported; return them."""
    lines: list[str] = []
    assert mission.stderr is not None
    for line in mission.stderr:
        lines.append(line)
        if line.startswith(f"k={k:4d}"):
            return lines
    raise AssertionError(f"mission ended before iteration {k}: {''.join(lines[-20:])}")


def final_telemetry(reader: MissionLogReader, vehicles: list[int]) -> dict[int, dict]:
    last = {}
    for v in vehicles:
        for msg in reader.messages(f"/vehicle/{v}/telemetry"):
            last[v] = msg.data
    return last


def _check_log(summary: dict, vehicles: list[int]) -> None:
    """Readings used == measurements logged; every setpoint inside the domain; all landed and disarmed."""
    log = Path(summary["log_path"])
    assert log.exists() and not log.with_suffix(".mcap.part").exists()
    report = doctor(log)
    assert report.ok, report.problems
    with MissionLogReader(log) as reader:
        measurements = list(reader.messages("/ec/measurements"))
        assert len(measurements) == summary["measurements"] > 0
        # Every iteration is in the log, and the summary's core is the last iteration's.
        iterations = [m.data["k"] for m in reader.messages("/ec/iteration")]
        assert iterations == list(range(1, summary["iterations_total"] + 1))
        assert summary["distance_travelled"] > 0
        domain = shapely.Polygon([[0, 0], [100, 0], [100, 100], [0, 100]]).buffer(1e-6)
        setpoints = list(reader.messages("/setpoints"))
        assert setpoints
        for m in setpoints:
            assert domain.covers(shapely.Point(m.data["north"], m.data["east"])), m.data
        last = final_telemetry(reader, vehicles)
        assert sorted(last) == vehicles
        for v, t in last.items():
            assert t["landed_state"] == "ON_GROUND" and t["armed"] is False, (v, t)


@pytest.mark.slow
def test_paper_example_mission_over_mavlink(
    tmp_path: Path, rng: np.random.Generator, seed: int
) -> None:
    """The paper example with 4 vehicles flown to completion by the synchronous maxvar planner.

    Everything else is the example's: learned prior, continuous sampling, one altitude. The
    closest approach is not asserted here: maxvar's steps are not kept mission.separation
    apart (two vehicles sent to neighbouring grid points of adjacent cells came 3.1 m apart);
    the demo checks it for the example as shipped (the info planner).
    """
    base = free_udp_base(4, rng)
    path = mission_file(tmp_path, base, 4, planner="maxvar")
    sim = Sim(
        ["--config", str(path), "--speedup", str(SPEEDUP), "--seed", str(seed)],
        tmp_path / "sim.log",
    )
    try:
        summary, proc = run_mission(path, tmp_path / "out", seed)
    finally:
        assert sim.stop() == 0, (tmp_path / "sim.log").read_text()[-2000:]
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert summary["completed"] and summary["iterations_to_phase2"] is not None
    assert summary["coverage_cost_ratio"] < 1.2
    assert summary["vehicles_lost"] == [] and summary["vehicles_not_down"] == []
    assert summary["mission_time_s"] > 0 and summary["readings"] == summary["measurements"]
    _check_log(summary, [1, 2, 3, 4])


@pytest.mark.slow
def test_a_mixed_px4_and_ardupilot_fleet_flies_one_mission_over_udp(
    tmp_path: Path, rng: np.random.Generator, seed: int
) -> None:
    """Two PX4 and two ArduCopter vehicles in one `ecfleet sim`, one `ecfleet mission run`."""
    base = free_udp_base(4, rng)
    flavours = ["px4", "ardupilot", "px4", "ardupilot"]
    path = mission_file(tmp_path, base, 4, fields={"planner": {"max_iterations": 8}}, extra="")
    path.write_text(with_fields(path.read_text(), "vehicles", autopilots=flavours))
    sim = Sim(
        ["--config", str(path), "--speedup", str(SPEEDUP), "--seed", str(seed)],
        tmp_path / "sim.log",
    )
    try:
        summary, proc = run_mission(path, tmp_path / "out", seed)
    finally:
        assert sim.stop() == 0, (tmp_path / "sim.log").read_text()[-2000:]
    # Exit 1 when it stops at max_iterations before Phase II ends (not complete).
    assert proc.returncode == (0 if summary["completed"] else 1), proc.stderr[-3000:]
    assert summary["iterations_total"] >= 1 and summary["vehicles_lost"] == []
    assert summary["vehicles_not_down"] == []
    _check_log(summary, [1, 2, 3, 4])
    with MissionLogReader(Path(summary["log_path"])) as reader:
        assert reader.autopilots() == dict(enumerate(flavours, start=1))
        modes = {
            v: {m.data["mode"] for m in reader.messages(f"/vehicle/{v}/telemetry")} for v in (1, 2)
        }
    assert "OFFBOARD" in modes[1] and "GUIDED" in modes[2]
    rc, out, _ = run_cli_info(Path(summary["log_path"]))
    assert rc == 0 and "vehicles   1 (px4), 2 (ardupilot), 3 (px4), 4 (ardupilot)" in out


def run_cli_info(log: Path) -> tuple[int, str, str]:
    proc = subprocess.run(
        [*CLI, "log", "info", str(log)], capture_output=True, text=True, check=False
    )
    return proc.returncode, proc.stdout, proc.stderr


@pytest.mark.slow
@pytest.mark.parametrize("sampling", ["arrival", "continuous"])
def test_paper_planner_over_mavlink(
    tmp_path: Path, rng: np.random.Generator, seed: int, sampling: str
) -> None:
    """The paper planner's Phase I over MAVLink for a bounded number of iterations, then the end action."""
    base = free_udp_base(4, rng)
    path = mission_file(
        tmp_path,
        base,
        4,
        planner="paper",
        fields={"planner": {"max_iterations": 12}, "mission": {"sampling": sampling}},
    )
    # Continuous sampling reads while the ground station thinks (the vehicles hover between
    # steps), and at speed-up 10 a slow iteration on a loaded machine is ten times as many
    # readings for the next one: 6,000 readings in 8 iterations under two busy processes,
    # against 1,700 in 12 on an idle machine. Half the speed-up halves that feedback.
    speedup = SPEEDUP if sampling == "arrival" else SPEEDUP / 2
    sim = Sim(
        ["--config", str(path), "--speedup", str(speedup), "--seed", str(seed)],
        tmp_path / "sim.log",
    )
    try:
        summary, proc = run_mission(path, tmp_path / "out", seed, speedup=speedup)
    finally:
        assert sim.stop() == 0
    assert proc.returncode == 1  # stopped at max_iterations: not complete
    assert summary["iterations_total"] == 12 and not summary["completed"]
    if sampling == "arrival":
        assert summary["measurements"] == 4 * 12  # one reading per vehicle at each reached point
    else:
        assert summary["measurements"] > 4 * 12  # every reading taken in flight
    # Late setpoints measure the machine's load, not correctness: bench/mission.py reports them.
    assert 0.0 <= summary["late_setpoint_fraction"] <= 1.0
    _check_log(summary, [1, 2, 3, 4])
    with MissionLogReader(Path(summary["log_path"])) as reader:
        tags = {
            (m.data["vehicle"], round(m.data["north"], 6), round(m.data["east"], 6))
            for m in reader.messages("/readings")
        }
        for m in reader.messages("/ec/measurements"):
            # every measurement is a received reading, at the telemetry position it was tagged with
            assert (m.data["vehicle"], round(m.data["north"], 6), round(m.data["east"], 6)) in tags


@pytest.mark.slow
@pytest.mark.parametrize(
    ("sig", "code", "times"),
    [(signal.SIGINT, 130, 1), (signal.SIGTERM, 143, 1), (signal.SIGINT, 130, 3)],
    ids=["ctrl-c", "sigterm", "ctrl-c-three-times"],
)
def test_ctrl_c_holds_lands_and_finishes_the_log(
    tmp_path: Path, rng: np.random.Generator, seed: int, sig: int, code: int, times: int
) -> None:
    base = free_udp_base(2, rng)
    path = mission_file(tmp_path, base, 2)
    sim = Sim(
        ["--config", str(path), "--speedup", str(SPEEDUP), "--seed", str(seed)],
        tmp_path / "sim.log",
    )
    out = tmp_path / "out"
    mission = start_mission(path, out, seed)
    try:
        wait_for_iteration(mission, 2)
        # To the whole group, as Ctrl-C in a terminal or systemd's stop: the EC worker and the
        # setpoint stream's process get it too, and leave the safe stop to the mission.
        os.killpg(mission.pid, sig)
        for _ in range(times - 1):  # again while the vehicles hold and land: not cut short
            time.sleep(0.3)
            os.killpg(mission.pid, sig)
        stdout, stderr = mission.communicate(timeout=200)
    finally:
        if mission.poll() is None:
            mission.kill()
        sim.stop()
    assert mission.returncode == code, stderr[-2000:]
    assert "Traceback" not in stderr
    # --json prints the summary on this exit path too, with the cause and every vehicle down.
    summary = json.loads(stdout.strip().splitlines()[-1])
    assert summary["error"] == "interrupted" and not summary["completed"]
    assert summary["vehicles_not_down"] == []
    assert {v: st["state"] for v, st in summary["vehicles"].items()} == {
        "1": "landed",
        "2": "landed",
    }
    log = out / "mission.mcap"
    assert log.exists() and not (out / "mission.mcap.part").exists()
    with MissionLogReader(log) as reader:
        names = [m.data.get("name") for m in reader.messages("/events")]
        assert "abort" in names
        assert "stream_process_ended" not in names and "ec_worker" not in names
        for v, t in final_telemetry(reader, [1, 2]).items():
            assert t["landed_state"] == "ON_GROUND" and t["armed"] is False, (v, t)


@pytest.mark.slow
def test_vehicle_lost_mid_mission(tmp_path: Path, rng: np.random.Generator, seed: int) -> None:
    base = free_udp_base(4, rng)
    path = mission_file(tmp_path, base, 4, planner="maxvar")
    # Vehicles 1-3 in one simulator process, vehicle 4 in another that is killed mid-mission.
    main_sim = Sim(
        ["--config", str(path), "--vehicles", "3", "--speedup", str(SPEEDUP), "--seed", str(seed)],
        tmp_path / "sim_a.log",
    )
    lone = tmp_path / "lone.toml"
    lone.write_text(
        path.read_text().replace(
            "count = 4",
            f"count = 1\nports = [{base + 3}]\nsystem_ids = [4]\nstarts = [[50.0, 60.0]]",
        )
    )
    lone.write_text(with_fields(lone.read_text(), "mission", min_vehicles=1))
    lone_sim = Sim(
        ["--config", str(lone), "--speedup", str(SPEEDUP), "--seed", str(seed + 1)],
        tmp_path / "sim_b.log",
    )
    out = tmp_path / "out"
    mission = start_mission(path, out, seed)
    try:
        wait_for_iteration(mission, 3)  # the EC loop is running: kill vehicle 4
        lone_sim.stop(signal.SIGKILL)
        stdout, stderr = mission.communicate(timeout=400)
    finally:
        if mission.poll() is None:
            mission.kill()
        lone_sim.stop(signal.SIGKILL)
        main_sim.stop()
    # Phase II converged with the survivors, but vehicle 4 was armed and never seen on the ground again.
    assert mission.returncode == 4, stderr[-3000:]
    assert "vehicles [4] not confirmed landed and disarmed" in stderr
    summary = json.loads(stdout.strip().splitlines()[-1])
    assert summary["vehicles_lost"] == [4] and summary["vehicles_not_down"] == [4]
    assert summary["vehicles"]["4"]["link"] == "lost"
    assert all(summary["vehicles"][str(v)]["state"] == "landed" for v in (1, 2, 3))
    assert summary["completed"]
    assert len(summary["final_positions"]) == 3
    with MissionLogReader(Path(summary["log_path"])) as reader:
        kinds = [m.data.get("name") for m in reader.messages("/events")]
        assert "vehicle_lost" in kinds and "vehicle_dropped" in kinds
        last = list(reader.messages("/ec/iteration"))[-1].data
        assert [p["vehicle"] for p in last["positions"]] == [1, 2, 3]


BAD = [
    ("missing", "[mission]\nname = 'x'\n", "domain.vertices is missing"),
    ("type", None, "vehicles.count must be an integer"),
    (
        "two-points",
        "[domain]\nvertices = [[0,0],[1,1]]\n",
        "domain.vertices must have at least 3 points, got 2",
    ),
    ("bow-tie", "[domain]\nvertices = [[0,0],[10,10],[10,0],[0,10]]\n", "self-intersecting"),
    ("negative-noise", None, "estimator.noise_variance must be a number in [1e-08"),
    ("start-outside", None, "vehicles.starts[0] [150, 5] lies outside the domain"),
]


@pytest.mark.parametrize(("case", "body", "message"), BAD, ids=[b[0] for b in BAD])
def test_bad_mission_files(
    tmp_path: Path, case: str, body: str | None, message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    good = example_path("paper.toml").read_text()
    if body is None:
        body = {
            "type": good.replace("count = 8", 'count = "8"'),
            "negative-noise": with_fields(good, "estimator", noise_variance=-0.25),
            "start-outside": good.replace("count = 8", "count = 1\nstarts = [[150.0, 5.0]]"),
        }[case]
    path = tmp_path / "bad.toml"
    path.write_text(body)
    assert main(["mission", "run", str(path), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and message in err and str(path) in err


@pytest.mark.slow
def test_port_in_use_is_one_line_exit_2(tmp_path: Path, rng: np.random.Generator) -> None:
    base = free_udp_base(2, rng)
    path = mission_file(tmp_path, base, 2)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", base + 1))
        proc = subprocess.run(
            CLI + ["mission", "run", str(path), "--out", str(tmp_path / "o"), "--quiet"],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert (
        proc.stderr.strip().count("\n") == 0
        and f"{base + 1}" in proc.stderr
        and "in use" in proc.stderr
    )


@pytest.mark.slow
def test_demo_refuses_taken_ports(tmp_path: Path, rng: np.random.Generator) -> None:
    base = free_udp_base(2, rng)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", base))
        proc = subprocess.run(
            CLI + ["demo", "--vehicles", "2", "--base-port", str(base), "--out", str(tmp_path)],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
            env=os.environ | {"MPLBACKEND": "Agg"},
        )
    assert proc.returncode == 2
    assert "in use" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.slow
def test_demo_end_to_end(tmp_path: Path, rng: np.random.Generator, seed: int) -> None:
    """`ecfleet demo` as a user runs it: simulator child, mission, log, plots, and no leftover simulator."""
    base = free_udp_base(8, rng)
    proc = subprocess.run(
        CLI
        + [
            "demo",
            "--base-port",
            str(base),
            "--seed",
            str(seed),
            "--out",
            str(tmp_path),
            "--json",
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=400,
        check=False,
        env=os.environ | {"MPLBACKEND": "Agg"},
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    # The example as shipped: the info planner, learned prior, 8 vehicles at one altitude kept
    # mission.separation = 5 m apart.
    assert summary["completed"] and summary["vehicles_lost"] == []
    assert summary["vehicles_not_down"] == []
    assert {st["state"] for st in summary["vehicles"].values()} == {"landed"}
    assert len(summary["vehicles"]) == 8
    assert summary["coverage_cost_ratio"] < 1.2
    assert summary["mission_time_s"] > 0 and summary["readings"] == summary["measurements"] > 0
    assert summary["min_separation_m"] >= 4.0, summary["min_separation_m"]
    assert len(summary["plots"]) == 5 and all(
        Path(p).stat().st_size > 10_000 for p in summary["plots"]
    )
    assert Path(summary["log_path"]) == tmp_path / "mission.mcap"
    assert "stopped" in (tmp_path / "sim.log").read_text()  # the simulator exited cleanly
    assert first_busy_udp_port("127.0.0.1", range(base, base + 8)) is None


# ------------------------------------------------------------------ Ctrl-C at any moment
@pytest.mark.slow
def test_ctrl_c_at_any_moment_of_start_up_gives_no_traceback_and_a_summary(
    tmp_path: Path, rng: np.random.Generator, seed: int
) -> None:
    """Ctrl-C to the whole group while modules load, at pre-flight, at launch, in flight."""
    base = free_udp_base(2, rng)
    # A threshold two vehicles cannot reach in the test's 7 s (70 s of mission): every
    # interrupt lands before the mission could complete.
    path = mission_file(tmp_path, base, 2, fields={"planner": {"threshold": 0.01}})
    sim = Sim(
        ["--config", str(path), "--speedup", str(SPEEDUP), "--seed", str(seed)], tmp_path / "s.log"
    )
    seen = set()
    try:
        for k, delay in enumerate((0.2, 0.6, 1.2, 2.0, 3.0, 4.5, 7.0)):
            mission = start_mission(path, tmp_path / f"out{k}", seed)
            try:
                time.sleep(delay)
                os.killpg(mission.pid, signal.SIGINT)
                stdout, stderr = mission.communicate(timeout=200)
            finally:
                if mission.poll() is None:
                    mission.kill()
            assert "Traceback" not in stderr, (delay, stderr[-3000:])
            lines = stdout.strip().splitlines()
            if lines:  # from the moment the mission file was read: the summary, whole
                summary = json.loads(lines[-1])
                assert summary["error"] == "interrupted" and not summary["completed"]
                assert set(summary["vehicles"]) == {"1", "2"}
                seen.add(summary["iterations_total"] > 0)
            if mission.returncode == 4:  # honest: what it armed is not confirmed down
                assert lines and summary["vehicles_not_down"], stderr[-2000:]
            else:
                # 130, or death by SIGINT (what a shell reports as 130 too): seen now and then
                # when the interrupt landed while numpy or scipy initialise, though main()
                # handled it and printed its line (the interpreter then ends by the signal).
                assert mission.returncode in (130, -signal.SIGINT), (delay, stderr[-2000:])
                assert stderr.strip().splitlines()[-1] == "ecfleet: interrupted"
    finally:
        sim.stop()
    assert seen  # at least one stop came late enough to have a summary


# ------------------------------------------------------------------ paused and restarted simulators
PAUSE_COUNT = 3


class Listener:
    """A pymavlink parser on a UDP port, in a thread: each vehicle's last heartbeat and landed state."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.2)
        self.mav = mavlink.MAVLink(None)
        self.mav.robust_parsing = True
        self.armed: dict[int, bool] = {}
        self.landed: dict[int, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(65535)
            except TimeoutError:
                continue
            for msg in self.mav.parse_buffer(data) or ():
                kind, sysid = msg.get_type(), msg.get_srcSystem()
                if kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                    self.armed[sysid] = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                elif kind == "EXTENDED_SYS_STATE":
                    self.landed[sysid] = msg.landed_state

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.sock.close()

    def all_down(self) -> bool:
        ids = range(1, PAUSE_COUNT + 1)
        return all(
            self.armed.get(v) is False and self.landed.get(v) == mavlink.MAV_LANDED_STATE_ON_GROUND
            for v in ids
        )


def _pause_setup(tmp_path: Path, seed: int) -> tuple[Path, list[str], int]:
    rng = np.random.default_rng(seed)
    base = free_udp_base(PAUSE_COUNT, rng)
    local = free_udp_base(PAUSE_COUNT, rng)
    gcs = free_udp_base(1, rng)
    path = mission_file(tmp_path, base, PAUSE_COUNT)
    args = ["--config", str(path), "--speedup", "10", "--seed", str(seed)]
    args += ["--gcs-port", str(gcs), "--local-base-port", str(local)]  # fixed ports, as PX4 SITL
    return path, args, gcs


def _pause_finish(mission: subprocess.Popen[str]) -> tuple[dict, str]:
    stdout, stderr = mission.communicate(timeout=600)
    lines = stdout.strip().splitlines()
    assert lines, stderr[-3000:]
    return json.loads(lines[-1]), stderr


@pytest.mark.slow
@pytest.mark.parametrize("pause", [2.0, 20.0])
def test_a_mission_survives_its_simulator_paused_and_every_vehicle_lands(
    tmp_path: Path, seed: int, pause: float
) -> None:
    path, args, gcs = _pause_setup(tmp_path, seed)
    listener = Listener(gcs)
    sim = Sim(args, tmp_path / "sim.log")
    mission = start_mission(path, tmp_path / "out", seed)
    try:
        wait_for_iteration(mission, 2)  # Phase I
        sim.proc.send_signal(signal.SIGSTOP)
        time.sleep(pause)
        sim.proc.send_signal(signal.SIGCONT)
        summary, stderr = _pause_finish(mission)
        deadline = time.monotonic() + 30.0  # the listener hears the last heartbeats
        while not listener.all_down() and time.monotonic() < deadline:
            time.sleep(0.1)
    finally:
        if mission.poll() is None:
            mission.kill()
        sim.stop()
        listener.close()
    assert mission.returncode == 0, stderr[-3000:]
    assert summary["completed"] and summary["vehicles_not_down"] == []
    assert {st["state"] for st in summary["vehicles"].values()} == {"landed"}
    assert listener.all_down(), (listener.armed, listener.landed)
    assert "Traceback" not in stderr


@pytest.mark.slow
def test_a_mission_readopts_the_vehicles_of_a_restarted_simulator_or_exits_4(
    tmp_path: Path, seed: int
) -> None:
    path, args, gcs = _pause_setup(tmp_path, seed)
    listener = Listener(gcs)
    sim = Sim(args, tmp_path / "sim.log")
    mission = start_mission(path, tmp_path / "out", seed)
    try:
        wait_for_iteration(mission, 2)
        sim.stop(signal.SIGKILL)
        time.sleep(3.0)  # lost (1.5 s of real time at least), then back on the same ports
        sim = Sim(args, tmp_path / "sim2.log")
        summary, stderr = _pause_finish(mission)
        deadline = time.monotonic() + 30.0
        while not listener.all_down() and time.monotonic() < deadline:
            time.sleep(0.1)
    finally:
        if mission.poll() is None:
            mission.kill()
        sim.stop()
        listener.close()
    assert "Traceback" not in stderr
    states = {v: st["state"] for v, st in summary["vehicles"].items()}
    if mission.returncode == 0:  # every vehicle relaunched, rejoined and landed
        assert summary["completed"] and set(states.values()) == {"landed"}
        assert listener.all_down(), (listener.armed, listener.landed)
    else:  # or an honest account: what is not confirmed down is not called landed
        assert mission.returncode == 4, stderr[-3000:]
        assert summary["vehicles_not_down"]
        for v in summary["vehicles_not_down"]:
            assert states[str(v)] != "landed"
