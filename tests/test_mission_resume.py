"""`ecfleet mission resume`: a mission continued from its log after the controller died.

The acceptance test kills a real `ecfleet mission run` process (SIGKILL, over loopback UDP
against `ecfleet sim`) and resumes its `.mcap.part`; the in-memory test interrupts a mission
(vehicles land), resumes the finished log and checks the new log against the old one. Then
the refusals (one line, non-zero exit) and `[log] fsync`.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from ecfleet.errors import ConfigError
from ecfleet.fleet.mavlink import virtual_time
from ecfleet.logs.errors import LogFileError
from ecfleet.logs.integrity import doctor
from ecfleet.logs.reader import MissionLogReader
from ecfleet.logs.recover import recover
from ecfleet.logs.writer import MissionLog
from ecfleet.missions.cli import main
from ecfleet.missions.examples import example_path
from ecfleet.missions.files.build import log_config
from ecfleet.missions.files.config import MissionSpec, load_mission
from ecfleet.missions.review.replay import replay
from ecfleet.missions.run import sim_setup
from ecfleet.missions.run.progress import Progress
from ecfleet.missions.run.resume import load_continuation
from ecfleet.records import Reading

from support.harness import airfield
from support.ports import free_udp_base

CLI = [sys.executable, "-m", "ecfleet.missions.cli"]
SPEEDUP = 4.0
START = 1_700_000_000_000_000_000


def measurements(path: Path) -> list[tuple[Any, ...]]:
    """Every ``/ec/measurement`` of a log: (log time ns, k, vehicle, north, east, value)."""
    with MissionLogReader(path) as reader:
        return [
            (m.log_time, m.data["k"], m.data["vehicle"], m.data["north"], m.data["east"])
            + (m.data["value"],)
            for m in reader.messages("/ec/measurements")
        ]


def iterations(path: Path) -> list[dict[str, Any]]:
    with MissionLogReader(path) as reader:
        return [m.data for m in reader.messages("/ec/iteration")]


def event_kinds(path: Path) -> list[str]:
    with MissionLogReader(path) as reader:
        return [m.data["name"] for m in reader.messages("/events")]


def wait_for(predicate: Callable[[], bool], what: str, timeout: float = 90.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.2)


def fast_mission(tmp_path: Path, base_port: int, extra: str = "") -> Path:
    """The paper example with 3 vehicles, quick flights and a quick Phase II start.

    The example says only what an operator knows; the tables appended here are what makes it
    fast (the planner, estimator and sampling stay the derived defaults: ``info``, learned,
    continuous). ``extra`` is appended to the last table, [log].
    """
    text = example_path("paper.toml").read_text()
    for old, new in (
        ("count = 8", "count = 3"),
        ("base_port = 14540", f"base_port = {base_port}"),
        ("altitude = 10.0 ", "altitude = 4.0 "),
    ):
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    text += (
        "\n[planner]\nglobal_starts = 8\n"  # the multi-start Lloyd at the Phase II switch
        "\n[sim]\nmax_speed = 20.0\nmax_accel = 8.0\nmax_descent = 3.0\n"
        "\n[log]\n"
    )
    path = tmp_path / "mission.toml"
    path.write_text(text + extra)
    return path


def logged_k(part: Path, probe: Path) -> int:
    """The last iteration in a log being written (read through `log recover`), 0 if none yet."""
    try:
        recover(part, probe)
    except LogFileError:  # not a single complete message flushed yet
        return 0
    return max((it["k"] for it in iterations(probe)), default=0)


# ---------------------------------------------------------------------------------------------
@pytest.mark.slow  # a mission process, SIGKILLed, then resumed
def test_sigkilled_mission_is_resumed_from_its_part_log(tmp_path: Path, seed: int) -> None:
    path = fast_mission(tmp_path, free_udp_base(3, np.random.default_rng(seed)))
    sim_log = tmp_path / "sim.log"
    with open(sim_log, "wb") as out:
        sim = subprocess.Popen(
            [*CLI, "sim", "--config", str(path), "--speedup", str(SPEEDUP), "--seed", str(seed)],
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    try:
        wait_for(lambda: "ready" in sim_log.read_text(), "the simulator")
        run = [*CLI, "mission", "run", str(path), "--speedup", str(SPEEDUP), "--quiet"]
        controller = subprocess.Popen(
            [*run, "--out", str(tmp_path / "run"), "--seed", str(seed)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        part = tmp_path / "run" / "mission.mcap.part"

        def k_in_log() -> bool:
            assert controller.poll() is None, controller.communicate()[1][-2000:]
            return part.exists() and logged_k(part, tmp_path / "probe.mcap") >= 3

        wait_for(k_in_log, "iteration 3 in the log")
        controller.send_signal(signal.SIGKILL)
        controller.wait(10)
        assert part.exists() and not (tmp_path / "run" / "mission.mcap").exists()
        before = recover(part, tmp_path / "killed.mcap")
        old = measurements(before.out)
        k_killed = max(it["k"] for it in iterations(before.out))
        assert k_killed >= 3 and old

        resumed = subprocess.run(
            [*CLI, "mission", "resume", str(part), "--out", str(tmp_path / "resumed")]
            + ["--speedup", str(SPEEDUP), "--json", "--quiet"],
            capture_output=True,
            text=True,
            timeout=300,
            check=False,
        )
        assert resumed.returncode == 0, resumed.stderr[-3000:]
    finally:
        sim.send_signal(signal.SIGINT)
        sim.wait(15)
    summary = json.loads(resumed.stdout.strip().splitlines()[-1])
    assert summary["completed"] and summary["vehicles_not_down"] == []
    assert {st["state"] for st in summary["vehicles"].values()} == {"landed"}
    assert f"resuming after iteration {k_killed}" in resumed.stderr
    log = Path(summary["log_path"])
    assert doctor(log).ok
    new = measurements(log)
    assert set(old) <= set(new)  # every measurement logged before the kill, at its time
    assert len(new) == summary["measurements"] > len(old)
    flown = iterations(log)
    assert [it["k"] for it in flown] == list(range(1, summary["iterations_total"] + 1))
    assert all("flight_time" in it for it in flown)  # the default planner, planned in flight


# ---------------------------------------------------------------------------------------------
class StopAfter(Progress):
    """Progress that cancels ``task`` (like Ctrl-C) once iteration ``k`` has been logged."""

    def __init__(self, k: int) -> None:
        super().__init__(quiet=True)
        self.k = k
        self.task: asyncio.Task[Any] | None = None

    def iteration(self, **fields: Any) -> None:
        super().iteration(**fields)
        if fields["k"] >= self.k and self.task is not None:
            self.task.cancel()


def spread_starts(spec: MissionSpec, rng: np.random.Generator) -> MissionSpec:
    """``spec`` with distinct random spawn points inside the example's square, 8 m apart."""
    pts: list[np.ndarray] = []
    while len(pts) < spec.vehicles.count:
        p = rng.uniform(10.0, 90.0, size=2)
        if all(np.linalg.norm(p - q) >= 8.0 for q in pts):
            pts.append(p)
    starts = tuple((float(n), float(e)) for n, e in pts)
    return dataclasses.replace(spec, vehicles=dataclasses.replace(spec.vehicles, starts=starts))


def without_last_iteration(src: Path, dst: Path) -> Path:
    """A copy of the log ``src`` whose last ``/ec/iteration`` never made it to disk."""
    with src.open("rb") as f, dst.open("wb") as out:
        reader = make_reader(f)
        writer = Writer(out)
        writer.start()
        for m in reader.iter_metadata():
            writer.add_metadata(m.name, dict(m.metadata))
        channels: dict[int, int] = {}
        last = max(
            msg.log_time for _, ch, msg in reader.iter_messages() if ch.topic == "/ec/iteration"
        )
        for schema, ch, msg in reader.iter_messages():
            if ch.id not in channels:
                sid = writer.register_schema(schema.name, schema.encoding, schema.data)
                channels[ch.id] = writer.register_channel(ch.topic, ch.message_encoding, sid)
            if not (ch.topic == "/ec/iteration" and msg.log_time == last):
                writer.add_message(channels[ch.id], msg.log_time, msg.data, msg.publish_time)
        writer.finish()
    return dst


@pytest.mark.slow  # two whole missions in memory
def test_interrupted_mission_resumes_and_the_new_log_continues_the_old(
    tmp_path: Path, seed: int, capsys: pytest.CaptureFixture[str]
) -> None:
    path = fast_mission(tmp_path, 14540, "fsync = true\n")  # appended to the last table, [log]
    spec = spread_starts(load_mission(path), np.random.default_rng(seed))
    assert spec.log["fsync"]
    resumed_at: dict[str, int] = {}
    first, second = tmp_path / "first", tmp_path / "second"
    first.mkdir()
    second.mkdir()

    async def scenario() -> tuple[dict[str, Any], dict[str, Any], Any]:
        interrupted: dict[str, Any] = {}
        async with airfield(sim_setup.sim_config(spec), seed) as here:
            # Stopped like Ctrl-C after iteration 3: every vehicle holds, lands and disarms.
            stop = StopAfter(3)
            stop.task = asyncio.create_task(
                here.mission(spec, first, progress=stop, reference=None, outcome=interrupted)
            )
            with pytest.raises(asyncio.CancelledError):
                await stop.task
            cont = load_continuation(first / "mission.mcap", speedup=1.0)
            resumed_at["k"] = cont.k
            summary = await here.mission(
                cont.spec, second, rng=np.random.default_rng(), reference=None, resume=cont
            )
        return interrupted["summary"], summary, cont

    stopped, summary, cont = virtual_time.run(scenario())
    old_log, new_log = first / "mission.mcap", second / "mission.mcap"
    assert stopped["error"] == "interrupted" and not stopped["completed"]
    old_iterations = iterations(old_log)
    k = resumed_at["k"]
    assert k == len(old_iterations) == 3 and not cont.complete
    # The default planner planned in flight: the resume replays those rounds (ECCore.fly).
    assert spec.planner.name == "info" and all("flight_time" in it for it in old_iterations)
    # Measurements of an iteration whose record was lost enter the estimator all the same.
    cut = load_continuation(without_last_iteration(old_log, tmp_path / "cut.mcap"), 1.0)
    last_batch = sum(1 for m in measurements(old_log) if m[1] == 3)
    assert cut.k == 2 and cut.orphans == last_batch > 0
    assert cut.measurements == len(measurements(old_log))
    # The vehicles were on the ground: the resumed mission armed and launched them again.
    assert event_kinds(new_log).count("takeoff") >= 1 and "resume" in event_kinds(new_log)
    outcome = {key: summary.get(key) for key in ("error", "iterations_total", "vehicles_lost")}
    assert summary["completed"] and summary["vehicles_not_down"] == [], outcome
    assert summary["iterations_total"] > k
    assert set(measurements(old_log)) <= set(measurements(new_log))
    new_iterations = iterations(new_log)
    assert all("flight_time" in it for it in new_iterations)
    for a, b in zip(old_iterations, new_iterations[:k], strict=True):
        assert a["timestamp"] == b["timestamp"] and a["phase"] == b["phase"]
        assert a["positions"] == b["positions"]
        assert a["flight_time"] == b["flight_time"] and a["goals"] == b["goals"]
        for p, q in zip(a["targets"], b["targets"], strict=True):
            assert p["north"] == pytest.approx(q["north"], abs=1e-6)
            assert p["east"] == pytest.approx(q["east"], abs=1e-6)
    assert [it["k"] for it in new_iterations] == list(range(1, summary["iterations_total"] + 1))
    assert doctor(new_log).ok
    with MissionLogReader(new_log) as reader:
        again = replay(reader)  # the new log alone rebuilds the final estimate
        assert "fsyncs" in reader.metadata()["writer"]  # [log] fsync reached the writer
    assert again["measurements"] == summary["measurements"]
    assert again["max_rel_mean_diff"] < 1e-5 and again["max_rel_variance_diff"] < 1e-5

    # A log whose mission converged has nothing left to fly: one message, exit 0.
    capsys.readouterr()
    assert main(["mission", "resume", str(new_log), "--out", str(tmp_path / "third")]) == 0
    err = capsys.readouterr().err
    assert "already completed" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "third" / "mission.mcap").exists()
    # A signing key that is not there stops the resume before anything is contacted or written.
    key = tmp_path / "gone.key"
    argv = ["mission", "resume", str(old_log), "--out", str(tmp_path / "fourth")]
    assert main([*argv, "--signing-key", str(key)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert str(key) in err[-1] and not (tmp_path / "fourth" / "mission.mcap").exists()


# ---------------------------------------------------------------------------------------------
def _foreign_mcap(path: Path) -> Path:
    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("x", "jsonschema", b"{}")
        cid = w.register_channel("/x", "json", sid)
        w.add_message(cid, 1, b"{}", 1)
        w.finish()
    return path


def _without_planner_stream(path: Path) -> Path:
    spec = load_mission(example_path("paper.toml"))
    with MissionLog(path, log_config(spec, None, {"kind": "mission"}), START):
        pass
    return path


@pytest.mark.parametrize(
    ("make", "problem"),
    [
        (lambda p: p, "no such file"),
        (lambda p: (p.write_text("hello"), p)[1], "not an MCAP file"),
        (_foreign_mcap, "not an ecfleet mission log"),
        (_without_planner_stream, "planner's random stream"),
    ],
    ids=["missing", "text", "foreign-mcap", "no-planner-stream"],
)
def test_bad_log_gives_one_line_and_a_non_zero_exit(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], make: Callable[[Path], Path], problem: str
) -> None:
    log = make(tmp_path / "log.mcap")
    code = main(["mission", "resume", str(log), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert code != 0 and len(err.splitlines()) == 1, err
    assert problem in err and "Traceback" not in err


def test_resume_refuses_to_overwrite_its_own_log(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = _without_planner_stream(tmp_path / "mission.mcap")
    assert main(["mission", "resume", str(log), "--out", str(tmp_path)]) == 2
    assert "choose another --out" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
def test_log_fsync_is_parsed_and_checked() -> None:
    path = example_path("paper.toml")
    assert load_mission(path).log["fsync"] is False
    assert load_mission(path, {"log": {"fsync": True}}).log["fsync"] is True
    with pytest.raises(ConfigError, match=r"log\.fsync.*true or false"):
        load_mission(path, {"log": {"fsync": 1}})


@pytest.mark.parametrize("fsync", [False, True])
def test_writer_fsyncs_after_flushes_only_when_asked(tmp_path: Path, fsync: bool) -> None:
    path = tmp_path / "m.mcap"
    with MissionLog(path, {"test": "fsync"}, START, flush_interval=0.01, fsync=fsync) as log:
        for i in range(50):
            log.reading(Reading(1, 0.1 * i, i, 0.0, 0.0, 1.0, -10.0))
        if fsync:
            wait_for(lambda: log.fsyncs >= 1, "a flush with fsync")
    with MissionLogReader(path) as reader:
        writer = reader.metadata()["writer"]
        assert sum(1 for _ in reader.messages("/readings")) == 50
    if fsync:
        assert int(writer["fsyncs"]) >= 1
    else:
        assert log.fsyncs == 0 and "fsyncs" not in writer
