"""`ecfleet log ...` on a mission log (from `ecfleet simulate --log` when available) and on broken files."""

from __future__ import annotations

import csv
import io
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import shapely
from mcap.reader import make_reader

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.logs.writer import MissionLog
from ecfleet.records import FleetEvent, IterationRecord, Reading, Telemetry

from support.cli import run_cli

LAM, WIDTH, NOISE, STEP = 1.0, 200.0, 0.25, 10.0
VERTICES = [[0.0, 0.0], [60.0, 0.0], [60.0, 80.0], [0.0, 80.0]]
BUMPS = [
    {"centre": [15.0, 20.0], "amplitude": 20.0, "width": 300.0},
    {"centre": [45.0, 60.0], "amplitude": 5.0, "width": 300.0},
]


def _config() -> dict:
    return {
        "mission": {
            "name": "synthetic",
            "altitude": 10.0,
            "altitude_step": 2.0,
            "sampling": "arrival",
            "arrival_tolerance": 1.0,
            "step_timeout": 30.0,
            "end_action": "land",
            "min_vehicles": 2,
        },
        "origin": {"latitude": 45.4064, "longitude": 11.8768, "altitude": 30.0},
        "domain": {"vertices": VERTICES},
        "vehicles": {"count": 3, "host": "127.0.0.1", "base_port": 14540},
        "estimator": {
            "kind": "exact",
            "kernel_variance": LAM,
            "kernel_width": WIDTH,
            "noise_variance": NOISE,
            "grid_step": STEP,
        },
        "planner": {
            "name": "paper",
            "activation": "linear",
            "threshold": 0.3,
            "sigma_c2": 0.1,
            "sigma_delta2": 0.1,
            "step_mean": 10.0,
            "step_std": 5.0,
            "phase2_tolerance": 0.5,
            "max_iterations": 400,
            "seed": 0,
        },
        "truth": {"noise_std": 0.5, "sensor_rate_hz": 5.0, "bumps": BUMPS},
        "log": {"estimate_interval": 1},
    }


def _posterior(x: np.ndarray, y: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact GP posterior with zero prior mean (the paper's estimator and variance)."""

    def k(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return LAM * np.exp(-((a[:, None, :] - b[None, :, :]) ** 2).sum(-1) / WIDTH)

    chol = np.linalg.cholesky(k(x, x) + NOISE * np.eye(len(x)))
    kq = k(x, q)
    alpha = np.linalg.solve(chol, kq)
    return kq.T @ np.linalg.solve(chol.T, np.linalg.solve(chol, y)), LAM - (alpha**2).sum(0)


def _synthetic_log(path: Path, rng: np.random.Generator) -> None:
    domain = Domain.from_vertices(VERTICES)
    grid = QuadratureGrid.from_domain(domain, STEP)
    vehicles = [1, 2, 3]
    pos = rng.uniform([5, 5], [55, 75], size=(3, 2))
    xs, ys = [], []
    with MissionLog(path, _config(), 1_700_000_000_000_000_000) as log:
        for k in range(1, 9):
            t = float(k)
            pos = np.clip(pos + rng.normal(0, 5, size=pos.shape), [0, 0], [60, 80])
            for j, v in enumerate(vehicles):
                value = float(rng.normal(5.0, 1.0))
                log.measurement(t, k, v, pos[j], value)
                xs.append(pos[j])
                ys.append(value)
                for s in range(
                    5 if (v, k) != (2, 4) else 0
                ):  # vehicle 2 goes silent at iteration 4
                    ts = t + 0.2 * s
                    log.telemetry(
                        Telemetry(
                            v,
                            ts,
                            int(ts * 1000),
                            pos[j, 0],
                            pos[j, 1],
                            -10.0,
                            0,
                            0,
                            0,
                            45.4,
                            11.8,
                            40.0,
                            "OFFBOARD",
                            True,
                            "IN_AIR",
                            True,
                        )
                    )
            mean, var = _posterior(np.array(xs), np.array(ys), grid.points)
            log.iteration(
                t,
                IterationRecord(
                    k=k,
                    phase=1 if k < 6 else 2,
                    complete=False,
                    a=1.0 / k,
                    max_variance=float(var.max()),
                    mean_variance=float(var.mean()),
                    min_variance=float(var.min()),
                    estimated_cost=10.0 / k,
                    vehicles=tuple(vehicles),
                    positions=pos,
                    targets=pos,
                    measurements=len(xs),
                ),
            )
            log.estimate(t, k, grid, mean, var)
            cells = [
                shapely.box(0, 0, 20, 80),
                shapely.box(20, 0, 40, 80),
                shapely.box(40, 0, 60, 80),
            ]
            log.partition(t, k, vehicles, cells)
            if k == 6:
                log.event(FleetEvent(t, "info", "phase", "phase II started"))
        log.summary({"final_cost": 1.0, "iterations_total": 8})


@pytest.fixture(scope="module")
def mission_log(tmp_path_factory: pytest.TempPathFactory, request: pytest.FixtureRequest) -> Path:
    path = tmp_path_factory.mktemp("log") / "mission.mcap"
    seed = int(request.config.ecfleet_seed)  # type: ignore[attr-defined]
    assert run_cli("simulate", "--preset", "paper", "--seed", str(seed), "--log", str(path))[0] == 0
    return path


@pytest.fixture(scope="module")
def synthetic_log(tmp_path_factory: pytest.TempPathFactory, request: pytest.FixtureRequest) -> Path:
    """A log with telemetry in which vehicle 2 goes silent for one iteration."""
    path = tmp_path_factory.mktemp("synthetic") / "mission.mcap"
    _synthetic_log(path, np.random.default_rng(int(request.config.ecfleet_seed)))  # type: ignore[attr-defined]
    return path


def test_info_json(mission_log: Path) -> None:
    rc, out, err = run_cli("log", "info", str(mission_log), "--json")
    assert rc == 0, err
    d = json.loads(out)
    topics = {row["topic"]: row for row in d["topics"]}
    assert {"/ec/iteration", "/ec/estimate", "/ec/measurements"} <= topics.keys()
    assert all(row["sequence_gaps"] == 0 for row in d["topics"])
    assert d["iterations"] == topics["/ec/iteration"]["count"] > 0
    assert d["dropped"] == 0 and d["closed_cleanly"] is True and d["summary"]
    assert [p["phase"] for p in d["phases"]] == sorted(p["phase"] for p in d["phases"])
    rc, text, _ = run_cli("log", "info", str(mission_log))
    assert rc == 0 and "/ec/iteration" in text


def test_info_reports_telemetry_gaps(synthetic_log: Path) -> None:
    rc, out, err = run_cli("log", "info", str(synthetic_log), "--json")
    assert rc == 0, err
    d = json.loads(out)
    assert d["vehicle_gaps"]["2"]["gaps"] >= 1 and d["vehicle_gaps"]["1"]["gaps"] == 0


def test_export_csv_and_ndjson(mission_log: Path, tmp_path: Path) -> None:
    rc, out, err = run_cli(
        "log", "export", str(mission_log), "--topic", "/ec/iteration", "--format", "csv"
    )
    assert rc == 0, err
    rows = list(csv.DictReader(io.StringIO(out)))
    assert rows and {"k", "positions.0.north", "timestamp.sec", "log_time"} <= rows[0].keys()
    target = tmp_path / "est.ndjson"
    rc, _, err = run_cli(
        "log",
        "export",
        str(mission_log),
        "--topic",
        "/ec/estimate",
        "--format",
        "ndjson",
        "--out",
        str(target),
    )
    assert rc == 0, err
    lines = [json.loads(line) for line in target.read_text().splitlines()]
    assert lines and isinstance(lines[0]["data"]["data"], str)
    rc, _, err = run_cli("log", "export", str(mission_log), "--topic", "/nope")
    assert rc == 2 and err.count("\n") == 1 and "no topic" in err


def test_plot_writes_pngs(mission_log: Path, tmp_path: Path) -> None:
    rc, out, err = run_cli("log", "plot", str(mission_log), "--out", str(tmp_path / "fig"))
    assert rc == 0, err
    paths = [Path(p) for p in out.split()]
    assert {p.name for p in paths} == {
        "variance_gradient.png",
        "variance_history.png",
        "voronoi.png",
        "trajectories.png",
        "cost_and_distance.png",
    }
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in paths)
    rc, _, err = run_cli(
        "log", "plot", str(mission_log), "--out", str(tmp_path / "f2"), "--iteration", "100000"
    )
    assert rc == 2 and "no estimate logged at iteration 100000" in err


def test_doctor_and_recover_on_complete_log(mission_log: Path, tmp_path: Path) -> None:
    rc, out, err = run_cli("log", "doctor", str(mission_log), "--json")
    assert rc == 0, out + err
    assert json.loads(out)["ok"] is True
    rc, out, _ = run_cli("log", "recover", str(mission_log), "-o", str(tmp_path / "copy.mcap"))
    assert rc == 0 and "complete" in out


def test_doctor_warns_on_out_of_order_log_times(tmp_path: Path) -> None:
    """A reading held for the next position is logged at its (earlier) receive time: legal MCAP."""
    path = tmp_path / "order.mcap"
    with MissionLog(path, _config(), 1_700_000_000_000_000_000) as log:
        for received in (1.0, 2.0, 1.5, 3.0):
            log.reading(Reading(1, 5.0, int(received * 1000), received, 10.0, 20.0, -10.0))
    rc, out, err = run_cli("log", "doctor", str(path), "--json")
    report = json.loads(out)
    assert rc == 0 and report["ok"] is True, out + err
    assert any("/readings: log_time goes backwards 1 times" in w for w in report["warnings"])
    rc, out, _ = run_cli("log", "doctor", str(path), "--strict-message-order", "--json")
    assert rc == 1 and any("goes backwards" in p for p in json.loads(out)["problems"])


def test_replay_matches_logged_estimate(mission_log: Path) -> None:
    rc, out, err = run_cli("log", "replay", str(mission_log), "--json")
    assert rc == 0, err
    r = json.loads(out)
    assert r["measurements"] > 0
    # The Grid stores float32: agreement is limited to float32 rounding of the values.
    assert r["max_rel_mean_diff"] < 1e-5 and r["max_rel_variance_diff"] < 1e-5


def _first_chunk_end(path: Path) -> int:
    """Offset just past the first chunk: a cut there keeps one whole chunk, whatever the seed."""
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.chunk_indexes
    first = min(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    return int(first.chunk_start_offset + first.chunk_length)


@pytest.mark.parametrize("kind", ["truncated", "empty", "random", "text", "missing", "directory"])
def test_broken_files_give_one_line_errors(
    mission_log: Path, tmp_path: Path, kind: str, rng: np.random.Generator
) -> None:
    """A damaged MCAP file exits 1 (`recover` salvages it: 3); a missing or foreign one is bad
    input, exit 2, for every `log` command alike."""
    path = tmp_path / f"{kind}.mcap"
    data = mission_log.read_bytes()
    content = {
        "truncated": data[: _first_chunk_end(mission_log) + 1],
        "empty": b"",
        "random": rng.bytes(4096),
        "text": b"[mission]\nname = 'x'\n",
        "missing": None,
        "directory": None,
    }[kind]
    if content is not None:
        path.write_bytes(content)
    if kind == "directory":
        path.mkdir()
    for cmd in (
        ["info"],
        ["plot", "--out", str(tmp_path / "p")],
        ["export", "--topic", "/events"],
        ["replay"],
        ["doctor"],
        ["recover"],
    ):
        rc, out, err = run_cli("log", cmd[0], str(path), *cmd[1:])
        assert "Traceback" not in err
        if kind != "truncated":
            assert rc == 2 and not out, (cmd, rc, out)
        elif cmd[0] == "recover":
            assert rc == 3 and "recovered" in out and not err, err
            continue
        elif cmd[0] == "doctor":
            assert rc == 1 and "cut short" in out and not err, (out, err)
            continue
        else:
            assert rc == 1, (cmd, rc)
        assert err.count("\n") == 1 and err.startswith("ecfleet: error: "), (cmd, err)


def test_recover_refuses_a_bad_output_path(mission_log: Path, tmp_path: Path) -> None:
    for out in (str(mission_log), str(tmp_path / "no" / "such" / "dir.mcap")):
        rc, _, err = run_cli("log", "recover", str(mission_log), "-o", out)
        assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert not list(tmp_path.iterdir())


@pytest.mark.slow  # a child process per case
@pytest.mark.parametrize(
    ("cmd", "code"),
    [
        (["info"], 0),
        (["info", "--json"], 0),
        (["export", "--topic", "/ec/iteration"], 0),
        (["export", "--topic", "/ec/estimate", "--format", "ndjson"], 0),
        (["replay"], 0),
        (["doctor"], 0),
        (["doctor", "--json"], 0),
        (["recover", "-o", "{tmp}/copy.mcap"], 0),
        (["plot", "--out", "{tmp}/fig", "--iteration", "1"], 0),
    ],
    ids=lambda v: "-".join(v).replace("/", "") if isinstance(v, list) else str(v),
)
def test_a_closed_stdout_ends_quietly(
    mission_log: Path, tmp_path: Path, cmd: list[str], code: int
) -> None:
    """`ecfleet log info F | head`: the reader has gone, the command ends without a traceback.

    The pipe's read end is closed before the command starts, so every write fails with
    EPIPE, whenever it happens.
    """
    argv = [a.replace("{tmp}", str(tmp_path)) for a in cmd]
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        done = subprocess.run(
            [sys.executable, "-m", "ecfleet.missions.cli", "log", argv[0], str(mission_log)]
            + argv[1:],
            stdout=write_end,
            stderr=subprocess.PIPE,
            text=True,
            timeout=600,
            check=False,
        )
    finally:
        os.close(write_end)
    assert done.stderr == "" and done.returncode == code, done.stderr[-2000:]
    if argv[0] == "recover":  # the work is done even though nobody reads the report
        assert (tmp_path / "copy.mcap").stat().st_size > 0


@pytest.mark.slow  # a child process per case
def test_a_closed_stdout_keeps_the_verdict(mission_log: Path, tmp_path: Path) -> None:
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(mission_log.read_bytes()[: _first_chunk_end(mission_log) + 1])
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        done = subprocess.run(
            [sys.executable, "-m", "ecfleet.missions.cli", "log", "doctor", str(cut)],
            stdout=write_end,
            stderr=subprocess.PIPE,
            text=True,
            timeout=600,
            check=False,
        )
    finally:
        os.close(write_end)
    assert done.stderr == "" and done.returncode == 1, done.stderr[-2000:]


def test_flight_history_is_the_logged_cost_and_the_legs_between_iterations(
    mission_log: Path,
) -> None:
    from ecfleet.logs import topics as tp
    from ecfleet.logs.reader import MissionLogReader
    from ecfleet.missions.review.plots import flight_history

    with MissionLogReader(mission_log) as reader:
        iterations = sorted(reader.messages(tp.ITERATION), key=lambda m: m.log_time)
        t, cost, flown = flight_history(reader, iterations)
    assert t[0] == 0.0 and np.all(np.diff(t) >= 0.0)
    assert cost.tolist() == [m.data["estimated_cost"] for m in iterations]
    assert flown[0] == 0.0 and np.all(np.diff(flown) >= 0.0) and flown[-1] > 0.0
    first, second = (
        {p["vehicle"]: np.array([p["north"], p["east"]]) for p in m.data["positions"]}
        for m in iterations[:2]
    )
    legs = sum(float(np.hypot(*(second[v] - first[v]))) for v in second if v in first)
    assert flown[1] == pytest.approx(legs, rel=1e-12)


def test_replay_fits_a_learned_prior_again_where_the_planner_did(tmp_path: Path) -> None:
    """The planner refitted its learned prior after iteration 3's readings (``refitted`` in
    ``/ec/iteration``): the replay refits there too and agrees with the logged estimate; a
    replay of the readings alone would not (the refit moves the next scheduled fit). Fixed
    readings: whether a refit moves the prior beyond the adoption tolerance depends on them."""
    rng = np.random.default_rng(7)
    from ecfleet.missions.files.build import build_model
    from ecfleet.missions.files.config import parse_mission

    config = _config()
    config["estimator"] = {"kind": "exact", "grid_step": STEP}  # every prior value learned
    spec = parse_mission(config, "test")
    domain = Domain.from_vertices(VERTICES)
    batches = [rng.uniform([0, 0], [60, 80], (n, 2)) for n in (30, 30, 15, 15)]
    field = lambda p: sum(  # noqa: E731
        b["amplitude"] * np.exp(-((p - b["centre"]) ** 2).sum(1) / b["width"]) for b in BUMPS
    )
    values = [field(p) + 0.5 * rng.standard_normal(len(p)) for p in batches]

    def estimate(refit_after: int | None):
        est = build_model(spec).estimator
        for k, (p, y) in enumerate(zip(batches, values, strict=True), start=1):
            est.update(p, y)
            if k == refit_after:
                est.refit()
        return est

    logged, unmarked = estimate(3), estimate(None)
    grid = QuadratureGrid.from_domain(domain, STEP)
    path = tmp_path / "refit.mcap"
    with MissionLog(path, config, 1_700_000_000_000_000_000) as log:
        for k, (p, y) in enumerate(zip(batches, values, strict=True), start=1):
            for point, value in zip(p, y, strict=True):
                log.measurement(float(k), k, 1, point, float(value))
            log.iteration(
                float(k),
                IterationRecord(
                    k=k,
                    phase=1,
                    complete=False,
                    a=1.0,
                    max_variance=1.0,
                    mean_variance=1.0,
                    min_variance=1.0,
                    estimated_cost=1.0,
                    vehicles=(1,),
                    positions=p[:1],
                    targets=p[:1],
                    measurements=sum(len(b) for b in batches[:k]),
                    refitted=k == 3,
                ),
            )
        log.estimate(4.0, 4, grid, logged.mean_, logged.variance_)
    rc, out, err = run_cli("log", "replay", str(path), "--json")
    assert rc == 0, err
    r = json.loads(out)
    assert r["measurements"] == 90
    assert r["max_rel_mean_diff"] < 1e-5 and r["max_rel_variance_diff"] < 1e-5
    # Without the refit the fits differ (at 60 and 90 readings, not 60 and 75), and so does
    # the estimate: the mark is what the replay needs.
    scale = np.abs(logged.mean_).max()
    assert np.abs(unmarked.mean_ - logged.mean_).max() > 1e-4 * scale
