"""Work bounded at the boundary: speed-up, global starts, physics per tick; signals in the children."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from ecfleet.fleet.mavlink.frames import Geodetic
from ecfleet.fleet.sim.physics import Limits
from ecfleet.fleet.sim.vehicle import PHYSICS_DT, Vehicle
from ecfleet.missions.cli import main
from ecfleet.missions.examples import example_path

from support.ports import free_udp_base

WAIT = 30.0  # real seconds, bound of each wait (never reached when things work)
PAPER = example_path("paper.toml").read_text()


def one_error_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("ecfleet: error: "), err
    return err[0]


@pytest.mark.parametrize("speedup", ["1e9", "0", "-1", "nan", "inf", "100.5"])
def test_a_speedup_out_of_bounds_is_one_line_naming_the_option(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], speedup: str
) -> None:
    mission = str(example_path("paper.toml"))
    for argv in (
        ["sim", "--speedup", speedup],
        ["mission", "run", mission, "--speedup", speedup, "--out", str(tmp_path / "o")],
        ["demo", "--speedup", speedup, "--out", str(tmp_path / "d")],
        ["mission", "resume", str(tmp_path / "x.mcap"), "--speedup", speedup],
    ):
        assert main(argv) == 2, argv
        line = one_error_line(capsys)
        assert "'--speedup'" in line and "(0, 100]" in line, line
    assert not (tmp_path / "o").exists() and not (tmp_path / "d").exists()


@pytest.mark.parametrize(
    ("starts", "message"),
    [
        ("100000000", "planner.global_starts must be <= 10000, got 100000000"),
        # The 1 km survey on a 5 m grid has 40,000 cells: 9000 starts are 3.6e8 cells of descents.
        ("9000", "planner.global_starts must be <= 500 on this grid of 40000 cells"),
    ],
)
def test_global_starts_are_bounded_at_parse(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], starts: str, message: str
) -> None:
    # The examples have no [planner] table (the global start is the default): add one. The
    # survey's derived grid is 32 x 32 cells; its former 5 m grid has 40,000.
    survey = example_path("survey-1km.toml").read_text() + "\n[estimator]\ngrid_step = 5.0\n"
    text = survey if starts == "9000" else PAPER
    assert "[planner]" not in text
    path = tmp_path / "m.toml"
    path.write_text(text + f"\n[planner]\nglobal_starts = {starts}\n")
    for argv in (
        ["simulate", "--config", str(path)],
        ["sweep", "--config", str(path), "--seeds", "0-3", "--out", str(tmp_path / "s")],
        ["sim", "--config", str(path)],
    ):
        assert main(argv) == 2, argv
        assert message in one_error_line(capsys)


def test_a_sweep_without_truth_is_one_line_before_any_worker_starts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "no-truth.toml"
    text = PAPER[: PAPER.index("\n[truth]\n")]  # [truth] and its bumps end the example
    full = tomllib.loads(PAPER)
    assert tomllib.loads(text) == {k: v for k, v in full.items() if k != "truth"}
    path.write_text(text)
    assert main(["sweep", "--config", str(path), "--seeds", "0-9", "--out", str(tmp_path)]) == 2
    assert one_error_line(capsys).endswith(
        "truth is missing; a simulation needs a [truth] field to measure"
    )
    assert not (tmp_path / "runs.jsonl").exists()


def test_a_vehicle_far_behind_steps_at_most_max_span_of_physics() -> None:
    home = Geodetic(45.4064, 11.8768, 30.0)
    v = Vehicle(1, (0.0, 0.0), home, Limits(), 0.0)
    v.step_to(1.0, max_span=1.0)
    before = v.t
    v.step_to(3600.0, max_span=1.0)  # an hour behind: a paused host, or an absurd speed-up
    assert v.t == pytest.approx(3600.0, abs=PHYSICS_DT)
    assert v.skipped == pytest.approx(3600.0 - 1.0 - before, abs=PHYSICS_DT)
    unbounded = Vehicle(1, (0.0, 0.0), home, Limits(), 0.0)
    unbounded.step_to(100.0)  # without a bound every step is taken (the test bench's way)
    assert unbounded.skipped == 0.0 and unbounded.t == pytest.approx(100.0, abs=PHYSICS_DT)


PROBE = """
import json, multiprocessing, os, signal
from ecfleet.processes import ignore_shutdown_signals, start_child


def probe(conn):
    # The child's first instruction: the mask it started with, then a pending Ctrl-C.
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, [])
    os.kill(os.getpid(), signal.SIGINT)  # as a Ctrl-C during its imports: pending
    ignore_shutdown_signals()  # ignored, then unblocked: dropped, no KeyboardInterrupt
    conn.send((sorted(int(s) for s in blocked), signal.getsignal(signal.SIGINT) == signal.SIG_IGN))


if __name__ == "__main__":
    ctx = multiprocessing.get_context("spawn")
    parent, child = ctx.Pipe(duplex=False)
    process = ctx.Process(target=probe, args=(child,))
    before = signal.pthread_sigmask(signal.SIG_BLOCK, [])
    start_child(process)
    child.close()
    blocked, ignored = parent.recv()
    process.join(30)
    after = signal.pthread_sigmask(signal.SIG_BLOCK, [])
    print(json.dumps({"blocked": blocked, "ignored": ignored, "exitcode": process.exitcode,
                      "mask_back": sorted(map(int, after)) == sorted(map(int, before))}))
"""


@pytest.mark.slow  # a child process
def test_a_child_starts_with_shutdown_signals_blocked_until_it_ignores_them(
    tmp_path: Path,
) -> None:
    script = tmp_path / "probe.py"  # a file: a spawned child imports its parent's main module
    script.write_text(PROBE)
    proc = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=WAIT, check=False
    )
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert {int(signal.SIGINT), int(signal.SIGTERM)} <= set(result["blocked"])
    assert result["ignored"] and result["exitcode"] == 0  # the pending Ctrl-C did not end it
    assert result["mask_back"] and "Traceback" not in proc.stderr


LEFT_RUNNING = """
import multiprocessing, time
from ecfleet.processes import ignore_shutdown_signals, start_child


def serve(conn):
    ignore_shutdown_signals()  # as the setpoint stream and the EC worker do
    conn.send("up")
    time.sleep(3600)  # never told to stop


if __name__ == "__main__":
    ctx = multiprocessing.get_context("spawn")
    parent, child = ctx.Pipe()
    process = ctx.Process(target=serve, args=(parent,), daemon=True)
    start_child(process)
    print(child.recv(), process.pid, flush=True)  # and exit, the child still running
"""


@pytest.mark.slow  # a child process
def test_a_child_left_running_does_not_hold_the_command_at_exit(tmp_path: Path) -> None:
    """multiprocessing's exit joins daemonic children after a SIGTERM, which ours ignore."""
    script = tmp_path / "left.py"
    script.write_text(LEFT_RUNNING)
    proc = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=WAIT, check=False
    )
    assert proc.returncode == 0, proc.stderr
    word, pid = proc.stdout.split()
    assert word == "up" and "Traceback" not in proc.stderr
    with pytest.raises(ProcessLookupError):  # ended and reaped by its parent
        os.kill(int(pid), 0)


@pytest.mark.slow
def test_sim_at_the_largest_speedup_stops_on_sigterm(tmp_path: Path) -> None:
    port = free_udp_base(8)
    argv = [sys.executable, "-m", "ecfleet.missions.cli", "sim", "--vehicles", "8"]
    argv += ["--base-port", str(port), "--gcs-port", "0", "--speedup", "100"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        while not proc.stdout.readline().startswith("ready"):
            assert proc.poll() is None
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=WAIT)  # a bound, not a measured duration
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0 and "Traceback" not in err
