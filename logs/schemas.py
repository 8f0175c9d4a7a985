"""JSON schemas of every mission-log channel (Foxglove well-known ones by their exact names) and a small validator."""

from __future__ import annotations

import json
from typing import Any

SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"

_NUM = {"type": "number"}
_INT = {"type": "integer"}
_STR = {"type": "string"}
_BOOL = {"type": "boolean"}
_NUM_OR_NULL = {"type": ["number", "null"]}


def _obj(props: dict[str, Any], optional: tuple[str, ...] = (), title: str = "") -> dict[str, Any]:
    """An object schema whose properties are all required except ``optional``."""
    out: dict[str, Any] = {"type": "object", "properties": props}
    out["required"] = [k for k in props if k not in optional]
    if title:
        out["title"] = title
    return out


def _arr(items: dict[str, Any], n: int | None = None) -> dict[str, Any]:
    out: dict[str, Any] = {"type": "array", "items": items}
    if n is not None:
        out["minItems"] = out["maxItems"] = n
    return out


TIME = _obj(
    {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}},
    title="time",
)
VEC2 = _obj({"x": _NUM, "y": _NUM})
VEC3 = _obj({"x": _NUM, "y": _NUM, "z": _NUM})
QUAT = _obj({"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM})
POSE = _obj({"position": VEC3, "orientation": QUAT})
COLOR = _obj({"r": _NUM, "g": _NUM, "b": _NUM, "a": _NUM})
KEY_VALUE = _obj({"key": _STR, "value": _STR})
POINT_NE = _obj({"vehicle": _INT, "north": _NUM, "east": _NUM})

LOCATION_FIX = _obj(
    {
        "timestamp": TIME,
        "frame_id": _STR,
        "latitude": _NUM,
        "longitude": _NUM,
        "altitude": _NUM,
        "position_covariance": _arr(_NUM, 9),
        "position_covariance_type": {"type": "integer", "enum": [0, 1, 2, 3]},
        "color": COLOR,
    },
    optional=("color",),
    title="foxglove.LocationFix",
)

LOG = _obj(
    {
        "timestamp": TIME,
        "level": {"type": "integer", "enum": [0, 1, 2, 3, 4, 5]},
        "message": _STR,
        "name": _STR,
        "file": _STR,
        "line": {"type": "integer", "minimum": 0},
        "vehicle": {"type": ["integer", "null"]},
    },
    optional=("vehicle",),
    title="foxglove.Log",
)

GRID = _obj(
    {
        "timestamp": TIME,
        "frame_id": _STR,
        "pose": POSE,
        "column_count": {"type": "integer", "minimum": 0},
        "cell_size": VEC2,
        "row_stride": {"type": "integer", "minimum": 0},
        "cell_stride": {"type": "integer", "minimum": 0},
        "fields": _arr(_obj({"name": _STR, "offset": _INT, "type": _INT})),
        "data": {"type": "string", "contentEncoding": "base64"},
        "k": _INT,
    },
    optional=("k",),
    title="foxglove.Grid",
)

LINE_PRIMITIVE = _obj(
    {
        "type": {"type": "integer", "enum": [0, 1, 2]},
        "pose": POSE,
        "thickness": _NUM,
        "scale_invariant": _BOOL,
        "points": _arr(VEC3),
        "color": COLOR,
        "colors": _arr(COLOR),
        "indices": _arr(_INT),
    }
)

SCENE_ENTITY = _obj(
    {
        "timestamp": TIME,
        "frame_id": _STR,
        "id": _STR,
        "lifetime": TIME,
        "frame_locked": _BOOL,
        "metadata": _arr(KEY_VALUE),
        "arrows": _arr({"type": "object"}),
        "cubes": _arr({"type": "object"}),
        "spheres": _arr({"type": "object"}),
        "cylinders": _arr({"type": "object"}),
        "lines": _arr(LINE_PRIMITIVE),
        "triangles": _arr({"type": "object"}),
        "texts": _arr({"type": "object"}),
        "models": _arr({"type": "object"}),
    }
)

SCENE_UPDATE = _obj(
    {
        "deletions": _arr(_obj({"timestamp": TIME, "type": _INT, "id": _STR})),
        "entities": _arr(SCENE_ENTITY),
    },
    title="foxglove.SceneUpdate",
)

GEOJSON = _obj({"geojson": _STR}, title="foxglove.GeoJSON")

READING = _obj(
    {
        "timestamp": TIME,
        "vehicle": _INT,
        "name": _STR,
        "value": _NUM_OR_NULL,
        "time_boot_ms": _INT,
        "received": _NUM,
        "north": _NUM,
        "east": _NUM,
        "down": _NUM,
    },
    title="ecfleet.Reading",
)

TELEMETRY = _obj(
    {
        "timestamp": TIME,
        "vehicle": _INT,
        "time": _NUM,
        "time_boot_ms": _INT,
        "north": _NUM,
        "east": _NUM,
        "down": _NUM,
        "v_north": _NUM,
        "v_east": _NUM,
        "v_down": _NUM,
        "latitude": _NUM,
        "longitude": _NUM,
        "altitude": _NUM,
        "mode": _STR,
        "armed": _BOOL,
        "landed_state": _STR,
        "link_ok": _BOOL,
    },
    title="ecfleet.Telemetry",
)

BATTERY = _obj(
    {
        "timestamp": TIME,
        "vehicle": _INT,
        "voltage": _NUM_OR_NULL,
        "current": _NUM_OR_NULL,
        "remaining": _NUM_OR_NULL,
        "consumed_mah": _NUM_OR_NULL,
        "energy_j": _NUM_OR_NULL,
        "charge_state": _STR,
        "source": _STR,
    },
    title="ecfleet.Battery",
)

SETPOINT = _obj(
    {
        "timestamp": TIME,
        "vehicle": _INT,
        "north": _NUM,
        "east": _NUM,
        "down": _NUM,
        "v_north": _NUM,
        "v_east": _NUM,
        "v_down": _NUM,
        "track": _INT,
        "late": _BOOL,
    },
    optional=("v_north", "v_east", "v_down", "track"),
    title="ecfleet.Setpoint",
)

COMMAND = _obj(
    {
        "timestamp": TIME,
        "vehicle": _INT,
        "command": _INT,
        "name": _STR,
        "params": _arr(_NUM_OR_NULL),
        "attempt": _INT,
        "result": {"type": ["integer", "null"]},
    },
    title="ecfleet.Command",
)

MEASUREMENT = _obj(
    {"timestamp": TIME, "k": _INT, "vehicle": _INT, "north": _NUM, "east": _NUM, "value": _NUM},
    title="ecfleet.Measurement",
)

ITERATION = _obj(
    {
        "timestamp": TIME,
        "k": _INT,
        "phase": _INT,
        "a": _NUM,
        "max_variance": _NUM,
        "mean_variance": _NUM,
        "min_variance": _NUM,
        "estimated_cost": _NUM_OR_NULL,
        "vehicles": _arr(_INT),
        "positions": _arr(POINT_NE),
        "targets": _arr(POINT_NE),
        "measurements": _INT,
        "velocities": _arr(_obj({"vehicle": _INT, "v_north": _NUM, "v_east": _NUM}, title="")),
        "goals": _arr(POINT_NE),
        "flight_time": _NUM,
        "prior": _obj(
            {
                "kernel_variance": _NUM,
                "kernel_width": _NUM,
                "noise_variance": _NUM,
                "prior_mean": _NUM,
            }
        ),
        "refitted": _BOOL,
    },
    optional=("velocities", "goals", "flight_time", "prior", "refitted"),
    title="ecfleet.Iteration",
)

#: Schema name -> JSON schema, for every schema a mission log registers.
SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.LocationFix": LOCATION_FIX,
    "foxglove.Log": LOG,
    "foxglove.Grid": GRID,
    "foxglove.SceneUpdate": SCENE_UPDATE,
    "foxglove.GeoJSON": GEOJSON,
    "ecfleet.Reading": READING,
    "ecfleet.Telemetry": TELEMETRY,
    "ecfleet.Battery": BATTERY,
    "ecfleet.Setpoint": SETPOINT,
    "ecfleet.Command": COMMAND,
    "ecfleet.Measurement": MEASUREMENT,
    "ecfleet.Iteration": ITERATION,
}


def schema_bytes(name: str) -> bytes:
    """The UTF-8 JSON text of schema ``name``, as stored in the MCAP Schema record."""
    return json.dumps(SCHEMAS[name], separators=(",", ":")).encode()


_TYPES: dict[str, tuple[type, ...]] = {
    "object": (dict,),
    "array": (list,),
    "string": (str,),
    "number": (int, float),
    "integer": (int,),
    "boolean": (bool,),
    "null": (type(None),),
}


def _type_ok(value: Any, name: str) -> bool:
    if name in ("number", "integer") and isinstance(value, bool):
        return False
    if name == "integer" and isinstance(value, float):
        return value.is_integer()
    return isinstance(value, _TYPES[name])


def _type_names(types: Any) -> list[str]:
    """The known type names of a ``type`` keyword (a name or a list of names); others are ignored."""
    names = [types] if isinstance(types, str) else types if isinstance(types, list) else []
    return [t for t in names if isinstance(t, str) and t in _TYPES]


def validate(value: Any, schema: Any, path: str = "$") -> list[str]:
    """Check ``value`` against the JSON-schema subset the log schemas use.

    Supported keywords: ``type`` (a name or a list of names), ``properties``, ``required``,
    ``items``, ``minItems``, ``maxItems``, ``enum``, ``minimum``. Unknown keywords, and
    keywords whose value has the wrong shape (a foreign or damaged schema), are ignored.

    Returns
    -------
    problems : list of str
        One line per violation, each starting with the JSON path; empty when valid.
    """
    if not isinstance(schema, dict):
        return []
    names = _type_names(schema.get("type"))
    if names and not any(_type_ok(value, t) for t in names):
        return [f"{path}: expected {'|'.join(names)}, got {type(value).__name__}"]
    problems: list[str] = []
    enum, minimum = schema.get("enum"), schema.get("minimum")
    if isinstance(enum, list) and value not in enum:
        problems.append(f"{path}: {value!r} not in {enum}")
    if (
        isinstance(minimum, (int, float))
        and isinstance(value, (int, float))
        and not isinstance(value, bool)
        and value < minimum
    ):
        problems.append(f"{path}: {value!r} < minimum {minimum}")
    if isinstance(value, dict):
        required = schema.get("required")
        if isinstance(required, list):
            problems += [f"{path}: missing required '{k}'" for k in required if k not in value]
        properties = schema.get("properties")
        for key, sub in properties.items() if isinstance(properties, dict) else ():
            if key in value:
                problems += validate(value[key], sub, f"{path}.{key}")
    if isinstance(value, list):
        problems += _validate_list(value, schema, path)
    return problems


def _validate_list(value: list[Any], schema: dict[str, Any], path: str) -> list[str]:
    problems: list[str] = []
    low, high = schema.get("minItems"), schema.get("maxItems")
    if isinstance(low, int) and len(value) < low:
        problems.append(f"{path}: {len(value)} items < minItems {low}")
    if isinstance(high, int) and len(value) > high:
        problems.append(f"{path}: {len(value)} items > maxItems {high}")
    items = schema.get("items")
    if isinstance(items, dict):
        for i, item in enumerate(value):
            problems += validate(item, items, f"{path}[{i}]")
    return problems
