"""Mission files: the shipped examples load; every bad field gives one line naming file, field and fix."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from ecfleet.errors import ConfigError
from ecfleet.missions.examples import example_path
from ecfleet.missions.files.config import load_mission, parse_mission, preset_mission

EXAMPLES = ["paper.toml", "hexagon.toml", "l-field.toml"]


@pytest.mark.parametrize("name", EXAMPLES)
def test_shipped_examples_load(name: str) -> None:
    spec = load_mission(example_path(name))
    assert spec.truth is not None
    assert len(spec.vehicle_ids) == spec.vehicles.count == len(spec.ports)
    # the expanded dict parses back to the same mission
    again = parse_mission({k: v for k, v in spec.to_dict().items()}, "round-trip")
    assert again.to_dict() | {"source": ""} == spec.to_dict() | {"source": ""}


def test_paper_example_is_the_paper_scaled_by_100() -> None:
    """The example flies the paper's field and area scaled by L = 100; the preset is the paper's.

    The example says only what an operator knows (the kernel is learned, the grid and the
    planner are derived from the area), so its estimator and planner are not the paper's.
    """
    spec = load_mission(example_path("paper.toml"))
    paper = preset_mission("paper")
    L = 100.0
    np.testing.assert_allclose(np.array(spec.vertices), np.array(paper.vertices) * L)
    assert spec.vehicles.count == paper.vehicles.count == 8
    assert spec.truth is not None and paper.truth is not None
    assert [b.width for b in spec.truth.bumps] == pytest.approx(
        [b.width * L**2 for b in paper.truth.bumps]
    )
    np.testing.assert_allclose(
        [b.centre for b in spec.truth.bumps], np.array([b.centre for b in paper.truth.bumps]) * L
    )
    assert [b.amplitude for b in spec.truth.bumps] == [b.amplitude for b in paper.truth.bumps]
    assert spec.truth.noise_std == paper.truth.noise_std == 0.5
    assert spec.estimator.learn  # the example learns its kernel
    # The preset keeps the paper's literal settings (Example 1 on the unit square).
    e, p = paper.estimator, paper.planner
    assert (e.kind, e.learn) == ("exact", ())
    assert (e.kernel_variance, e.kernel_width, e.noise_variance, e.grid_step) == (
        1.0,
        0.02,
        0.25,
        0.05,
    )
    assert (p.name, p.phase2_start, p.max_variance_over) == ("paper", "local", "grid")
    assert (p.step_mean, p.step_std, p.phase2_tolerance) == (0.1, 0.05, 1e-3)
    assert paper.flight.sampling == "arrival"
    assert spec.planner.sigma_c2 == p.sigma_c2 == p.sigma_delta2 == 0.1
    assert spec.planner.threshold == p.threshold == 0.3


BAD = [
    ("[domain]\nvertices = [[0,0],[1,1]]\n", "domain.vertices must have at least 3 points, got 2"),
    (
        "[domain]\nvertices = [[0,0],[10,10],[10,0],[0,10]]\n",
        "domain.vertices must describe a simple polygon",
    ),
    (
        "[domain]\nvertices = [[0,0],[100,0],[100,100],[0,100]]\n"
        "holes = [[[200,200],[210,200],[210,210]]]\n",
        "domain.holes must describe a simple polygon with >= 3 vertices, got a hole outside the "
        "outline",
    ),
    (
        "[estimator]\ngrid_step = 5.0\nnoise_variance = -0.25\n",
        "estimator.noise_variance must be a number in [1e-08, 1e+12]",
    ),
    ('[vehicles]\ncount = "eight"\n', "vehicles.count must be an integer, got 'eight'"),
    (
        "[vehicles]\ncount = 2\nstarts = [[5, 5], [500, 5]]\n",
        "vehicles.starts[1] [500, 5] lies outside the domain",
    ),
    (
        '[planner]\nname = "greedy"\n',
        "planner.name must be one of info, paper, maxvar; got 'greedy'",
    ),
    ('[mission]\nsampling = "sometimes"\n', "mission.sampling must be one of arrival, continuous"),
    ("[mission]\naltitud = 3\n", "mission.altitud is not a known field"),
    ("[truth]\nnoise_std = 1\n", "truth.bumps must be a non-empty list"),
    (
        "[truth]\nbumps = [{centre = [1], amplitude = 1, width = 1}]\n",
        "truth.bumps[0].centre must be a [north, east] pair",
    ),
    (
        "[vehicles]\ncount = 2\nports = [14540, 14540]\n",
        "vehicles.ports entries must be distinct, 14540 appears twice",
    ),
    ("this is not toml = = \n", "file is not valid TOML"),
    ("[link]\nposition_rate_hz = 100\n", "link.position_rate_hz must be a number in [1, 50] Hz"),
    ("[link]\nrealtime_stream = 1\n", "link.realtime_stream must be true or false, got 1"),
]


@pytest.mark.parametrize(("body", "message"), BAD, ids=[m.split(" ")[0] for _, m in BAD])
def test_bad_mission_files_give_one_line(tmp_path: Path, body: str, message: str) -> None:
    base = "[domain]\nvertices = [[0,0],[100,0],[100,100],[0,100]]\n"
    text = body if body.startswith("[domain]") or "toml" in body else base + body
    path = tmp_path / "m.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_mission(path)
    text = str(info.value)
    assert text.startswith(f"{path}: ")
    assert message in text
    assert "\n" not in text


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        load_mission(tmp_path / "nope.toml")


def test_link_position_rate_reaches_the_fleet_link(tmp_path: Path) -> None:
    from ecfleet.missions.run.runner import fleet_config

    path = tmp_path / "m.toml"
    path.write_text(example_path("paper.toml").read_text() + "\n[link]\nposition_rate_hz = 5\n")
    assert fleet_config(load_mission(path)).position_rate_hz == 5.0
    assert fleet_config(load_mission(example_path("paper.toml"))).position_rate_hz == 10.0


def test_link_realtime_stream_reaches_the_fleet_link(tmp_path: Path) -> None:
    from ecfleet.missions.run.runner import fleet_config

    path = tmp_path / "m.toml"
    path.write_text(example_path("paper.toml").read_text() + "\n[link]\nrealtime_stream = false\n")
    assert fleet_config(load_mission(path)).realtime_stream is False
    assert fleet_config(load_mission(example_path("paper.toml"))).realtime_stream is True


def test_sensor_range_defaults_from_the_truth_or_the_prior_and_reaches_the_link(
    tmp_path: Path,
) -> None:
    from ecfleet.missions.run.runner import fleet_config

    paper = load_mission(example_path("paper.toml"))
    # Bumps 20 + 20 + 5 + 5 = 50; noise 0.5: 10 noise std + a tenth of the peak either side.
    assert paper.sensor.range == (-10.0, 60.0)
    assert fleet_config(paper).reading_range == (-10.0, 60.0)
    text = example_path("paper.toml").read_text()
    no_truth = tmp_path / "no-truth.toml"
    no_truth.write_text(text[: text.index("\n[truth]\n")])  # [truth] and its bumps end the file
    assert "truth" not in tomllib.loads(no_truth.read_text())
    # The default prior, kernel_variance 1 + noise_variance 0.25: 1000 prior standard deviations.
    low, high = load_mission(no_truth).sensor.range
    assert high == -low == pytest.approx(1000 * 1.25**0.5)
    explicit = tmp_path / "explicit.toml"
    explicit.write_text(text + "\n[sensor]\nrange = [-1, 55]\n")
    spec = load_mission(explicit)
    assert spec.sensor.range == (-1.0, 55.0)
    assert spec.to_dict()["sensor"] == {"range": [-1.0, 55.0]}
