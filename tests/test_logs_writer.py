"""MissionLog round trip: every topic read back by the mcap library, schemas, Grid data, drops, error close."""

from __future__ import annotations

import base64
import json
import math
from pathlib import Path

import numpy as np
import pytest
import shapely
from mcap.reader import make_reader

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.errors import ParameterError
from ecfleet.logs import topics as tp
from ecfleet.logs.schemas import validate
from ecfleet.logs.writer import MissionLog
from ecfleet.records import CommandRecord, FleetEvent, IterationRecord, Reading, Setpoint, Telemetry

START = 1_750_000_000_123_456_789
CONFIG = {
    "mission": {"name": "t"},
    "domain": {"vertices": [[0.0, 0.0], [40.0, 0.0], [40.0, 60.0], [0.0, 60.0]]},
}


def _telemetry(v: int, t: float, rng: np.random.Generator) -> Telemetry:
    n, e = rng.uniform(0, 40), rng.uniform(0, 60)
    return Telemetry(
        v,
        t,
        int(t * 1000) + 5000 * v,
        n,
        e,
        -10.0,
        1.0,
        0.0,
        0.0,
        45.4 + n * 1e-5,
        11.8 + e * 1e-5,
        40.0,
        "OFFBOARD",
        True,
        "IN_AIR",
        True,
    )


def _write_all(path: Path, rng: np.random.Generator, grid: QuadratureGrid) -> dict:
    mean = rng.normal(size=len(grid))
    var = rng.uniform(0.01, 1.0, size=len(grid))
    cells = [shapely.box(0, 0, 20, 60), shapely.Polygon([(20, 0), (40, 0), (40, 60), (20, 60)])]
    with MissionLog(path, CONFIG, START) as log:
        for i in range(50):
            t = 0.1 * i
            log.reading(
                Reading(
                    1 + i % 2,
                    float(rng.normal()),
                    int(t * 1000) + 5000 * (1 + i % 2),
                    t + 0.004,
                    float(rng.uniform(0, 40)),
                    float(rng.uniform(0, 60)),
                    -10.0,
                )
            )
            log.telemetry(_telemetry(1 + i % 2, t, rng))
        log.setpoint(0.2, Setpoint(1, 3.0, 4.0, -10.0), late=True)
        log.command(CommandRecord(1, 0.3, 400, "COMPONENT_ARM_DISARM", (1.0,) + (math.nan,) * 6, 1))
        log.command(CommandRecord(1, 0.35, 400, "COMPONENT_ARM_DISARM", (), 1, result=0))
        log.event(FleetEvent(0.4, "warning", "vehicle_lost", "vehicle 2 lost", 2))
        log.measurement(1.0, 1, 2, np.array([5.0, 6.0]), 2.5)
        log.iteration(
            1.0,
            IterationRecord(
                k=1,
                phase=1,
                complete=False,
                a=0.8,
                max_variance=1.0,
                mean_variance=0.5,
                min_variance=0.1,
                estimated_cost=math.nan,
                vehicles=(1, 2),
                positions=np.array([[1.0, 2.0], [3.0, 4.0]]),
                targets=np.array([[5.0, 6.0], [7.0, 8.0]]),
                measurements=2,
            ),
        )
        log.estimate(1.0, 1, grid, mean, var)
        log.partition(1.0, 1, [1, 2], cells)
        log.summary({"final_cost": 1.25, "rmse": math.inf})
    return {"mean": mean, "var": var, "cells": cells}


@pytest.fixture
def grid() -> QuadratureGrid:
    return QuadratureGrid.from_domain(Domain.from_vertices(CONFIG["domain"]["vertices"]), 7.0)


def test_every_topic_round_trips_with_schemas(
    tmp_path: Path, rng: np.random.Generator, grid: QuadratureGrid
) -> None:
    path = tmp_path / "m.mcap"
    written = _write_all(path, rng, grid)
    assert path.exists() and not (tmp_path / "m.mcap.part").exists()
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        by_topic: dict[str, list] = {}
        for schema, channel, message in reader.iter_messages():
            assert schema is not None and schema.encoding == "jsonschema"
            assert channel.message_encoding == "json"
            assert schema.name == tp.schema_of(channel.topic)
            payload = json.loads(message.data)
            assert validate(payload, json.loads(schema.data)) == [], channel.topic
            by_topic.setdefault(channel.topic, []).append((message, payload))
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = {a.name: a.data for a in reader.iter_attachments()}
    expected = {
        "/readings",
        "/setpoints",
        "/commands",
        "/events",
        "/ec/measurements",
        "/ec/iteration",
        "/ec/estimate",
        "/ec/partition",
        "/ec/area",  # from the config's domain (no origin: no /ec/area/geojson)
        "/vehicle/1/telemetry",
        "/vehicle/2/telemetry",
        "/vehicle/1/fix",
        "/vehicle/2/fix",
    }
    assert set(by_topic) == expected
    for topic, items in by_topic.items():
        assert [m.sequence for m, _ in items] == list(range(1, len(items) + 1)), topic
    assert len(by_topic["/readings"]) == 50
    for m, p in by_topic["/readings"]:
        assert m.publish_time <= m.log_time
        assert m.log_time == START + round(p["received"] * 1e9)
        assert p["timestamp"] == {"sec": m.log_time // 10**9, "nsec": m.log_time % 10**9}
    fix = by_topic["/vehicle/1/fix"][0][1]
    assert {
        "timestamp",
        "frame_id",
        "latitude",
        "longitude",
        "altitude",
        "position_covariance",
        "position_covariance_type",
    } <= fix.keys() and len(fix["position_covariance"]) == 9
    commands = [p for _, p in by_topic["/commands"]]
    assert commands[0]["params"][1] is None and commands[1]["result"] == 0
    assert (
        by_topic["/events"][0][1]["level"] == 3
        and by_topic["/events"][0][1]["name"] == "vehicle_lost"
    )
    assert by_topic["/ec/iteration"][0][1]["estimated_cost"] is None
    assert json.loads(metadata["config"]["json"]) == CONFIG
    assert json.loads(attachments["mission.json"]) == CONFIG
    assert json.loads(metadata["summary"]["json"]) == {"final_cost": 1.25, "rmse": None}
    assert metadata["writer"]["dropped"] == "0" and metadata["writer"]["clean"] == "true"
    _check_grid(by_topic["/ec/estimate"][0][1], grid, written)
    _check_partition(by_topic["/ec/partition"][0][1], written["cells"])


def _check_grid(p: dict, grid: QuadratureGrid, written: dict) -> None:
    rows, cols = grid.shape
    assert p["column_count"] == cols and p["cell_stride"] == 8 and p["row_stride"] == 8 * cols
    assert (
        p["pose"]["position"]["x"] == grid.origin[1]
        and p["pose"]["position"]["y"] == grid.origin[0]
    )
    assert p["cell_size"] == {"x": grid.step, "y": grid.step}
    assert [f["type"] for f in p["fields"]] == [7, 7]
    raw = np.frombuffer(base64.b64decode(p["data"]), dtype="<f4").reshape(rows, cols, 2)
    r, c = grid.index[:, 0], grid.index[:, 1]
    np.testing.assert_array_equal(raw[r, c, 0], written["mean"].astype(np.float32))
    np.testing.assert_array_equal(raw[r, c, 1], written["var"].astype(np.float32))
    outside = np.ones((rows, cols), dtype=bool)
    outside[r, c] = False
    assert np.all(np.isnan(raw[outside]))


def _check_partition(p: dict, cells: list) -> None:
    assert [e["id"] for e in p["entities"]] == ["cell-1", "cell-2"]
    for entity, cell in zip(p["entities"], cells, strict=True):
        (line,) = entity["lines"]
        assert line["type"] == 1
        # ENU: x = east (shapely y), y = north (shapely x)
        xy = np.array([[q["y"], q["x"]] for q in line["points"]])
        assert shapely.Polygon(xy).equals(cell)


def test_full_queue_drops_are_counted_never_blocking(tmp_path: Path) -> None:
    """A full queue sheds setpoints (the high-rate stream), never readings or events."""
    path = tmp_path / "d.mcap"
    n = 20_000
    with MissionLog(path, {}, START, queue_size=5) as log:
        for i in range(n):
            log.setpoint(i * 1e-3, Setpoint(1, 10.0, 20.0, -5.0), False)
            log.reading(Reading(1, 1.0, i, i * 1e-3, 0.0, 0.0, -1.0))
        log.event(FleetEvent(n * 1e-3, "info", "end", "done"))
        dropped = log.dropped
    assert dropped > 0
    with path.open("rb") as f:
        reader = make_reader(f)
        topics = [c.topic for _, c, _ in reader.iter_messages()]
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert topics.count("/setpoints") == n - log.dropped
    assert topics.count("/readings") == n and topics.count("/events") >= 1
    assert int(meta["writer"]["dropped"]) == log.dropped


def test_error_exit_still_finishes_and_records_event(tmp_path: Path) -> None:
    path = tmp_path / "e.mcap"
    with pytest.raises(RuntimeError, match="boom"), MissionLog(path, CONFIG, START) as log:
        log.event(FleetEvent(0.5, "info", "takeoff", "up"))
        raise RuntimeError("boom")
    with path.open("rb") as f:
        reader = make_reader(f)
        events = [json.loads(m.data) for _, _, m in reader.iter_messages(topics="/events")]
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert events[-1]["name"] == "log_closed_after_error" and "boom" in events[-1]["message"]
    assert events[-1]["level"] == 4 and meta["writer"]["clean"] == "false"


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"flush_interval": 0.0}, "flush_interval"),
        ({"queue_size": 0}, "queue_size"),
        ({"start_time_ns": -5}, "start_time_ns"),
    ],
)
def test_bad_parameters_rejected(tmp_path: Path, kwargs: dict, name: str) -> None:
    args = {"path": tmp_path / "x.mcap", "config": {}, "start_time_ns": START} | kwargs
    with pytest.raises(ParameterError, match=f"'{name}' parameter of MissionLog"):
        MissionLog(**args)


def test_boot_clock_map_tracks_least_delay_and_reboots() -> None:
    m = tp.BootClockMap()
    assert m.to_controller(1, 1000, 10.05) == pytest.approx(10.05)
    assert m.to_controller(1, 2000, 11.02) == pytest.approx(11.02)  # less delay: new offset
    assert m.to_controller(1, 3000, 12.5) == pytest.approx(12.02)  # more delay: mapped earlier
    assert m.to_controller(1, 100, 20.0) == pytest.approx(20.0)  # reboot: offset restarts


def test_pumped_log_gives_a_large_record_a_turn_of_its_own(
    tmp_path: Path, grid: QuadratureGrid
) -> None:
    """threaded=False: the owner's pump turns encode; a posterior grid met mid-turn waits."""
    path = tmp_path / "p.mcap"
    g = grid.points.shape[0]
    with MissionLog(path, {}, START, threaded=False) as log:
        for i in range(3):
            log.reading(Reading(1, 1.0, i, i * 1e-3, 0.0, 0.0, -1.0))
        log.estimate(0.01, 1, grid, np.zeros(g), np.ones(g))
        log.reading(Reading(1, 2.0, 9, 0.02, 0.0, 0.0, -1.0))
        assert not log.pump(10.0)  # three readings, then the grid is held for the next turn
        assert log.pump(10.0)  # the grid first, then the last reading: empty
    with path.open("rb") as f:
        topics = [c.topic for _, c, _ in make_reader(f).iter_messages(log_time_order=False)]
    assert topics == ["/readings"] * 3 + ["/ec/estimate", "/readings"]
