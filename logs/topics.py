"""Mission-log topics and the JSON payload of each (pure builders: record in, dict out).

Topics
------
Every channel uses message encoding ``json`` and a ``jsonschema`` schema
(:mod:`ecfleet.logs.schemas`); Foxglove recognises the ``foxglove.*`` ones by name.
``log_time`` is ``start_time_ns + round(t * 1e9)`` with ``t`` the controller (sim) clock in
seconds; ``publish_time`` equals ``log_time`` except where noted. Every channel numbers its
messages 1, 2, 3, ... in ``sequence``, so a gap means lost messages.

=========================== ======================= ==============================================
topic                       schema                  one message per
=========================== ======================= ==============================================
``/readings``               ``ecfleet.Reading``     sensor reading; ``publish_time`` = the
                                                    vehicle's ``time_boot_ms`` mapped onto the
                                                    controller clock (see :class:`BootClockMap`)
``/vehicle/<id>/telemetry`` ``ecfleet.Telemetry``   telemetry snapshot of vehicle ``<id>``
                                                    (``publish_time`` mapped like readings)
``/vehicle/<id>/fix``       ``foxglove.LocationFix`` the same snapshot as a WGS84 fix (Map panel)
``/vehicle/<id>/battery``   ``ecfleet.Battery``     BATTERY_STATUS (or SYS_STATUS) of vehicle ``<id>``
``/setpoints``              ``ecfleet.Setpoint``    position setpoint sent (``late`` = missed its slot)
``/commands``               ``ecfleet.Command``     MAV_CMD sent (``result`` null) or its ACK
``/events``                 ``foxglove.Log``        fleet event (``name`` = the event kind)
``/ec/measurements``        ``ecfleet.Measurement`` measurement fed to the estimator at iteration k
``/ec/iteration``           ``ecfleet.Iteration``   EC iteration: phase, a(t), variance stats, cost
``/ec/estimate``            ``foxglove.Grid``       posterior mean and variance (FLOAT32) on the grid
``/ec/partition``           ``foxglove.SceneUpdate`` Voronoi cells, entity ``cell-<vehicle>``
``/ec/area``                ``foxglove.SceneUpdate`` the survey area (once, at open): entity
                                                    ``area``, the outline then each hole
``/ec/area/geojson``        ``foxglove.GeoJSON``    the same area in WGS84 for the Map panel
=========================== ======================= ==============================================

Metadata records: ``log`` (format, version, ``start_time_ns``; written at open), ``config`` (key
``json``: the fully expanded mission configuration as canonical JSON, key ``sha256``: its digest;
written at open, also attached as ``mission.json``; see :mod:`ecfleet.logs.metadata`),
``summary`` (key ``json``: final metrics, written when :meth:`MissionLog.summary` is called) and
``writer`` (dropped / failed message counts, written at a clean or error close).

Grids and scenes use the ENU frame ``map``: x = east, y = north (metres), z = up; their
payloads are built and decoded in :mod:`ecfleet.logs.scenes`.
"""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np

from ecfleet.records import (
    Battery,
    CommandRecord,
    FleetEvent,
    IterationRecord,
    Reading,
    Setpoint,
    Telemetry,
)

READINGS = "/readings"
SETPOINTS = "/setpoints"
COMMANDS = "/commands"
EVENTS = "/events"
MEASUREMENTS = "/ec/measurements"
ITERATION = "/ec/iteration"
ESTIMATE = "/ec/estimate"
PARTITION = "/ec/partition"
AREA = "/ec/area"
AREA_GEOJSON = "/ec/area/geojson"
MAP_FRAME = "map"

#: Fixed topic -> schema name (per-vehicle topics are in :func:`vehicle_topics`).
TOPIC_SCHEMAS = {
    READINGS: "ecfleet.Reading",
    SETPOINTS: "ecfleet.Setpoint",
    COMMANDS: "ecfleet.Command",
    EVENTS: "foxglove.Log",
    MEASUREMENTS: "ecfleet.Measurement",
    ITERATION: "ecfleet.Iteration",
    ESTIMATE: "foxglove.Grid",
    PARTITION: "foxglove.SceneUpdate",
    AREA: "foxglove.SceneUpdate",
    AREA_GEOJSON: "foxglove.GeoJSON",
}

LOG_LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}
_VEHICLE_TOPIC = re.compile(r"/vehicle/[0-9]+/(telemetry|fix|battery)")
_VEHICLE_SCHEMAS = {
    "telemetry": "ecfleet.Telemetry",
    "fix": "foxglove.LocationFix",
    "battery": "ecfleet.Battery",
}


def telemetry_topic(vehicle: int) -> str:
    """Topic of vehicle ``vehicle``'s telemetry."""
    return f"/vehicle/{vehicle}/telemetry"


def fix_topic(vehicle: int) -> str:
    """Topic of vehicle ``vehicle``'s LocationFix."""
    return f"/vehicle/{vehicle}/fix"


def battery_topic(vehicle: int) -> str:
    """Topic of vehicle ``vehicle``'s battery."""
    return f"/vehicle/{vehicle}/battery"


def schema_of(topic: str) -> str:
    """Schema name of ``topic``."""
    if topic.startswith("/vehicle/"):
        return _VEHICLE_SCHEMAS[topic.rsplit("/", 1)[1]]
    return TOPIC_SCHEMAS[topic]


def expected_schema(topic: str) -> str | None:
    """Schema name a mission log uses for ``topic``, or None for a topic it never writes."""
    match = _VEHICLE_TOPIC.fullmatch(topic)
    if match:
        return _VEHICLE_SCHEMAS[match.group(1)]
    return TOPIC_SCHEMAS.get(topic)


def stamp(ns: int) -> dict[str, int]:
    """A Foxglove time ``{sec, nsec}`` from nanoseconds."""
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _num(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


class BootClockMap:
    """Map a vehicle's ``time_boot_ms`` onto the controller clock.

    The offset of each vehicle is the smallest ``controller_time - boot_time`` seen so far
    (the reading with the least transport delay); a sample that lags it by more than
    ``reset_after`` seconds (the vehicle rebooted or its clock jumped) restarts the estimate.
    The mapped time never exceeds the controller time of the sample itself.
    """

    def __init__(self, reset_after: float = 2.0) -> None:
        self._offset: dict[int, float] = {}
        self._reset_after = reset_after

    def to_controller(self, vehicle: int, time_boot_ms: int, controller_time: float) -> float:
        """Controller time (s) at which the vehicle's clock read ``time_boot_ms``."""
        boot = time_boot_ms / 1000.0
        diff = controller_time - boot
        offset = self._offset.get(vehicle)
        if offset is None or diff < offset or diff - offset > self._reset_after:
            offset = diff
            self._offset[vehicle] = offset
        return boot + offset


def reading_payload(r: Reading, ns: int) -> dict[str, Any]:
    """Payload of ``/readings``."""
    return {
        "timestamp": stamp(ns),
        "vehicle": r.vehicle,
        "name": r.name,
        "value": _num(r.value),
        "time_boot_ms": r.time_boot_ms,
        "received": r.received,
        "north": r.north,
        "east": r.east,
        "down": r.down,
    }


def telemetry_payload(t: Telemetry, ns: int) -> dict[str, Any]:
    """Payload of ``/vehicle/<id>/telemetry``."""
    return {
        "timestamp": stamp(ns),
        "vehicle": t.vehicle,
        "time": t.time,
        "time_boot_ms": t.time_boot_ms,
        "north": t.north,
        "east": t.east,
        "down": t.down,
        "v_north": t.v_north,
        "v_east": t.v_east,
        "v_down": t.v_down,
        "latitude": t.latitude,
        "longitude": t.longitude,
        "altitude": t.altitude,
        "mode": t.mode,
        "armed": t.armed,
        "landed_state": t.landed_state,
        "link_ok": t.link_ok,
    }


def battery_payload(b: Battery, ns: int) -> dict[str, Any]:
    """Payload of ``/vehicle/<id>/battery`` (unknown values are null)."""
    return {
        "timestamp": stamp(ns),
        "vehicle": b.vehicle,
        "voltage": _num(b.voltage),
        "current": _num(b.current),
        "remaining": _num(b.remaining),
        "consumed_mah": _num(b.consumed_mah),
        "energy_j": _num(b.energy_j),
        "charge_state": b.charge_state,
        "source": b.source,
    }


def fix_payload(t: Telemetry, ns: int) -> dict[str, Any]:
    """Payload of ``/vehicle/<id>/fix`` (foxglove.LocationFix; covariance unknown)."""
    return {
        "timestamp": stamp(ns),
        "frame_id": f"vehicle{t.vehicle}",
        "latitude": t.latitude,
        "longitude": t.longitude,
        "altitude": t.altitude,
        "position_covariance": [0.0] * 9,
        "position_covariance_type": 0,
    }


def setpoint_payload(s: Setpoint, late: bool, ns: int) -> dict[str, Any]:
    """Payload of ``/setpoints``."""
    return {
        "timestamp": stamp(ns),
        "vehicle": s.vehicle,
        "north": s.north,
        "east": s.east,
        "down": s.down,
        "v_north": s.v_north,
        "v_east": s.v_east,
        "v_down": s.v_down,
        "track": s.track,
        "late": bool(late),
    }


def command_payload(c: CommandRecord, ns: int) -> dict[str, Any]:
    """Payload of ``/commands`` (unused NaN parameters become null)."""
    return {
        "timestamp": stamp(ns),
        "vehicle": c.vehicle,
        "command": c.command,
        "name": c.name,
        "params": [_num(p) for p in c.params],
        "attempt": c.attempt,
        "result": c.result,
    }


def event_payload(e: FleetEvent, ns: int) -> dict[str, Any]:
    """Payload of ``/events`` (foxglove.Log; ``name`` carries the event kind)."""
    return {
        "timestamp": stamp(ns),
        "level": LOG_LEVELS.get(e.level, 0),
        "message": e.message,
        "name": e.kind,
        "file": "",
        "line": 0,
        "vehicle": e.vehicle,
    }


def measurement_payload(k: int, vehicle: int, point: Any, value: float, ns: int) -> dict[str, Any]:
    """Payload of ``/ec/measurements``."""
    p = np.asarray(point, dtype=np.float64).reshape(2)
    return {
        "timestamp": stamp(ns),
        "k": int(k),
        "vehicle": int(vehicle),
        "north": float(p[0]),
        "east": float(p[1]),
        "value": float(value),
    }


def _points(vehicles: list[int], xy: Any) -> list[dict[str, Any]]:
    arr = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    return [
        {"vehicle": int(v), "north": float(n), "east": float(e)}
        for v, (n, e) in zip(vehicles, arr, strict=True)
    ]


def iteration_payload(ns: int, record: IterationRecord) -> dict[str, Any]:
    """Payload of ``/ec/iteration`` for one :class:`~ecfleet.records.IterationRecord`."""
    vehicles = [int(v) for v in record.vehicles]
    return {
        "timestamp": stamp(ns),
        "k": int(record.k),
        "phase": int(record.phase),
        "a": float(record.a),
        "max_variance": float(record.max_variance),
        "mean_variance": float(record.mean_variance),
        "min_variance": float(record.min_variance),
        "estimated_cost": _num(record.estimated_cost),
        "vehicles": vehicles,
        "positions": _points(vehicles, record.positions),
        "targets": _points(vehicles, record.targets),
        "measurements": int(record.measurements),
    } | _in_flight(vehicles, record)


def _in_flight(vehicles: list[int], record: IterationRecord) -> dict[str, Any]:
    """The optional keys of ``/ec/iteration``: the fleet in flight, the GP prior in use, a refit."""
    out: dict[str, Any] = {}
    if record.velocities is not None:
        v = np.asarray(record.velocities, dtype=np.float64).reshape(-1, 2)
        out["velocities"] = [
            {"vehicle": sid, "v_north": float(a), "v_east": float(b)}
            for sid, (a, b) in zip(vehicles, v, strict=True)
        ]
    if record.goals is not None:
        out["goals"] = _points(vehicles, record.goals)
    if record.flight_time is not None:
        out["flight_time"] = float(record.flight_time)
    if record.prior is not None:
        out["prior"] = {k: float(v) for k, v in record.prior.items()}
    if record.refitted:
        out["refitted"] = True
    return out
