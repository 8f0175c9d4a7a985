"""A survey area from GeoJSON (RFC 7946): one polygon with holes, in WGS84 longitude and latitude.

Accepted: a ``Polygon`` geometry, a ``MultiPolygon`` of one polygon, a ``Feature`` whose geometry
is one of those, or a ``FeatureCollection`` holding exactly one such feature. The polygon's first
ring is the outline and every further ring a hole (a no-fly zone); positions are
``[longitude, latitude]`` (an altitude after them is ignored), rings closed or not, in either
orientation. Anything else (several polygons, another geometry type, a position that is not
two numbers) is refused in one line naming the member.
"""

from __future__ import annotations

from typing import Any

from ecfleet.missions.files.geo_area import AreaFileError, GeoArea, GeoRing, json_kind, position

__all__ = ["read_geojson"]

_POLYGONAL = ("Polygon", "MultiPolygon")


def read_geojson(data: Any) -> GeoArea:
    """The area of a parsed GeoJSON document.

    Parameters
    ----------
    data : object
        The document as :func:`json.loads` returns it.

    Raises
    ------
    AreaFileError
        One line naming the member at fault (``features[0].geometry.type``, ...).
    """
    geometry, where = _geometry(data)
    kind = geometry.get("type")
    coords = geometry.get("coordinates")
    if kind == "MultiPolygon":
        if not isinstance(coords, list) or len(coords) != 1:
            count = len(coords) if isinstance(coords, list) else json_kind(coords)
            raise AreaFileError(
                f"{where}.coordinates must hold exactly one polygon (the survey area), got "
                f"{count}; merge them or draw the gaps as holes of one polygon"
            )
        return _polygon(coords[0], f"{where}.coordinates[0]")
    return _polygon(coords, f"{where}.coordinates")


def _geometry(data: Any) -> tuple[dict[str, Any], str]:
    """The one polygonal geometry of the document and its path (``features[0].geometry``)."""
    if not isinstance(data, dict):
        raise AreaFileError(f"must hold a GeoJSON object, got {json_kind(data)}")
    kind = data.get("type")
    if kind == "FeatureCollection":
        features = data.get("features")
        if not isinstance(features, list) or len(features) != 1:
            count = len(features) if isinstance(features, list) else json_kind(features)
            raise AreaFileError(
                f"features must hold exactly one feature (the survey area's polygon), got {count}"
            )
        return _feature(features[0], "features[0]")
    if kind == "Feature":
        return _feature(data, "")
    return _checked(data, "")


def _feature(feature: Any, where: str) -> tuple[dict[str, Any], str]:
    if not isinstance(feature, dict) or feature.get("type") != "Feature":
        raise AreaFileError(
            f"{where or 'the object'} must be a GeoJSON Feature, got {json_kind(feature)}"
        )
    inner = f"{where}.geometry" if where else "geometry"
    return _checked(feature.get("geometry"), inner)


def _checked(geometry: Any, where: str) -> tuple[dict[str, Any], str]:
    """``geometry`` if it is a Polygon or a MultiPolygon object."""
    name = f"{where}.type" if where else "type"
    if not isinstance(geometry, dict):
        raise AreaFileError(
            f"{where or 'the object'} must be a Polygon geometry, got {json_kind(geometry)}"
        )
    kind = geometry.get("type")
    if kind not in _POLYGONAL:
        got = repr(kind) if isinstance(kind, str) and len(kind) <= 40 else json_kind(kind)
        raise AreaFileError(
            f"{name} must be 'Polygon' or a 'MultiPolygon' of one polygon (the survey area, "
            f"its holes the no-fly zones), got {got}"
        )
    return geometry, where or "geometry"


def _polygon(rings: Any, where: str) -> GeoArea:
    """The area of a Polygon's coordinates: the outline ring, then the holes."""
    if not isinstance(rings, list) or not rings:
        raise AreaFileError(
            f"{where} must be a list of rings (the outline, then the holes), got {json_kind(rings)}"
        )
    parsed = [_ring(r, f"{where}[{i}]") for i, r in enumerate(rings)]
    return GeoArea(parsed[0], tuple(parsed[1:]))


def _ring(ring: Any, where: str) -> GeoRing:
    if not isinstance(ring, list) or len(ring) < 3:
        got = f"{len(ring)} positions" if isinstance(ring, list) else json_kind(ring)
        raise AreaFileError(
            f"{where} must be a ring of at least 3 [longitude, latitude] positions, got {got}"
        )
    vertices = tuple(position(p, f"{where}[{i}]", lon_first=True) for i, p in enumerate(ring))
    return GeoRing(vertices, where)
