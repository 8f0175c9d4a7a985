"""Reading ``[domain] file``: a GeoJSON or QGroundControl plan file, by its suffix, as a :class:`GeoArea`."""

from __future__ import annotations

import json
from pathlib import Path

from ecfleet.missions.files.geo_area import AreaFileError, GeoArea
from ecfleet.missions.files.geojson_area import read_geojson
from ecfleet.missions.files.qgc_plan import read_plan

__all__ = ["AREA_SUFFIXES", "MAX_AREA_FILE_BYTES", "load_area"]

#: Suffix -> format of an area file.
AREA_SUFFIXES = {".geojson": "GeoJSON", ".json": "GeoJSON", ".plan": "QGroundControl plan"}
#: Largest area file read, bytes (a plan with a long mission is a few hundred kB).
MAX_AREA_FILE_BYTES = 16 << 20


def load_area(path: Path, max_radius: float) -> GeoArea:
    """Read the area file at ``path`` (UTF-8 JSON, at most :data:`MAX_AREA_FILE_BYTES`).

    Parameters
    ----------
    path : Path
        A ``.geojson`` / ``.json`` (GeoJSON) or ``.plan`` (QGroundControl) file.
    max_radius : float
        Largest fence-circle radius accepted, metres.

    Raises
    ------
    AreaFileError
        One line saying what is wrong with the file and how to fix it.
    """
    suffix = path.suffix.lower()
    if suffix not in AREA_SUFFIXES:
        known = ", ".join(f"{s} ({kind})" for s, kind in AREA_SUFFIXES.items())
        raise AreaFileError(f"must name a file ending in {known}; got {path.name!r}")
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_AREA_FILE_BYTES + 1)
    except FileNotFoundError:
        raise AreaFileError(f"{str(path)!r} does not exist; check the path") from None
    except OSError as exc:
        raise AreaFileError(f"{str(path)!r} cannot be read ({exc.strerror})") from None
    if len(raw) > MAX_AREA_FILE_BYTES:
        raise AreaFileError(f"{path.name!r} is larger than {MAX_AREA_FILE_BYTES} bytes")
    try:
        data = json.loads(raw.decode("utf-8-sig"))
    except UnicodeDecodeError as exc:
        raise AreaFileError(
            f"{path.name!r} is not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start})"
        ) from None
    except json.JSONDecodeError as exc:
        raise AreaFileError(
            f"{path.name!r} is not valid JSON ({exc.msg} at line {exc.lineno} column {exc.colno})"
        ) from None
    except RecursionError:
        raise AreaFileError(f"{path.name!r} nests arrays or objects too deeply") from None
    try:
        if suffix == ".plan":
            return read_plan(data, max_radius)
        return read_geojson(data)
    except AreaFileError as exc:
        raise AreaFileError(f"{path.name!r}: {exc.problem}") from None
