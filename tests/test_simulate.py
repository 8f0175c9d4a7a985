"""`ecfleet simulate`: the paper reproduction over several seeds, JSON keys, reproducibility, errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import shapely

from ecfleet.logs import topics as tp
from ecfleet.logs.reader import MissionLogReader
from ecfleet.missions.cli import main
from ecfleet.missions.files.config import preset_mission
from ecfleet.missions.run.simulate import run_simulation

KEYS = {
    "iterations_to_phase2",
    "iterations_total",
    "measurements",
    "coverage_cost_ratio",
    "rmse",
    "max_variance",
    "distance_travelled",
    "final_cost",
    "best_known_cost",
    "final_positions",
    "wall_s",
}


# Bounds on H/H* that hold for every seed. With the local Phase II start a run ends in the true
# field's best Lloyd basin (1.00-1.04) or its second one (1.11-1.15); over 300 seeds the paper
# planner's worst was 1.1618 and maxvar's (fewer readings before Phase II) 1.1991. A bound at the
# second basin fails about one run in 75; these bounds sit clear of both basins' tails and catch a
# planner or estimator that is broken, not a seed that found the second basin.
RATIO_BOUND = {"paper": 1.3, "maxvar": 1.4}


@pytest.mark.parametrize(
    "planner",
    [pytest.param("paper", marks=pytest.mark.slow), "maxvar"],  # paper: a long run
)
def test_paper_reproduction_over_seeds(planner: str, seed: int) -> None:
    spec = preset_mission("paper", {"planner": {"name": planner}})
    for s in range(seed, seed + 4):
        r = run_simulation(spec, np.random.default_rng(s), estimator_kind="bounded")
        assert r.iterations_to_phase2 is not None, f"seed {s} never reached phase II"
        assert r.completed, f"seed {s}: phase II did not converge"
        assert r.coverage_cost_ratio < RATIO_BOUND[planner], (
            f"seed {s}: H/H* = {r.coverage_cost_ratio:.4f}"
        )
        assert r.best_known_cost == pytest.approx(0.078321, abs=1e-4)
        assert r.measurements == 8 * r.iterations_total


@pytest.mark.slow  # long simulations
def test_maxvar_reaches_phase_two_sooner(seed: int) -> None:
    its = {}
    for planner in ("paper", "maxvar"):
        spec = preset_mission("paper", {"planner": {"name": planner}})
        its[planner] = np.median(
            [
                run_simulation(
                    spec, np.random.default_rng(s), estimator_kind="bounded"
                ).iterations_to_phase2
                for s in range(seed, seed + 3)
            ]
        )
    assert its["maxvar"] < 0.6 * its["paper"]


def test_simulate_json_has_the_documented_keys(
    capsys: pytest.CaptureFixture[str], seed: int
) -> None:
    assert (
        main(
            [
                "simulate",
                "--preset",
                "paper",
                "--seed",
                str(seed),
                "--estimator",
                "bounded",
                "--json",
            ]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= KEYS
    assert len(out["final_positions"]) == 8
    assert out["coverage_cost_ratio"] == pytest.approx(out["final_cost"] / out["best_known_cost"])


def test_same_seed_same_run(seed: int) -> None:
    spec = preset_mission("paper")
    a = run_simulation(spec, np.random.default_rng(seed))
    b = run_simulation(spec, np.random.default_rng(seed))
    np.testing.assert_array_equal(a.final_positions, b.final_positions)
    assert a.as_dict() == b.as_dict()


def test_lattice_sites_log_a_partition_that_tiles_the_square(tmp_path: Path) -> None:
    """Seed 7102 at N = 16 puts sites on the grid lattice; GEOS's partition raised on them."""
    path = tmp_path / "n16.mcap"
    argv = ["simulate", "--preset", "paper", "--vehicles", "16", "--planner", "maxvar"]
    argv += ["--phase2-start", "global", "--seed", "7102", "--no-reference", "--log", str(path)]
    assert main(argv) == 0
    with MissionLogReader(path) as reader:
        partitions = list(reader.messages(tp.PARTITION))
        assert partitions
        for message in partitions:
            cells = reader.cells(message)
            assert len(cells) == 16
            area = sum(shapely.Polygon(ring).area for ring in cells.values() if len(ring) >= 3)
            assert area == pytest.approx(1.0, rel=1e-9)


@pytest.mark.slow  # a child process
def test_custom_config_file(tmp_path: Path, seed: int) -> None:
    path = tmp_path / "tri.toml"
    # A 2 m triangle: the default 5 m separation does not fit four vehicles; fly it off, as
    # the paper preset does on its unit square.
    path.write_text(
        "[mission]\nseparation = 0.0\n"
        "[domain]\nvertices = [[0,0],[2,0],[1,1.7]]\n[vehicles]\ncount = 4\n"
        "[estimator]\nkernel_width = 0.05\ngrid_step = 0.1\n[planner]\nstep_mean = 0.2\nstep_std = 0.1\n"
        "[truth]\nbumps = [{centre = [1.0, 0.6], amplitude = 10.0, width = 0.1}]\n"
    )
    spec_out = subprocess.run(
        [
            sys.executable,
            "-m",
            "ecfleet.missions.cli",
            "simulate",
            "--config",
            str(path),
            "--seed",
            str(seed),
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=240,
        check=False,
    )
    assert spec_out.returncode == 0, spec_out.stderr
    out = json.loads(spec_out.stdout)
    assert len(out["final_positions"]) == 4
    assert out["coverage_cost_ratio"] >= 1.0 - 1e-3


@pytest.mark.slow  # a child process
def test_bad_config_is_one_line_exit_2(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("[domain]\nvertices = [[0,0],[1,1]]\n")
    proc = subprocess.run(
        [sys.executable, "-m", "ecfleet.missions.cli", "simulate", "--config", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0
    assert "domain.vertices must have at least 3 points, got 2" in proc.stderr
    assert "Traceback" not in proc.stderr
