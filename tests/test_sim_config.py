"""Simulator configuration: defaults, the mission TOML, overrides, validation and port collisions."""

from __future__ import annotations

import asyncio
import socket
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ecfleet.coverage.fields import paper_field
from ecfleet.coverage.validation import ConfigError
from ecfleet.fleet.mavlink.errors import PortInUse
from ecfleet.fleet.sim.config import SimConfig, VehicleSpec, default_starts, load_sim_config
from ecfleet.fleet.sim.simulator import FleetSimulator, home_of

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


def test_default_is_the_100m_paper_example() -> None:
    cfg = SimConfig.default(n_vehicles=4, base_port=14540)
    assert [v.port for v in cfg.vehicles] == [14540, 14541, 14542, 14543]
    assert cfg.system_ids == [1, 2, 3, 4]
    starts = np.array([[v.start_north, v.start_east] for v in cfg.vehicles])
    assert np.allclose(starts, [[50, 45.5], [50, 48.5], [50, 51.5], [50, 54.5]])
    points = np.array([[20.0, 20.0], [50.0, 50.0], [80.0, 20.0]])
    assert np.allclose(cfg.field(points), paper_field()(points / 100.0))
    assert (cfg.origin.latitude, cfg.origin.longitude, cfg.origin.altitude) == (
        45.4064,
        11.8768,
        30.0,
    )
    assert cfg.noise_std == 0.5 and cfg.sensor_rate_hz == 5.0 and cfg.gcs_port == 0
    assert (cfg.limits.max_speed, cfg.limits.max_accel, cfg.limits.max_climb) == (10.0, 4.0, 3.0)
    assert (cfg.limits.max_descent, cfg.limits.takeoff_altitude) == (2.0, 2.5)


def test_default_starts_are_centred_on_the_centroid() -> None:
    triangle = np.array([[0.0, 0.0], [30.0, 0.0], [0.0, 60.0]])
    starts = default_starts(triangle, 5)
    assert np.allclose(starts.mean(axis=0), [10.0, 20.0])
    assert np.allclose(np.diff(starts[:, 1]), 3.0) and np.allclose(starts[:, 0], 10.0)


def test_mission_file_sections(tmp_path: Path) -> None:
    cfg = load_sim_config(_write(tmp_path, MISSION))
    assert cfg.origin == (45.5, 11.9, 42.0)
    assert [v.port for v in cfg.vehicles] == [15000, 15001, 15002]
    assert np.allclose(
        [[v.start_north, v.start_east] for v in cfg.vehicles], [[100, 47], [100, 50], [100, 53]]
    )
    assert np.allclose(cfg.field(np.array([[20.0, 30.0], [150.0, 60.0]])), [20.0, 5.0], atol=1e-3)
    assert (cfg.noise_std, cfg.sensor_rate_hz, cfg.gcs_port) == (0.25, 2.0, 14550)
    assert (cfg.limits.max_speed, cfg.limits.max_accel, cfg.limits.takeoff_altitude) == (
        6.0,
        3.0,
        4.0,
    )


def test_explicit_lists_and_overrides(tmp_path: Path) -> None:
    text = MISSION.replace(
        "base_port = 15000",
        "ports = [16000, 16010, 16020]\nsystem_ids = [11, 12, 13]\nstarts = [[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]",
    )
    cfg = load_sim_config(_write(tmp_path, text))
    assert cfg.vehicles == (
        VehicleSpec(11, 16000, 1.0, 2.0),
        VehicleSpec(12, 16010, 3.0, 4.0),
        VehicleSpec(13, 16020, 5.0, 6.0),
    )
    fewer = load_sim_config(_write(tmp_path, text), n_vehicles=2, base_port=17000, gcs_port=0)
    assert [(v.system_id, v.port) for v in fewer.vehicles] == [(11, 17000), (12, 17001)]
    assert fewer.gcs_port == 0
    with pytest.raises(
        ConfigError, match=r"vehicles.ports must have at least 5 entries \(one per vehicle\), got 3"
    ):
        load_sim_config(_write(tmp_path, text), n_vehicles=5)


def test_absent_truth_uses_paper_field_on_the_domain_and_empty_bumps_disable_it(
    tmp_path: Path,
) -> None:
    cfg = load_sim_config(
        _write(tmp_path, "[domain]\nvertices = [[0, 0], [50, 0], [50, 50], [0, 50]]\n")
    )
    assert np.allclose(cfg.field(np.array([[10.0, 10.0]])), paper_field()(np.array([[0.2, 0.2]])))
    assert load_sim_config(_write(tmp_path, "[truth]\nbumps = []\n")).field is None


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "[domain]\nvertices = [[0.0, 0.0], [1.0, 0.0]]",
            "domain.vertices must have at least 3 points, got 2",
        ),
        ("[origin]\nlatitude = 123.0", "origin.latitude must be a number in [-90, 90], got 123.0"),
        ("[vehicles]\ncount = 0", "vehicles.count must be >= 1, got 0"),
        ("[vehicles]\nsystem_ids = [1, 1, 2, 3]", "vehicles.system_ids entries must be distinct"),
        ("[truth]\nnoise_std = -1.0", "truth.noise_std must be >= 0, got -1.0"),
        ("[sim]\nmax_speed = 0", "sim.max_speed must be > 0, got 0"),
        (
            "[[truth.bumps]]\ncentre = [1.0]\namplitude = 1.0\nwidth = 1.0",
            "truth.bumps[0].centre must be a [north, east] pair",
        ),
        (
            "[[truth.bumps]]\ncentre = [1.0, 2.0]\namplitude = 1.0\nwidth = -4.0",
            "truth.bumps[0].width must be > 0, got -4.0",
        ),
        ("[sim\nmax_speed = 1", "file is not valid TOML"),
    ],
)
def test_bad_fields_name_file_and_field(tmp_path: Path, text: str, message: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_sim_config(path)
    assert str(info.value).startswith(f"{path}: {message}")
    assert info.value.exit_code == 2


def test_missing_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot be read"):
        load_sim_config(tmp_path / "nope.toml")


def test_home_is_the_origin_displaced_by_the_spawn() -> None:
    cfg = SimConfig.default(n_vehicles=2)
    a, b = (home_of(cfg, v) for v in cfg.vehicles)
    assert a.altitude == b.altitude == cfg.origin.altitude
    assert a.latitude == pytest.approx(b.latitude, abs=1e-9)  # same north
    metres_per_deg_lon = 111_320 * np.cos(np.radians(cfg.origin.latitude))
    assert (b.longitude - a.longitude) * metres_per_deg_lon == pytest.approx(3.0, rel=1e-2)


def test_taken_local_port_raises_port_in_use_and_releases_the_others(
    rng: np.random.Generator,
) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        busy = taken.getsockname()[1]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.bind(("127.0.0.1", 0))
            free = probe.getsockname()[1]
        base = SimConfig.default(n_vehicles=2)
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
            assert exc.port == busy and exc.exit_code == 2
        else:
            raise AssertionError("PortInUse not raised")
    # The first vehicle's port was released again.
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as again:
        again.bind(("127.0.0.1", free))
