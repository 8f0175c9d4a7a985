"""Simulator configuration from mission files: one reader, the shared defaults, overrides, ports."""

from __future__ import annotations

import asyncio
import socket
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import shapely

from ecfleet.coverage.fields import paper_field
from ecfleet.errors import ConfigError
from ecfleet.fleet.mavlink.errors import PortInUse
from ecfleet.fleet.mavlink.frames import Geodetic
from ecfleet.fleet.sim.config import SimConfig, VehicleSpec
from ecfleet.fleet.sim.simulator import FleetSimulator, home_of
from ecfleet.missions.cli import build_parser
from ecfleet.missions.cli.exits import exit_code
from ecfleet.missions.cli.sim import PX4_GCS_PORT, sim_config_from_args
from ecfleet.missions.examples import example_path
from ecfleet.missions.files.config import load_mission
from ecfleet.missions.run.sim_setup import default_starts, example_sim_config, sim_config

from support.ports import free_udp_port

EXAMPLES = sorted(p.name for p in example_path().parent.glob("*.toml"))

MISSION = """
[mission]
name = "paper-100m"
altitude = 10.0

[origin]
latitude = 45.5
longitude = 11.9
altitude = 42.0

[domain]
vertices = [[0.0, 0.0], [200.0, 0.0], [200.0, 100.0], [0.0, 100.0]]

[vehicles]
count = 3
host = "127.0.0.1"
base_port = 15000

[estimator]
kind = "exact"
kernel_width = 400.0
grid_step = 10.0

[truth]
noise_std = 0.25
sensor_rate_hz = 2.0
[[truth.bumps]]
centre = [20.0, 30.0]
amplitude = 20.0
width = 400.0
[[truth.bumps]]
centre = [150.0, 60.0]
amplitude = 5.0
width = 900.0

[sim]
max_speed = 6.0
max_accel = 3.0
max_climb = 2.0
max_descent = 1.5
takeoff_altitude = 4.0
gcs_port = 14550
"""


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "mission.toml"
    path.write_text(text)
    return path


def _sim(*argv: str) -> SimConfig:
    return sim_config_from_args(build_parser().parse_args(["sim", *argv]))


@pytest.mark.parametrize("name", EXAMPLES)
def test_sim_simulate_and_mission_run_read_every_example_alike(name: str) -> None:
    """`sim --config F` builds its simulator from the MissionSpec `simulate` and `mission run` fly."""
    path = example_path(name)
    cfg = _sim("--config", str(path))
    spec = load_mission(path)  # what `simulate --config F` and `mission run F` read
    assert spec.truth is not None and cfg.field is not None
    assert len(cfg.vehicles) == spec.vehicles.count
    assert cfg.system_ids == spec.vehicle_ids
    assert [v.port for v in cfg.vehicles] == spec.ports
    assert cfg.host == spec.vehicles.host
    assert cfg.origin == Geodetic(*spec.origin)
    np.testing.assert_array_equal(cfg.field.centres, [b.centre for b in spec.truth.bumps])
    np.testing.assert_array_equal(cfg.field.amplitudes, [b.amplitude for b in spec.truth.bumps])
    np.testing.assert_array_equal(cfg.field.widths, [b.width for b in spec.truth.bumps])
    assert (cfg.noise_std, cfg.sensor_rate_hz) == (spec.truth.noise_std, spec.truth.sensor_rate_hz)
    assert cfg.limits.max_speed == spec.sim.max_speed
    assert cfg.gcs_port == (spec.sim.gcs_port or PX4_GCS_PORT)  # PX4 SITL's unless the file says
    domain = shapely.Polygon(spec.vertices)
    starts = [(v.start_north, v.start_east) for v in cfg.vehicles]
    assert all(domain.covers(shapely.Point(p)) for p in starts)
    if spec.vehicles.starts:
        assert starts == list(spec.vehicles.starts)


def test_sim_without_config_is_the_shipped_paper_example() -> None:
    cfg = _sim()
    spec = load_mission(example_path("paper.toml"))
    assert cfg.system_ids == spec.vehicle_ids == list(range(1, 9))
    assert [v.port for v in cfg.vehicles] == spec.ports
    starts = np.array([[v.start_north, v.start_east] for v in cfg.vehicles])
    # The mission's start formation: an east-west line through the centroid, 1.2 x the 5 m
    # mission.separation apart.
    assert spec.flight.separation == 5.0
    line = np.column_stack([np.full(8, 50.0), 50.0 + 6.0 * (np.arange(8) - 3.5)])
    np.testing.assert_allclose(starts, line)
    np.testing.assert_allclose(starts, spec.vehicles.starts)
    points = np.array([[20.0, 20.0], [50.0, 50.0], [80.0, 20.0]])
    np.testing.assert_allclose(cfg.field(points), paper_field()(points / 100.0))
    assert cfg.origin == Geodetic(45.4064, 11.8768, 30.0)
    assert (cfg.noise_std, cfg.sensor_rate_hz, cfg.gcs_port) == (0.5, 5.0, 14550)


def test_command_line_overrides(tmp_path: Path) -> None:
    cfg = _sim("--vehicles", "2", "--base-port", "17000", "--host", "localhost", "--gcs-port", "0")
    assert [(v.system_id, v.port) for v in cfg.vehicles] == [(1, 17000), (2, 17001)]
    assert cfg.host == "localhost" and cfg.gcs_port == 0
    # 14550 is a vehicle's port: no GCS link unless asked for (another port).
    assert _sim("--vehicles", "3", "--base-port", "14549").gcs_port == 0
    assert _sim("--vehicles", "3", "--base-port", "14549", "--gcs-port", "15000").gcs_port == 15000
    local = _sim("--vehicles", "3", "--local-base-port", "18000")
    assert [v.local_port for v in local.vehicles] == [18000, 18001, 18002]
    for bad in ("65534", "80"):  # three ports past 65535, or below 1024
        with pytest.raises(ConfigError, match="--local-base-port must leave room for 3 ports"):
            _sim("--vehicles", "3", "--local-base-port", bad)
    assert example_sim_config(3, 16000).system_ids == [1, 2, 3]


def test_default_starts_are_centred_on_the_centroid() -> None:
    triangle = np.array([[0.0, 0.0], [30.0, 0.0], [0.0, 60.0]])
    starts = default_starts(triangle, 5)
    assert np.allclose(starts.mean(axis=0), [10.0, 20.0])
    assert np.allclose(np.diff(starts[:, 1]), 3.0) and np.allclose(starts[:, 0], 10.0)


def test_mission_file_sections(tmp_path: Path) -> None:
    cfg = _sim("--config", str(_write(tmp_path, MISSION)))
    assert cfg.origin == Geodetic(45.5, 11.9, 42.0)
    assert [v.port for v in cfg.vehicles] == [15000, 15001, 15002]
    # No starts in the file: the start formation, 1.2 x the default 5 m separation apart.
    assert np.allclose(
        [[v.start_north, v.start_east] for v in cfg.vehicles], [[100, 44], [100, 50], [100, 56]]
    )
    assert np.allclose(cfg.field(np.array([[20.0, 30.0], [150.0, 60.0]])), [20.0, 5.0], atol=1e-3)
    assert (cfg.noise_std, cfg.sensor_rate_hz, cfg.gcs_port) == (0.25, 2.0, 14550)
    assert (cfg.limits.max_speed, cfg.limits.max_accel, cfg.limits.takeoff_altitude) == (
        6.0,
        3.0,
        4.0,
    )


def test_explicit_lists_and_their_conflicts(tmp_path: Path) -> None:
    text = MISSION.replace(
        "base_port = 15000",
        "ports = [16000, 16010, 16020]\nsystem_ids = [11, 12, 13]\n"
        "starts = [[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]",
    )
    path = str(_write(tmp_path, text))
    cfg = _sim("--config", path)
    assert cfg.vehicles == (
        VehicleSpec(11, 16000, 1.0, 2.0),
        VehicleSpec(12, 16010, 3.0, 4.0),
        VehicleSpec(13, 16020, 5.0, 6.0),
    )
    # `simulate --vehicles 2` refuses a three-entry list the same way
    with pytest.raises(
        ConfigError, match=r"vehicles.ports must have 2 entries \(one per vehicle\), got 3"
    ):
        _sim("--config", path, "--vehicles", "2")
    with pytest.raises(ConfigError, match="--base-port cannot move them"):
        _sim("--config", path, "--base-port", "17000")


def test_a_mission_without_truth_is_refused_unless_sensorless(tmp_path: Path) -> None:
    path = str(_write(tmp_path, MISSION[: MISSION.index("[truth]")]))
    with pytest.raises(ConfigError) as info:
        _sim("--config", path)
    assert str(info.value).startswith(f"{path}: truth is missing;") and "--no-sensor" in str(
        info.value
    )
    assert _sim("--config", path, "--no-sensor").field is None
    assert sim_config(load_mission(example_path("paper.toml")), sensor=False).field is None


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        (MISSION, "", "domain.vertices is missing"),
        ("max_speed = 6.0", "max_spede = 6.0", "sim.max_spede is not a known field"),
        ("[sim]", "[simulator]", "simulator is not a known field"),
        (
            "max_speed = 6.0",
            "max_speed = 0",
            "sim.max_speed must be a number in (0, 50] m/s, got 0",
        ),
        ("gcs_port = 14550", "gcs_port = 15001", "sim.gcs_port must be 0 (off) or a free port"),
        (
            "altitude = 42.0",
            "altitude = 1e300",
            "origin.altitude must be a number in [-500, 10000]",
        ),
        (
            "amplitude = 5.0",
            "amplitude = 1e200",
            "truth.bumps[1].amplitude must be a number in (0, 1e+06]",
        ),
        (
            "base_port = 15000",
            "starts = [[1, 1], [2, 2], [900, 1]]",
            "vehicles.starts[2] [900, 1] lies outside",
        ),
    ],
)
def test_bad_files_are_refused_like_mission_run(
    tmp_path: Path, old: str, new: str, message: str
) -> None:
    """`sim --config` refuses exactly what `mission run` refuses, with the same line."""
    assert old in MISSION
    path = _write(tmp_path, MISSION.replace(old, new, 1))
    with pytest.raises(ConfigError) as sim_error:
        _sim("--config", str(path))
    with pytest.raises(ConfigError) as run_error:
        load_mission(path)
    assert str(sim_error.value) == str(run_error.value)
    assert str(sim_error.value).startswith(f"{path}: ") and message in str(sim_error.value)


def test_missing_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        _sim("--config", str(tmp_path / "nope.toml"))


def test_home_is_the_origin_displaced_by_the_spawn() -> None:
    cfg = example_sim_config(2)
    a, b = (home_of(cfg, v) for v in cfg.vehicles)
    assert a.altitude == b.altitude == cfg.origin.altitude
    assert a.latitude == pytest.approx(b.latitude, abs=1e-9)  # same north
    metres_per_deg_lon = 111_320 * np.cos(np.radians(cfg.origin.latitude))
    # The paper example's two starts: 1.2 x its 5 m separation apart, east-west.
    first, second = cfg.vehicles
    assert first.start_north == second.start_north
    assert second.start_east - first.start_east == pytest.approx(6.0)
    assert (b.longitude - a.longitude) * metres_per_deg_lon == pytest.approx(6.0, rel=1e-2)


def test_taken_local_port_raises_port_in_use_and_releases_the_others(
    rng: np.random.Generator,
) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        busy = taken.getsockname()[1]
        free = free_udp_port()
        base = example_sim_config(2)
        cfg = replace(
            base,
            vehicles=(
                replace(base.vehicles[0], local_port=free),
                replace(base.vehicles[1], local_port=busy),
            ),
        )

        async def main() -> None:
            async with FleetSimulator(cfg, rng=rng):
                raise AssertionError("bound a taken port")

        try:
            asyncio.run(main())
        except PortInUse as exc:
            assert exc.port == busy and exit_code(exc) == 2
        else:
            raise AssertionError("PortInUse not raised")
    # The first vehicle's port was released again.
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as again:
        again.bind(("127.0.0.1", free))


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (("--gcs-port", "70000"), "ecfleet sim: --gcs-port must be <= 65535, got 70000"),
        (("--gcs-port", "14541"), "ecfleet sim: --gcs-port must be 0 (off) or a free port"),
        (("--vehicles", "1000"), "ecfleet sim: --vehicles must be <= 254, got 1000"),
        (("--base-port", "65530"), "ecfleet sim: --base-port must be <= 65528, got 65530"),
        (("--host", "not a host!"), "ecfleet sim: --host must be an IP address or a host name"),
        # Vehicle i would bind 14540 + i, where the ground station listens for it.
        (
            ("--local-base-port", "14538"),
            "ecfleet sim: --local-base-port binds ports 14538..14545, which include 14540",
        ),
        (
            ("--local-base-port", "14549", "--vehicles", "2"),
            "include 14550, a port the vehicles send to",
        ),
    ],
)
def test_a_bad_command_line_value_blames_the_option_not_the_mission_file(
    argv: tuple[str, ...], message: str
) -> None:
    with pytest.raises(ConfigError) as info:
        _sim(*argv)
    assert str(info.value).startswith(message) or message in str(info.value), str(info.value)
    assert "paper.toml" not in str(info.value)


def test_the_same_values_from_the_file_blame_the_file(tmp_path: Path) -> None:
    path = tmp_path / "m.toml"
    path.write_text(example_path("paper.toml").read_text().replace("count = 8", "count = 1000"))
    with pytest.raises(ConfigError, match=r"m\.toml: vehicles\.count must be <= 254"):
        _sim("--config", str(path))
