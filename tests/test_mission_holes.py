"""A mission over MAVLink on a non-convex area with no-fly zones: it flies around them, fenced out of them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import shapely

from ecfleet.coverage.domain import Domain
from ecfleet.fleet.mavlink.codec import mavlink
from ecfleet.fleet.mavlink.frames import Geodetic, MissionFrame
from ecfleet.logs.reader import MissionLogReader
from ecfleet.missions.ec.motion import Trajectory
from ecfleet.missions.examples import example_path
from ecfleet.missions.files.config import load_mission
from ecfleet.missions.files.specs import MissionSpec
from ecfleet.missions.run.fence import fence_margin, hole_fences
from ecfleet.missions.run.runner import ECMission, GeofenceViolation

from support.harness import Flight, fly, short_mission

M = mavlink
# A 200 m L (its north-east quarter cut away), a 40 m no-fly zone in the east arm and a
# 20 m x 30 m one in the north arm (too small to keep after the fence's 16 m margin).
OUTLINE = ((0.0, 0.0), (200.0, 0.0), (200.0, 100.0), (100.0, 100.0), (100.0, 200.0), (0.0, 200.0))
HOLES = (
    ((20.0, 110.0), (60.0, 110.0), (60.0, 150.0), (20.0, 150.0)),
    ((110.0, 30.0), (130.0, 30.0), (130.0, 60.0), (110.0, 60.0)),
)


def _events(summary: dict) -> list[dict]:
    with MissionLogReader(Path(summary["log_path"])) as reader:
        return [m.data for m in reader.messages("/events")]


def test_hole_fences_shrink_each_hole_by_the_margin_and_drop_the_ones_that_vanish() -> None:
    frame = MissionFrame(Geodetic(45.4, 11.9, 20.0))
    area = Domain.from_vertices(OUTLINE, holes=HOLES).polygon
    exclusions, vanished = hole_fences(area, 16.0, frame)
    assert vanished == [1]
    (polygon,) = exclusions
    local = [frame.from_geodetic(Geodetic(lat, lon, 20.0))[:2] for lat, lon in polygon]
    assert sorted((round(n, 3), round(e, 3)) for n, e in local) == sorted(
        [(36.0, 126.0), (44.0, 126.0), (44.0, 134.0), (36.0, 134.0)]
    )
    assert hole_fences(shapely.Polygon(OUTLINE), 16.0, frame) == ([], [])


def _assert_flown_inside(spec: MissionSpec, flight: Flight) -> None:
    """The mission ended, every vehicle landed, and neither a setpoint nor a position the
    vehicles reported left the area (positions within the arrival tolerance)."""
    domain = spec.domain()
    assert flight.error is None, flight.error
    assert flight.summary["vehicles_not_down"] == [] and flight.summary["iterations_total"] > 1
    for v, t in flight.truth.items():
        assert t.landed and not t.armed, (v, t)
    tolerance = spec.flight.arrival_tolerance
    with MissionLogReader(Path(flight.summary["log_path"])) as reader:
        setpoints = [m.data for m in reader.messages("/setpoints")]
        telemetry = [
            m.data
            for v in flight.sim.vehicle_ids
            for m in reader.messages(f"/vehicle/{v}/telemetry")
        ]
    assert setpoints and telemetry
    # Every setpoint in the area, and the way from each to the next one of its vehicle too.
    points = np.array([(s["north"], s["east"]) for s in setpoints])
    assert domain.distance_outside(points).max() <= 1e-6
    grown = domain.polygon.buffer(1e-6)
    for v in flight.sim.vehicle_ids:
        mine = np.array([(s["north"], s["east"]) for s in setpoints if s["vehicle"] == v])
        legs = shapely.linestrings(np.stack([mine[:-1], mine[1:]], axis=1))
        assert shapely.covers(grown, legs).all()
    # No position the vehicles reported lies in a no-fly zone beyond the arrival tolerance.
    fixes = np.array([(t["north"], t["east"]) for t in telemetry])
    holes = shapely.MultiPolygon([shapely.Polygon(h) for h in spec.holes])
    inside_holes = shapely.contains_xy(holes, fixes[:, 0], fixes[:, 1])
    depth = np.where(inside_holes, shapely.distance(holes.boundary, shapely.points(fixes)), 0.0)
    assert depth.max() <= tolerance
    # Nor beyond the outline: the references brake for a wall within the acceleration the
    # vehicles have, so they follow them to it (a reference that turned and braked at once
    # asked for 4.5 m/s^2 of vehicles that have 4, and one ran 1.6 m past the wall).
    assert domain.distance_outside(fixes).max() <= tolerance


def test_a_mission_on_an_l_with_two_holes_stays_inside_and_lands(tmp_path: Path, seed: int) -> None:
    overrides = short_mission()
    overrides["planner"]["max_iterations"] = 60  # a minute of flying: many legs, round the holes
    overrides["domain"] = {
        "vertices": [list(p) for p in OUTLINE],
        "holes": [[list(p) for p in h] for h in HOLES],
    }
    spec = load_mission(example_path("paper.toml"), overrides)
    domain = spec.domain()
    assert spec.holes == HOLES
    assert not domain.is_convex
    # No H/H*: the geodesic best-known cost of a field is minutes of computation on a
    # clean machine, and these tests are about where the vehicles fly.
    flight = fly(spec, tmp_path / "out", seed, reference=None)
    _assert_flown_inside(spec, flight)
    tolerance = spec.flight.arrival_tolerance
    # The vehicles' own fence: the area grown by the margin, the big hole shrunk by it.
    margin = fence_margin(tolerance, spec.sim)
    origin = Geodetic(*spec.origin)
    frame = MissionFrame(origin)
    for v in flight.sim.vehicle_ids:
        vehicle = flight.sim.vehicle(v)
        assert vehicle.geofence.breaches == 0
        fence = vehicle.mission.fence
        excluded = [i for i in fence if i.command == M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION]
        assert len(excluded) == 4
        corners = [
            frame.from_geodetic(Geodetic(i.latitude, i.longitude, origin.altitude))[:2]
            for i in excluded
        ]
        hole = shapely.Polygon(HOLES[0])
        no_fly = shapely.Polygon(corners)
        assert hole.contains(no_fly)
        assert hole.exterior.distance(no_fly.exterior) >= margin - 0.02
    events = _events(flight.summary)
    warned = [e["message"] for e in events if e.get("name") == "geofence" and e["level"] == 3]
    assert len(warned) == 1 and warned[0].startswith("hole 1 is no wider than twice")


def test_the_geojson_example_flies_inside_its_field_and_lands(tmp_path: Path, seed: int) -> None:
    """``missions/examples/l-field.toml`` as shipped (its area a GeoJSON file: an L with a
    farmhouse and a pond; the same area as a QGC plan is checked in test_mission_area_files),
    over MAVLink for a minute of flying."""
    spec = load_mission(example_path("l-field.toml"), {"planner": {"max_iterations": 240}})
    assert len(spec.holes) == 2 and not spec.domain().is_convex
    _assert_flown_inside(spec, fly(spec, tmp_path / "out", seed, reference=None))


def test_the_track_check_refuses_a_reference_leg_across_a_hole() -> None:
    domain = Domain.from_vertices(OUTLINE, holes=HOLES)
    # Two samples on either side of the 40 m hole, both in the area: the leg between crosses it.
    positions = np.array([[[15.0, 130.0]], [[65.0, 130.0]]])
    track = Trajectory(np.array([0.0, 0.05]), positions, np.zeros_like(positions))
    assert domain.contains(positions.reshape(-1, 2)).all()
    with pytest.raises(GeofenceViolation, match="for vehicle 7 leaves the domain"):
        ECMission._check_legs(domain, track, [7])
    round_it = np.array([[[15.0, 130.0]], [[15.0, 160.0]]])  # beside the hole: fine
    ECMission._check_legs(domain, Trajectory(track.times, round_it, round_it * 0.0), [7])
