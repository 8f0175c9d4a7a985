"""`ecfleet sweep` on a local Dask cluster: rows equal `ecfleet simulate`, summary, files, errors."""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
from pathlib import Path

import pytest

from ecfleet.missions.cli import main
from ecfleet.missions.run.sweep import parse_seeds, summarize


@pytest.mark.slow  # a local Dask cluster
def test_sweep_rows_equal_simulate_on_a_local_cluster(
    tmp_path: Path, seed: int, capsys: pytest.CaptureFixture[str]
) -> None:
    seeds = [seed % 10_000, seed % 10_000 + 1]
    out = tmp_path / "sweep"
    argv = ["sweep", "--seeds", f"{seeds[0]}-{seeds[1]}", "--planner", "maxvar"]
    argv += ["--planner", "paper", "--estimator", "bounded", "--workers", "2"]
    argv += ["--out", str(out), "--json", "--quiet"]
    assert main(argv) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads((out / "sweep.json").read_text())
    runs = printed["runs"]
    assert [(r["planner"], r["seed"]) for r in runs] == [
        (p, s) for p in ("maxvar", "paper") for s in seeds
    ]
    streamed = [json.loads(line) for line in (out / "runs.jsonl").read_text().splitlines()]
    assert sorted(streamed, key=lambda r: (r["planner"], r["seed"])) == runs
    # The real command in its own process (its BLAS set-up, as a user runs it), all at once.
    simulate = [
        subprocess.Popen(
            [sys.executable, "-m", "ecfleet.missions.cli", "simulate", "--json"]
            + ["--seed", str(r["seed"]), "--planner", r["planner"], "--estimator", "bounded"],
            stdout=subprocess.PIPE,
            text=True,
        )
        for r in runs
    ]
    for row, proc in zip(runs, simulate, strict=True):
        expected = json.loads(proc.communicate(timeout=300)[0])
        del expected["wall_s"]
        assert {k: row[k] for k in expected} == expected, f"{row['planner']} seed {row['seed']}"
        assert row["source"] == "preset:paper" and row["estimator"] == "bounded"
    groups = printed["summary"]["groups"]
    assert [g["planner"] for g in groups] == ["maxvar", "paper"]
    for g in groups:
        ratios = [r["coverage_cost_ratio"] for r in runs if r["planner"] == g["planner"]]
        assert g["runs"] == 2 and g["median_ratio"] == pytest.approx(statistics.median(ratios))
        assert g["max_ratio"] == max(ratios)
    assert printed["summary"]["overall"]["runs"] == 4


def test_summary_without_reference_and_shares() -> None:
    def row(ratio: float | None, phase2: int | None) -> dict[str, object]:
        return {
            "coverage_cost_ratio": ratio,
            "iterations_to_phase2": phase2,
            "completed": phase2 is not None,
            "distance_travelled": 1.0,
        }

    s = summarize([row(1.0, 10), row(1.02, 12), row(1.005, None)])
    assert s["within_1pct"] == pytest.approx(2 / 3) and s["max_ratio"] == 1.02
    assert s["median_iterations_to_phase2"] == 11 and s["reached_phase2"] == 2
    assert s["completed"] == 2
    blind = summarize([row(None, 10)])
    assert blind["median_ratio"] is None and blind["within_1pct"] is None


def test_seed_lists() -> None:
    assert parse_seeds("0-3,7,2") == [0, 1, 2, 3, 7]
    assert parse_seeds("5") == [5]


@pytest.mark.parametrize(
    ("argv", "field"),
    [
        (["--seeds", "9-3"], "--seeds"),
        (["--seeds", "a"], "--seeds"),
        (["--workers", "0"], "--workers"),
        (["--config", "/nonexistent/mission.toml"], "mission.toml"),
    ],
)
def test_bad_options_are_one_line_errors(
    argv: list[str], field: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["sweep", *argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and field in err, err
