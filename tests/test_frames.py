"""Mission frame and per-vehicle local frames: round trips and agreement with pymap3d's geodetic path."""

from __future__ import annotations

import numpy as np
import pymap3d
import pytest

from ecfleet.errors import ParameterError
from ecfleet.fleet.mavlink.frames import Geodetic, MissionFrame

ORIGIN = Geodetic(45.4064, 11.8768, 30.0)


def _points(rng: np.random.Generator, n: int, span: float) -> np.ndarray:
    """Random mission-frame [north, east, down] points within ``span`` metres, shape (n, 3)."""
    p = rng.uniform(-span, span, size=(n, 3))
    p[:, 2] = rng.uniform(-120.0, 5.0, size=n)
    return p


def test_geodetic_round_trip(rng: np.random.Generator) -> None:
    frame = MissionFrame(ORIGIN)
    for n, e, d in _points(rng, 20, 3000.0):
        g = frame.to_geodetic(n, e, d)
        assert frame.from_geodetic(g) == pytest.approx((n, e, d), abs=1e-6)


def test_vectorised_geodetic_matches_scalar(rng: np.random.Generator) -> None:
    frame = MissionFrame(ORIGIN)
    pts = _points(rng, 7, 500.0)
    lat, lon, alt = frame.to_geodetic_many(pts)
    for i, (n, e, d) in enumerate(pts):
        g = frame.to_geodetic(n, e, d)
        assert (lat[i], lon[i], alt[i]) == pytest.approx(
            (g.latitude, g.longitude, g.altitude), abs=1e-9
        )


def test_local_mission_round_trip(rng: np.random.Generator) -> None:
    frame = MissionFrame(ORIGIN)
    spawn = rng.uniform(-200.0, 200.0, size=2)
    vehicle_origin = frame.to_geodetic(spawn[0], spawn[1], 0.0)
    for n, e, d in _points(rng, 20, 1000.0):
        local = frame.mission_to_local(vehicle_origin, n, e, d)
        assert frame.local_to_mission(vehicle_origin, *local) == pytest.approx((n, e, d), abs=1e-6)


def test_rigid_transform_agrees_with_geodetic_path(rng: np.random.Generator) -> None:
    """The cached rigid map equals going through latitude/longitude/altitude with pymap3d."""
    frame = MissionFrame(ORIGIN)
    vehicle_origin = frame.to_geodetic(
        *rng.uniform(-2000.0, 2000.0, size=2), rng.uniform(-3.0, 3.0)
    )
    for x, y, z in _points(rng, 20, 2000.0):
        lat, lon, alt = pymap3d.ned2geodetic(
            x, y, z, vehicle_origin.latitude, vehicle_origin.longitude, vehicle_origin.altitude
        )
        expected = frame.from_geodetic(Geodetic(float(lat), float(lon), float(alt)))
        assert frame.local_to_mission(vehicle_origin, x, y, z) == pytest.approx(expected, abs=1e-5)


def test_vehicles_with_different_origins_reach_the_same_point(rng: np.random.Generator) -> None:
    """Each vehicle flies to its own local coordinates, and all of them land on one geodetic point."""
    frame = MissionFrame(ORIGIN)
    target = (37.0, -12.5, -10.0)
    spawns = [(50.0 + 3.0 * i, 47.0 - 9.0 * i) for i in range(4)] + [
        tuple(rng.uniform(-300, 300, 2))
    ]
    reached = []
    locals_ = []
    for n0, e0 in spawns:
        origin = frame.to_geodetic(n0, e0, 0.0)
        local = frame.mission_to_local(origin, *target)
        locals_.append(local)
        lat, lon, alt = pymap3d.ned2geodetic(
            *local, origin.latitude, origin.longitude, origin.altitude
        )
        reached.append(frame.from_geodetic(Geodetic(float(lat), float(lon), float(alt))))
    for point in reached:
        assert point == pytest.approx(target, abs=1e-6)
    # ... while their local coordinates differ by (about) their spawn offsets.
    offsets = np.array(locals_)[:, :2] + np.array(spawns)
    assert np.allclose(offsets, np.array(target[:2]), atol=0.05)


def test_geodetic_is_validated() -> None:
    with pytest.raises(ParameterError, match="The 'latitude' parameter of Geodetic must be"):
        Geodetic(91.0, 0.0, 0.0)
    with pytest.raises(ParameterError, match="'origin' parameter of MissionFrame"):
        MissionFrame((45.0, 11.0, 30.0))  # type: ignore[arg-type]
