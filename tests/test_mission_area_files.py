"""Survey areas as operators draw them: GeoJSON and QGroundControl plans, holes, the origin at the centroid.

The shipped example ``l-field.geojson`` (an L-shaped field with a farmhouse and a pond) and the
same area drawn as a QGroundControl plan (``tests/data/l-field.plan``) must give one mission
area; every bad area is refused in one line naming the field.
"""

from __future__ import annotations

import copy
import json
import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import shapely

from ecfleet.errors import ConfigError
from ecfleet.fleet.mavlink.frames import Geodetic, MissionFrame
from ecfleet.logs.reader import MissionLogReader
from ecfleet.logs.writer import MissionLog
from ecfleet.missions.examples import example_path
from ecfleet.missions.files.build import log_config
from ecfleet.missions.files.config import load_mission, parse_mission
from ecfleet.missions.files.geo_area import CIRCLE_VERTICES
from ecfleet.missions.files.specs import MissionSpec
from ecfleet.missions.review.logged import logged_spec
from ecfleet.missions.run.sim_setup import default_starts, sim_config

DATA = Path(__file__).parent / "data"
GEOJSON = example_path("l-field.geojson")
PLAN = DATA / "l-field.plan"
FLEET = "[vehicles]\ncount = 3\n"


def _mission(tmp: Path, area: Any, *, name: str = "area.geojson", extra: str = "") -> Path:
    """A mission file ``m.toml`` whose [domain] is the area file ``name`` holding ``area``."""
    (tmp / name).write_text(area if isinstance(area, str) else json.dumps(area))
    path = tmp / "m.toml"
    path.write_text(f'[domain]\nfile = "{name}"\n{FLEET}{extra}')
    return path


def _geometry() -> dict[str, Any]:
    doc = json.loads(GEOJSON.read_text())
    geometry = doc["features"][0]["geometry"]
    assert isinstance(geometry, dict)
    return geometry


def _rings(spec: MissionSpec) -> list[np.ndarray]:
    return [np.asarray(spec.vertices), *(np.asarray(h) for h in spec.holes)]


def _same_area(a: MissionSpec, b: MissionSpec, tol: float) -> None:
    """The two specs' outline and holes agree vertex by vertex within ``tol`` metres."""
    assert len(a.holes) == len(b.holes)
    for ra, rb in zip(_rings(a), _rings(b), strict=True):
        assert ra.shape == rb.shape
        assert np.max(np.abs(ra - rb)) < tol


def test_a_geojson_polygon_as_geometry_feature_collection_or_multipolygon_is_one_area(
    tmp_path: Path,
) -> None:
    geometry = _geometry()
    multi = {"type": "MultiPolygon", "coordinates": [geometry["coordinates"]]}
    feature = {"type": "Feature", "properties": {}, "geometry": geometry}
    forms = {
        "geometry": geometry,
        "feature": feature,
        "collection": {"type": "FeatureCollection", "features": [feature]},
        "multipolygon": {"type": "Feature", "properties": None, "geometry": multi},
    }
    specs = {}
    for name, doc in forms.items():
        (tmp_path / name).mkdir()
        specs[name] = load_mission(_mission(tmp_path / name, doc))
    first = specs["geometry"]
    assert len(first.holes) == 2 and not first.domain().is_convex
    for spec in specs.values():
        _same_area(spec, first, 1e-9)
        assert spec.origin == first.origin
    # The L: two arms of 200 m, 80 m and 90 m wide, minus a 25 m x 30 m farmhouse and a pond.
    outline = shapely.Polygon(first.vertices)
    assert outline.area == pytest.approx(200 * 80 + 120 * 90, rel=1e-4)
    assert first.domain().area == pytest.approx(outline.area - 750.0 - 1000.0, rel=0.05)


def test_the_plan_and_the_geojson_of_one_field_give_one_area_within_centimetres(
    tmp_path: Path,
) -> None:
    from_geojson = load_mission(example_path("l-field.toml"))
    text = example_path("l-field.toml").read_text().replace("l-field.geojson", PLAN.name)
    shutil.copy(PLAN, tmp_path / PLAN.name)
    (tmp_path / "l-field-plan.toml").write_text(text)
    from_plan = load_mission(tmp_path / "l-field-plan.toml")
    assert from_plan.origin[:2] == pytest.approx(from_geojson.origin[:2], abs=1e-9)
    _same_area(from_plan, from_geojson, 0.01)
    assert from_plan.domain().area == pytest.approx(from_geojson.domain().area, abs=0.1)


def test_without_an_origin_the_mission_frame_is_centred_on_the_outline_centroid(
    tmp_path: Path,
) -> None:
    spec = load_mission(_mission(tmp_path, _geometry()))
    centroid = shapely.Polygon(spec.vertices).centroid
    assert math.hypot(centroid.x, centroid.y) < 0.05  # metres
    assert spec.origin[2] == 30.0  # the default altitude
    # Each vertex is where the one geodetic conversion puts its latitude and longitude.
    frame = MissionFrame(Geodetic(*spec.origin))
    lon, lat = _geometry()["coordinates"][0][2]
    n, e, _ = frame.from_geodetic(Geodetic(lat, lon, spec.origin[2]))
    assert spec.vertices[2] == pytest.approx((n, e), abs=1e-6)


def test_a_given_origin_is_used(tmp_path: Path) -> None:
    origin = "[origin]\nlatitude = 45.347\nlongitude = 11.958\naltitude = 12.0\n"
    spec = load_mission(_mission(tmp_path, _geometry(), extra=origin))
    assert spec.origin == (45.347, 11.958, 12.0)
    frame = MissionFrame(Geodetic(*spec.origin))
    lon, lat = _geometry()["coordinates"][0][0]
    n, e, _ = frame.from_geodetic(Geodetic(lat, lon, 12.0))
    assert spec.vertices[0] == pytest.approx((n, e), abs=1e-6)
    assert n > 10.0 and e > 30.0  # the field lies north-east of this origin
    # Only the altitude given: the centroid still places the frame.
    alone = load_mission(_mission(tmp_path, _geometry(), extra="[origin]\naltitude = 12.0\n"))
    assert alone.origin[2] == 12.0
    assert math.hypot(*shapely.Polygon(alone.vertices).centroid.coords[0]) < 0.05


def _plan(polygons: list[Any], circles: list[Any]) -> dict[str, Any]:
    plan = json.loads(PLAN.read_text())
    plan["geoFence"]["polygons"] = polygons
    plan["geoFence"]["circles"] = circles
    return dict(plan)


def test_plan_circles_are_regular_polygons_on_the_safe_side(tmp_path: Path) -> None:
    base = json.loads(PLAN.read_text())["geoFence"]["polygons"]
    outline = base[0]
    pond = {"inclusion": False, "circle": {"center": [45.34845, 11.95905], "radius": 15.0}}
    spec = load_mission(_mission(tmp_path, _plan([outline], [pond]), name="f.plan"))
    (hole,) = spec.holes
    assert len(hole) == CIRCLE_VERTICES
    frame = MissionFrame(Geodetic(*spec.origin))
    n, e, _ = frame.from_geodetic(Geodetic(45.34845, 11.95905, spec.origin[2]))
    # The no-fly polygon contains the circle: its edges are at least the radius from the centre.
    ring = shapely.Polygon(hole)
    assert ring.exterior.distance(shapely.Point(n, e)) == pytest.approx(15.0, abs=1e-6)
    assert ring.contains(shapely.Point(n, e).buffer(15.0 - 1e-6, quad_segs=64))
    # An inclusion circle is the outline: its vertices lie on the circle, the polygon inside.
    field = {"inclusion": True, "circle": {"center": [45.3481, 11.9595], "radius": 80.0}}
    round_spec = load_mission(_mission(tmp_path, _plan([], [field, pond]), name="c.plan"))
    radii = np.hypot(*np.asarray(round_spec.vertices).T)
    assert radii == pytest.approx(80.0, abs=1e-6)  # the origin is the circle's centre
    assert len(round_spec.holes) == 1


def _one_line(path: Path) -> str:
    with pytest.raises(ConfigError) as info:
        load_mission(path)
    text = str(info.value)
    assert "\n" not in text and text.startswith(f"{path}: ")
    return text[len(f"{path}: ") :]


def _ring(*pts: tuple[float, float]) -> list[list[float]]:
    """A closed GeoJSON ring of [lon, lat] offsets (metres / 1e5 degrees) around the field."""
    ring = [[11.9585 + e * 1e-5, 45.3472 + n * 1e-5] for n, e in pts]
    return [*ring, ring[0]]


SQUARE = _ring((0, 0), (0, 100), (100, 100), (100, 0))
BAD_GEOJSON = {
    "point": ({"type": "Point", "coordinates": [11.9, 45.3]}, "type must be 'Polygon' or a"),
    "line-feature": (
        {"type": "Feature", "geometry": {"type": "LineString", "coordinates": SQUARE}},
        "geometry.type must be 'Polygon'",
    ),
    "two-features": (
        {
            "type": "FeatureCollection",
            "features": [
                {"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [SQUARE]}}
            ]
            * 2,
        },
        "features must hold exactly one feature",
    ),
    "two-polygons": (
        {"type": "MultiPolygon", "coordinates": [[SQUARE], [SQUARE]]},
        "coordinates must hold exactly one polygon",
    ),
    "lat-lon-swapped": (
        {"type": "Polygon", "coordinates": [[[45.3, 11.9], [45.3, 95.0], [45.4, 11.9]]]},
        "coordinates[0][1] must be [longitude, latitude] in degrees",
    ),
    "string-position": (
        {"type": "Polygon", "coordinates": [[[11.9, 45.3], "here", [11.91, 45.31]]]},
        "coordinates[0][1] must be a [longitude, latitude] pair",
    ),
    "self-intersecting": (
        {"type": "Polygon", "coordinates": [_ring((0, 0), (100, 100), (100, 0), (0, 100))]},
        "must describe a simple polygon with >= 3 vertices, got a self-intersecting polygon",
    ),
    "zero-area": (
        {"type": "Polygon", "coordinates": [_ring((0, 0), (50, 50), (100, 100))]},
        "must enclose a non-zero area; the outline is",
    ),
    "hole-outside": (
        {"type": "Polygon", "coordinates": [SQUARE, _ring((200, 200), (200, 210), (210, 210))]},
        "got a hole outside the outline",
    ),
    "hole-crosses-the-outline": (
        {
            "type": "Polygon",
            "coordinates": [SQUARE, _ring((50, -5), (105, 50), (50, 105), (-5, 50))],
        },
        "got a hole crossing the outline",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_GEOJSON))
def test_a_bad_geojson_area_is_refused_in_one_line_naming_domain_file(
    tmp_path: Path, case: str
) -> None:
    doc, words = BAD_GEOJSON[case]
    line = _one_line(_mission(tmp_path, doc))
    assert line.startswith("domain.file ") and words in line, line


def _fence(top: dict[str, Any] | None = None, **fence: Any) -> dict[str, Any]:
    """The plan fixture with top-level members ``top`` and geoFence members ``fence`` replaced."""
    plan = json.loads(PLAN.read_text())
    plan.update(top or {})
    plan["geoFence"].update(fence)
    return dict(plan)


_POLYGONS = json.loads(PLAN.read_text())["geoFence"]["polygons"]
BAD_PLANS = {
    "not-a-plan": (_fence({"fileType": "Mission"}), 'fileType must be "Plan"'),
    "plan-version-2": (_fence({"version": 2}), "version must be 1"),
    "fence-version-1": (_fence(version=1), "geoFence.version must be 2, got 1"),
    "no-inclusion": (_fence(polygons=_POLYGONS[1:]), "exactly one inclusion polygon or circle"),
    "two-inclusions": (
        _fence(polygons=[_POLYGONS[0], _POLYGONS[0]]),
        "got 2 (geoFence.polygons[0], geoFence.polygons[1])",
    ),
    "inclusion-missing": (
        _fence(polygons=[{"polygon": _POLYGONS[0]["polygon"]}]),
        "geoFence.polygons[0].inclusion must be true or false",
    ),
    "radius-negative": (
        _fence(
            circles=[{"inclusion": False, "circle": {"center": [45.348, 11.959], "radius": -3}}]
        ),
        "geoFence.circles[0].circle.radius must be a number of metres in (0,",
    ),
    "two-vertices": (
        _fence(polygons=[{"inclusion": True, "polygon": [[45.3, 11.9], [45.4, 11.9]]}]),
        "geoFence.polygons[0].polygon must be at least 3 [latitude, longitude] vertices",
    ),
    "hole-outside": (
        _fence(circles=[{"inclusion": False, "circle": {"center": [45.36, 11.959], "radius": 10}}]),
        "got a hole outside the outline",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_PLANS))
def test_a_bad_plan_is_refused_in_one_line_naming_domain_file(tmp_path: Path, case: str) -> None:
    plan, words = BAD_PLANS[case]
    line = _one_line(_mission(tmp_path, plan, name="survey.plan"))
    assert line.startswith("domain.file ") and words in line, line


BAD_FILES = {
    "missing": (None, "area.geojson' does not exist; check the path"),
    "not-json": ("{ polygon", "'area.geojson' is not valid JSON"),
    "not-utf8": (b"\xff\xfe{}", "is not UTF-8 text"),
    "empty-name": ("", "must be the path of a .geojson or .plan file"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_an_unreadable_area_file_is_refused_in_one_line(tmp_path: Path, case: str) -> None:
    content, words = BAD_FILES[case]
    path = tmp_path / "m.toml"
    name = "" if case == "empty-name" else "area.geojson"
    if isinstance(content, bytes):
        (tmp_path / name).write_bytes(content)
    elif content:
        (tmp_path / name).write_text(content)
    path.write_text(f'[domain]\nfile = "{name}"\n{FLEET}')
    line = _one_line(path)
    assert line.startswith("domain.file ") and words in line, line


def test_an_unknown_suffix_and_a_file_with_inline_vertices_are_refused(tmp_path: Path) -> None:
    line = _one_line(_mission(tmp_path, "<kml/>", name="area.kml"))
    assert line.startswith("domain.file must name a file ending in .geojson"), line
    path = tmp_path / "both.toml"
    (tmp_path / "a.geojson").write_text(json.dumps(_geometry()))
    path.write_text('[domain]\nfile = "a.geojson"\nvertices = [[0, 0], [1, 0], [0, 1]]\n')
    assert _one_line(path).startswith("domain.vertices cannot be given with domain.file")
    only_lat = "[origin]\nlatitude = 45.3\n"
    line = _one_line(_mission(tmp_path, _geometry(), extra=only_lat))
    assert line.startswith("origin.longitude is missing; give both"), line


INLINE = "[domain]\nvertices = [[0, 0], [100, 0], [100, 100], [0, 100]]\n"
BAD_INLINE = {
    "holes-string": ('holes = "pond"', "domain.holes must be a list of polygons"),
    "hole-pair": ("holes = [[[10, 10], [20, 10], [20]]]", "domain.holes[0][2] must be a [north"),
    "hole-two-points": ("holes = [[[10, 10], [20, 10]]]", "domain.holes[0] must have at least 3"),
    "hole-far": ("holes = [[[1e6, 10], [20, 10], [20, 20]]]", "domain.holes[0][0] must have"),
    "hole-outside": (
        "holes = [[[200, 200], [210, 200], [210, 210]]]",
        "domain.holes must describe a simple polygon with >= 3 vertices, got a hole outside",
    ),
    "holes-overlap": (
        "holes = [[[10, 10], [30, 10], [30, 30], [10, 30]], [[20, 20], [40, 20], [40, 40]]]",
        "domain.holes must describe a simple polygon with >= 3 vertices, got a hole crossing",
    ),
    "hole-splits": (
        "holes = [[[50, 0], [100, 50], [50, 100], [0, 50]]]",
        "got a hole that splits the area in two",
    ),
    "bow-tie": (None, "domain.vertices must describe a simple polygon with >= 3 vertices, got a"),
}


@pytest.mark.parametrize("case", sorted(BAD_INLINE))
def test_bad_inline_holes_are_refused_in_one_line_naming_the_field(
    tmp_path: Path, case: str
) -> None:
    body, words = BAD_INLINE[case]
    domain = (
        INLINE + body + "\n"
        if body is not None
        else "[domain]\nvertices = [[0, 0], [100, 100], [100, 0], [0, 100]]\n"
    )
    path = tmp_path / "m.toml"
    path.write_text(domain + FLEET)
    line = _one_line(path)
    assert line.startswith("domain.") and words in line, line


def test_a_non_convex_inline_area_with_holes_parses_and_round_trips() -> None:
    data = {
        "domain": {
            "vertices": [[0, 0], [0, 200], [80, 200], [80, 90], [200, 90], [200, 0]],
            "holes": [
                [[20, 140], [20, 170], [45, 170], [45, 140]],
                [[130, 30], [150, 30], [140, 60]],
            ],
        },
        "vehicles": {"count": 4},
    }
    spec = parse_mission(copy.deepcopy(data), "<inline>")
    assert len(spec.holes) == 2 and not spec.domain().is_convex
    again = parse_mission(spec.to_dict(), "round-trip")
    assert again.to_dict() | {"source": ""} == spec.to_dict() | {"source": ""}
    assert again.holes == spec.holes and again.vertices == spec.vertices


def test_the_example_round_trips_through_to_dict_and_a_log(tmp_path: Path) -> None:
    spec = load_mission(example_path("l-field.toml"))
    again = parse_mission(spec.to_dict(), "round-trip")
    assert again.to_dict() | {"source": ""} == spec.to_dict() | {"source": ""}
    path = tmp_path / "holed.mcap"
    with MissionLog(path, log_config(spec, None, {"kind": "test"}), 0, threaded=False):
        pass
    with MissionLogReader(path) as reader:
        logged = logged_spec(reader)
    assert logged is not None
    assert logged.holes == spec.holes and logged.vertices == spec.vertices
    assert logged.origin == spec.origin
    assert logged.domain().area == pytest.approx(spec.domain().area)


def test_start_points_avoid_the_holes(tmp_path: Path) -> None:
    # The centroid of the square is in the pond: the default formation goes around it.
    body = INLINE + "holes = [[[40, 40], [60, 40], [60, 60], [40, 60]]]\n"
    path = tmp_path / "m.toml"
    path.write_text(
        body + "[vehicles]\ncount = 6\n[truth]\nbumps = [{centre = [20, 20], "
        "amplitude = 5.0, width = 400.0}]\n"
    )
    spec = load_mission(path)
    domain = spec.domain()
    starts = np.asarray(spec.vehicles.starts)
    assert starts.shape == (6, 2) and np.all(domain.contains(starts))
    assert np.all(np.max(np.abs(starts - 50.0), axis=1) > 10.0)  # none in the hole
    # ``ecfleet sim`` without start points spawns around the hole too.
    spawn = default_starts(domain, 6)
    assert np.all(domain.contains(spawn))
    assert np.all(np.max(np.abs(spawn - 50.0), axis=1) > 10.0)
    random = load_mission(path, {"vehicles": {"starts": "random"}})
    cfg = sim_config(random)
    points = np.array([[v.start_north, v.start_east] for v in cfg.vehicles])
    assert np.all(domain.contains(points))
    # A start point in the hole is refused naming it.
    path.write_text(body + "[vehicles]\ncount = 2\nstarts = [[10, 10], [50, 50]]\n")
    line = _one_line(path)
    assert line.startswith("vehicles.starts[1] [50, 50] lies in hole 0 of the domain"), line


def test_the_shipped_example_parses_with_its_area_file_beside_it(tmp_path: Path) -> None:
    """A copy of the example elsewhere finds its GeoJSON relative to the mission file."""
    for name in ("l-field.toml", "l-field.geojson"):
        shutil.copy(example_path(name), tmp_path / name)
    spec = load_mission(tmp_path / "l-field.toml")
    assert spec.vehicles.count == 5 and len(spec.holes) == 2
    assert spec.truth is not None
    assert np.all(spec.domain().contains([b.centre for b in spec.truth.bumps]))
    assert np.all(spec.domain().contains(np.asarray(spec.vehicles.starts)))


def test_boundary_points_walk_the_holes_too() -> None:
    from ecfleet.coverage.domain import Domain
    from ecfleet.coverage.sampling import boundary_points

    square = [[0, 0], [10, 0], [10, 10], [0, 10]]
    holed = Domain.from_vertices(square, holes=[[[4, 4], [6, 4], [6, 6], [4, 6]]])
    points = boundary_points(holed, 1.0)
    assert points.shape == (40 + 8, 2) and np.all(holed.contains(points))
    on_hole = shapely.Polygon(holed.holes[0]).exterior.distance(shapely.points(points)) < 1e-9
    assert int(on_hole.sum()) == 8


def test_an_area_far_from_the_given_origin_or_with_too_many_vertices_is_refused(
    tmp_path: Path,
) -> None:
    far = "[origin]\nlatitude = 46.5\nlongitude = 11.96\n"  # 128 km north of the field
    line = _one_line(_mission(tmp_path, _geometry(), extra=far))
    assert line.startswith("domain.file reaches 12"), line
    assert "km from the origin (at most 100 km)" in line
    # 31 no-fly circles of 32 vertices each, with the 6-vertex outline: 998 vertices fit ...
    ponds = [
        {"inclusion": False, "circle": {"center": [45.3474 + 0.00005 * i, 11.9587], "radius": 1.0}}
        for i in range(32)
    ]
    ok = _plan([_POLYGONS[0]], ponds[:31])
    assert len(load_mission(_mission(tmp_path, ok, name="ok.plan")).holes) == 31
    # ... 32 of them do not.
    line = _one_line(_mission(tmp_path, _plan([_POLYGONS[0]], ponds), name="many.plan"))
    assert line == (
        "domain.file must have at most 1000 vertices over the outline and the holes, got 1030"
    )
