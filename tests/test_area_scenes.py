"""The survey area in the log and the review figures: outline and holes in /ec/area, the Map's GeoJSON,
cells around a hole, and the plots drawing the no-fly zones."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import shapely
from mcap.reader import make_reader

from ecfleet.fleet.mavlink.frames import Geodetic, MissionFrame
from ecfleet.logs import scenes as sc
from ecfleet.logs import topics as tp
from ecfleet.logs.schemas import SCHEMAS, validate
from ecfleet.logs.writer import MissionLog
from ecfleet.missions.examples import example_path
from ecfleet.missions.files.build import log_config
from ecfleet.missions.files.config import load_mission
from ecfleet.missions.review.plots import domain_rings

SPEC = load_mission(example_path("l-field.toml"))


def test_a_holed_mission_log_carries_its_area_for_the_3d_and_map_panels(tmp_path: Path) -> None:
    path = tmp_path / "m.mcap"
    with MissionLog(path, log_config(SPEC, None, {}), 1_000_000_000):
        pass
    with path.open("rb") as f:
        messages = {c.topic: (s, json.loads(m.data)) for s, c, m in make_reader(f).iter_messages()}
    assert set(messages) == {tp.AREA, tp.AREA_GEOJSON}
    for topic, (schema, payload) in messages.items():
        assert schema is not None and schema.name == tp.schema_of(topic)
        assert validate(payload, SCHEMAS[schema.name]) == [], topic
    rings = sc.area_rings(messages[tp.AREA][1])
    assert len(rings) == 3
    for got, want in zip(rings, (SPEC.vertices, *SPEC.holes), strict=True):
        np.testing.assert_allclose(got, np.asarray(want))
    # The Map panel's GeoJSON: WGS84 [lon, lat] rings within a centimetre of the source file.
    doc = json.loads(messages[tp.AREA_GEOJSON][1]["geojson"])
    polygon = doc["features"][0]["geometry"]
    source = json.loads(example_path("l-field.geojson").read_text())
    want = source["features"][0]["geometry"]["coordinates"]
    assert polygon["type"] == "Polygon" and len(polygon["coordinates"]) == len(want) == 3
    frame = MissionFrame(Geodetic(*SPEC.origin))
    for got_ring, want_ring in zip(polygon["coordinates"], want, strict=True):
        assert len(got_ring) == len(want_ring)
        for (lon, lat), (lon0, lat0) in zip(got_ring, want_ring, strict=True):
            a = frame.from_geodetic(Geodetic(lat, lon, SPEC.origin[2]))
            b = frame.from_geodetic(Geodetic(lat0, lon0, SPEC.origin[2]))
            assert np.hypot(a[0] - b[0], a[1] - b[1]) < 0.01


def test_a_cell_around_a_hole_or_in_two_parts_keeps_every_ring() -> None:
    holed = shapely.Polygon([(0, 0), (10, 0), (10, 10), (0, 10)], [[(4, 4), (6, 4), (6, 6)]])
    split = shapely.MultiPolygon([shapely.box(0, 0, 1, 1), shapely.box(3, 0, 4, 1)])
    payload = sc.partition_payload(2, [1, 2, 3], [holed, split, shapely.Polygon()], 0)
    assert validate(payload, SCHEMAS["foxglove.SceneUpdate"]) == []
    lines = [len(e["lines"]) for e in payload["entities"]]
    assert lines == [2, 2, 1]  # outline + hole; two parts; an empty cell keeps one empty line
    cells = sc.partition_cells(payload)
    assert shapely.Polygon(cells[1]).equals(shapely.Polygon(holed.exterior))
    assert shapely.Polygon(cells[2]).equals(split.geoms[0])
    assert cells[3].shape == (0, 2)


def test_the_review_figures_draw_the_outline_and_hatch_each_hole() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ecfleet.missions.review.plots import plot_tracks

    rings = domain_rings(SPEC)
    assert len(rings) == 3 and all(np.array_equal(r[0], r[-1]) for r in rings)
    fig, ax = plt.subplots()
    try:
        plot_tracks(ax, {1: np.array([[0.0, 0.0], [10.0, 5.0]])}, rings)
        hatched = [p for p in ax.patches if p.get_hatch() == "//"]
        assert len(hatched) == 2  # the farmhouse and the pond
        for patch, hole in zip(hatched, SPEC.holes, strict=True):
            xy = patch.get_xy()  # (east, north)
            np.testing.assert_allclose(xy[:-1, ::-1], np.asarray(hole)[: len(xy) - 1])
    finally:
        plt.close(fig)
    assert domain_rings(None) == []


@pytest.mark.parametrize("config", [{}, {"domain": {"vertices": "square"}}, {"domain": []}])
def test_a_config_without_a_usable_area_writes_no_area_topic(config: dict) -> None:
    assert sc.config_area(config) is None
