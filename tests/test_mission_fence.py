"""The mission runner uploads the mission area as every vehicle's own geofence before take-off."""

from __future__ import annotations

from pathlib import Path

import pytest
from shapely.geometry import Point, Polygon

from ecfleet.fleet.mavlink.codec import mavlink
from ecfleet.fleet.mavlink.frames import Geodetic, MissionFrame
from ecfleet.fleet.sim import mission as sim_mission
from ecfleet.logs.reader import MissionLogReader
from ecfleet.missions.examples import example_path
from ecfleet.missions.files.config import load_mission
from ecfleet.missions.run.fence import FENCE_MARGIN, area_fence, fence_margin

from support.harness import fly, short_mission

M = mavlink


def _events(summary: dict) -> list[dict]:
    with MissionLogReader(Path(summary["log_path"])) as reader:
        return [m.data for m in reader.messages("/events")]


def test_the_area_fence_is_the_domain_grown_by_the_margin() -> None:
    frame = MissionFrame(Geodetic(45.4, 11.9, 20.0))
    square = Polygon([(0, 0), (0, 100), (100, 100), (100, 0)])
    vertices = area_fence(square, 4.0, frame)
    assert len(vertices) == 4
    local = [frame.from_geodetic(Geodetic(lat, lon, 20.0))[:2] for lat, lon in vertices]
    assert sorted((round(n, 3), round(e, 3)) for n, e in local) == sorted(
        [(-4.0, -4.0), (-4.0, 104.0), (104.0, 104.0), (104.0, -4.0)]
    )


def test_the_area_fence_contains_a_home_outside_the_domain() -> None:
    frame = MissionFrame(Geodetic(45.4, 11.9, 20.0))
    square = Polygon([(0, 0), (0, 100), (100, 100), (100, 0)])
    vertices = area_fence(square, 4.0, frame, homes=[(-30.0, 50.0), (50.0, 50.0)])
    local = Polygon([frame.from_geodetic(Geodetic(lat, lon, 20.0))[:2] for lat, lon in vertices])
    assert local.contains(square) and local.contains(Point(-30.0, 50.0))
    assert local.exterior.distance(Point(-30.0, 50.0)) == pytest.approx(4.0, abs=1e-3)


def test_every_vehicle_stores_the_area_fence_and_the_mission_still_lands(
    tmp_path: Path, seed: int
) -> None:
    spec = load_mission(example_path("paper.toml"), short_mission())
    assert spec.flight.upload_fence  # the default
    flight = fly(spec, tmp_path / "out", seed)
    assert flight.error is None, flight.error
    assert flight.summary["completed"] and flight.summary["vehicles_not_down"] == []
    for v, t in flight.truth.items():
        assert t.landed and not t.armed, (v, t)
    margin = fence_margin(spec.flight.arrival_tolerance, spec.sim)
    # A vehicle braking from full speed stops inside: v^2 / 2a beyond the tolerance, and more.
    stopping = spec.sim.max_speed**2 / (2.0 * spec.sim.max_accel)
    assert margin == pytest.approx(spec.flight.arrival_tolerance + stopping + FENCE_MARGIN)
    for v in flight.sim.vehicle_ids:
        vehicle = flight.sim.vehicle(v)
        fence = vehicle.mission.fence
        assert len(fence) >= 3
        assert {i.command for i in fence} == {M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION}
        assert vehicle.geofence.breaches == 0  # the controller's own fence held them inside
        # The fence lies the margin outside the domain, in the mission frame.
        origin = Geodetic(*spec.origin)
        frame = MissionFrame(origin)
        corners = [
            frame.from_geodetic(Geodetic(i.latitude, i.longitude, origin.altitude)) for i in fence
        ]
        domain = Polygon(spec.vertices)
        fence_polygon = Polygon([(n, e) for n, e, _ in corners])
        assert fence_polygon.contains(domain)
        gap = domain.exterior.distance(fence_polygon.exterior)
        assert gap >= margin - 0.02  # the 1e-7 degree encoding; more where a home is outside
    stored = [e for e in _events(flight.summary) if e.get("name") == "geofence"]
    assert stored and "stored by 2 of 2 vehicles" in stored[-1]["message"]


def test_a_refused_fence_is_a_warning_and_the_mission_flies_on(
    tmp_path: Path, seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    refuse = (lambda item: M.MAV_MISSION_DENIED, lambda items: M.MAV_MISSION_DENIED)
    monkeypatch.setitem(sim_mission._CHECKS, M.MAV_MISSION_TYPE_FENCE, refuse)
    spec = load_mission(example_path("paper.toml"), short_mission())
    flight = fly(spec, tmp_path / "out", seed)
    assert flight.error is None, flight.error
    assert flight.summary["completed"]
    for t in flight.truth.values():
        assert t.landed and not t.armed
    assert all(not flight.sim.vehicle(v).mission.fence for v in flight.sim.vehicle_ids)
    events = [e for e in _events(flight.summary) if e.get("name") == "geofence"]
    warnings = [e for e in events if "refused" in e["message"]]
    assert len(warnings) == 2 and "MAV_MISSION_DENIED" in warnings[0]["message"]
    assert "stored by 0 of 2 vehicles" in events[-1]["message"]


def test_upload_fence_false_uploads_nothing(tmp_path: Path, seed: int) -> None:
    overrides = short_mission()
    overrides["mission"] = {"upload_fence": False}
    spec = load_mission(example_path("paper.toml"), overrides)
    flight = fly(spec, tmp_path / "out", seed)
    assert flight.error is None and flight.summary["completed"]
    assert all(not flight.sim.vehicle(v).mission.fence for v in flight.sim.vehicle_ids)
    assert not [e for e in _events(flight.summary) if e.get("name") == "geofence"]
