"""A survey area from a QGroundControl plan file (``.plan``): its geofence.

QGroundControl saves a plan as JSON with ``"fileType": "Plan"`` and ``"version": 1``; the
``geoFence`` object (``"version": 2``) holds ``polygons``, each ``{"inclusion": bool,
"polygon": [[lat, lon], ...], "version": 1}``, and ``circles``, each ``{"inclusion": bool,
"circle": {"center": [lat, lon], "radius": metres}, "version": 1}`` (QGroundControl's
``GeoFenceController``, ``QGCFencePolygon`` and ``QGCFenceCircle``). The plan's mission items
and rally points are not read.

Exactly one inclusion region (a polygon or a circle) is the survey area's outline; every
exclusion polygon and circle is a hole in it. Circles become polygons in the mission frame
(:func:`~ecfleet.missions.files.geo_area.circle_polygon`).
"""

from __future__ import annotations

from typing import Any

from ecfleet.missions.files.geo_area import (
    AreaFileError,
    GeoArea,
    GeoCircle,
    GeoRing,
    GeoShape,
    finite_number,
    json_kind,
    position,
)

__all__ = ["read_plan"]

PLAN_VERSION = 1  # QGroundControl's PlanMasterController writes and reads version 1
FENCE_VERSION = 2  # GeoFenceController: version 1 fences are ignored by QGroundControl itself


def read_plan(data: Any, max_radius: float) -> GeoArea:
    """The area of a parsed QGroundControl plan: the one inclusion region and its exclusions.

    Parameters
    ----------
    data : object
        The plan as :func:`json.loads` returns it.
    max_radius : float
        Largest circle radius accepted, metres.

    Raises
    ------
    AreaFileError
        One line naming the member at fault (``geoFence.polygons[1].polygon[3]``, ...).
    """
    if not isinstance(data, dict) or data.get("fileType") != "Plan":
        got = data.get("fileType") if isinstance(data, dict) else json_kind(data)
        raise AreaFileError(
            f'fileType must be "Plan" (a QGroundControl plan file), got {_short(got)}'
        )
    if data.get("version") != PLAN_VERSION:
        raise AreaFileError(
            f"version must be {PLAN_VERSION} (the QGroundControl plan format), got "
            f"{_short(data.get('version'))}"
        )
    fence = data.get("geoFence")
    if not isinstance(fence, dict):
        raise AreaFileError(
            f"geoFence must be an object (draw the survey area as an inclusion fence in "
            f"QGroundControl's Plan view), got {json_kind(fence)}"
        )
    if fence.get("version") != FENCE_VERSION:
        raise AreaFileError(
            f"geoFence.version must be {FENCE_VERSION}, got {_short(fence.get('version'))}"
        )
    shapes = [
        *(_polygon(p, f"geoFence.polygons[{i}]") for i, p in enumerate(_list(fence, "polygons"))),
        *(
            _circle(c, f"geoFence.circles[{i}]", max_radius)
            for i, c in enumerate(_list(fence, "circles"))
        ),
    ]
    inclusions = [shape for shape, inclusion in shapes if inclusion]
    if len(inclusions) != 1:
        where = ", ".join(s.where for s in inclusions)
        raise AreaFileError(
            "geoFence must hold exactly one inclusion polygon or circle (the survey area), got "
            + (f"{len(inclusions)} ({where})" if inclusions else "none")
        )
    return GeoArea(inclusions[0], tuple(shape for shape, inclusion in shapes if not inclusion))


def _list(fence: dict[str, Any], key: str) -> list[Any]:
    value = fence.get(key, [])
    if not isinstance(value, list):
        raise AreaFileError(f"geoFence.{key} must be a list, got {json_kind(value)}")
    return value


def _inclusion(item: dict[str, Any], where: str) -> bool:
    value = item.get("inclusion")
    if not isinstance(value, bool):
        raise AreaFileError(f"{where}.inclusion must be true or false, got {_short(value)}")
    return value


def _polygon(item: Any, where: str) -> tuple[GeoShape, bool]:
    if not isinstance(item, dict):
        raise AreaFileError(f"{where} must be an object, got {json_kind(item)}")
    inclusion = _inclusion(item, where)
    ring = item.get("polygon")
    if not isinstance(ring, list) or len(ring) < 3:
        got = f"{len(ring)} vertices" if isinstance(ring, list) else json_kind(ring)
        raise AreaFileError(
            f"{where}.polygon must be at least 3 [latitude, longitude] vertices, got {got}"
        )
    vertices = tuple(
        position(p, f"{where}.polygon[{i}]", lon_first=False) for i, p in enumerate(ring)
    )
    return GeoRing(vertices, where), inclusion


def _circle(item: Any, where: str, max_radius: float) -> tuple[GeoShape, bool]:
    if not isinstance(item, dict):
        raise AreaFileError(f"{where} must be an object, got {json_kind(item)}")
    inclusion = _inclusion(item, where)
    circle = item.get("circle")
    if not isinstance(circle, dict):
        raise AreaFileError(
            f"{where}.circle must be an object {{center, radius}}, got {json_kind(circle)}"
        )
    centre = position(circle.get("center"), f"{where}.circle.center", lon_first=False)
    radius: Any = circle.get("radius")
    if not finite_number(radius) or not 0.0 < radius <= max_radius:
        raise AreaFileError(
            f"{where}.circle.radius must be a number of metres in (0, {max_radius:g}], got "
            f"{_short(radius)}"
        )
    return GeoCircle(centre, float(radius), where), inclusion


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 50 else text[:47] + "..."
