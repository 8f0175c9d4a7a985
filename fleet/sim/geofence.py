"""The vehicle's own geofence: checking an uploaded fence list, and the containment test (pure).

A fence list is the mission protocol's ``MAV_MISSION_TYPE_FENCE`` items, as PX4 stores them
(``src/modules/mavlink/mavlink_mission.cpp``, ``MAV_MISSION_TYPE_FENCE`` case of
``handle_mission_item_both``) and reads them back (``src/modules/navigator/geofence.cpp``,
``Geofence::_updateFence``): a polygon is ``param1`` consecutive vertex items of one command
(``param1`` = its vertex count, at least 3: PX4 refuses fewer with "Fence: too few vertices"
and ``MAV_MISSION_ERROR``), a circle is one item (``param1`` = radius, m), and a return point
is one item that the containment test ignores. A position is inside the fence when it lies in
every inclusion polygon and circle and in no exclusion polygon or circle
(``Geofence::checkPointAgainstPolygonCircle``, ANDed over the areas in
``isInsidePolygonOrCircle``); an empty fence contains everything.

The vertices are converted once, from latitude and longitude to the vehicle's local NED metres
through its home (the :class:`~ecfleet.fleet.mavlink.frames.MissionFrame` the vehicle's message
builder uses for every global position), and the test is then planar (shapely).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import shapely
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

from ecfleet.fleet.mavlink.codec import mavlink
from ecfleet.fleet.sim.mission_items import MissionItem, check_position

__all__ = [
    "CIRCLE_COMMANDS",
    "FENCE_COMMANDS",
    "POLYGON_COMMANDS",
    "FenceArea",
    "FenceGeometry",
    "check_fence",
    "check_fence_item",
]

M = mavlink
POLYGON_COMMANDS = frozenset(
    {M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION}
)
CIRCLE_COMMANDS = frozenset(
    {M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION}
)
FENCE_COMMANDS = POLYGON_COMMANDS | CIRCLE_COMMANDS | {M.MAV_CMD_NAV_FENCE_RETURN_POINT}
_INCLUSION = frozenset(
    {M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION}
)


def _vertex_count(item: MissionItem) -> int:
    """A polygon item's vertex count: ``param1`` rounded as PX4 does (``param1 + 0.5``)."""
    return int(item.param1 + 0.5) if math.isfinite(item.param1) and item.param1 > 0 else 0


def check_fence_item(item: MissionItem) -> int:
    """MAV_MISSION_RESULT of one uploaded fence item on its own.

    Parameters
    ----------
    item : MissionItem
        One item of a ``MAV_MISSION_TYPE_FENCE`` upload.

    Returns
    -------
    int
        ``MAV_MISSION_ACCEPTED``; ``MAV_MISSION_UNSUPPORTED`` for a command that is not a fence
        command; ``MAV_MISSION_UNSUPPORTED_FRAME`` outside the global frames (PX4's
        ``insidePolygon`` handles no other); ``MAV_MISSION_INVALID_PARAM5_X`` /
        ``_PARAM6_Y`` for a latitude / longitude out of range; ``MAV_MISSION_ERROR`` for a
        polygon vertex with fewer than 3 vertices (PX4: "Fence: too few vertices");
        ``MAV_MISSION_INVALID_PARAM1`` for a circle whose radius is not a finite positive
        number of metres.
    """
    if item.command not in FENCE_COMMANDS:
        return M.MAV_MISSION_UNSUPPORTED
    refused = check_position(item)
    if refused != M.MAV_MISSION_ACCEPTED:
        return refused
    if item.command in POLYGON_COMMANDS and _vertex_count(item) < 3:
        return M.MAV_MISSION_ERROR
    if item.command in CIRCLE_COMMANDS and not (math.isfinite(item.param1) and item.param1 > 0):
        return M.MAV_MISSION_INVALID_PARAM1
    return M.MAV_MISSION_ACCEPTED


def check_fence(items: Sequence[MissionItem]) -> int:
    """MAV_MISSION_RESULT of a whole fence list: every item valid, every polygon complete.

    A polygon of ``n`` vertices must be ``n`` consecutive items of the same command, each
    with ``param1 = n``; a list that ends inside a polygon, or a vertex whose count or command
    differs from its polygon's, is refused with ``MAV_MISSION_ERROR``.
    """
    i = 0
    while i < len(items):
        item = items[i]
        result = check_fence_item(item)
        if result != M.MAV_MISSION_ACCEPTED:
            return result
        if item.command not in POLYGON_COMMANDS:
            i += 1
            continue
        n = _vertex_count(item)
        polygon = items[i : i + n]
        if len(polygon) < n or any(
            v.command != item.command or _vertex_count(v) != n for v in polygon
        ):
            return M.MAV_MISSION_ERROR
        i += n
    return M.MAV_MISSION_ACCEPTED


@dataclass(frozen=True, slots=True)
class FenceArea:
    """One inclusion or exclusion area in the vehicle's local frame.

    Attributes
    ----------
    inclusion : bool
        True: the vehicle must stay inside; False: it must stay out.
    shape : shapely geometry
        The area, local (north, east) metres: a polygon (made valid), or a circle's centre
        buffered by its radius.
    """

    inclusion: bool
    shape: BaseGeometry


class FenceGeometry:
    """The containment test of one fence list, in the vehicle's local NED frame.

    Parameters
    ----------
    items : sequence of MissionItem
        A fence list that :func:`check_fence` accepted.
    to_local : callable
        ``(latitude_deg, longitude_deg) -> (north, east)`` metres in the vehicle's local frame
        (the vehicle passes its message builder's conversion through home).

    Attributes
    ----------
    areas : tuple of FenceArea
        The inclusion and exclusion areas; the return point is not an area.
    discarded : int
        Areas dropped by :meth:`discard_excluding`.
    """

    def __init__(
        self,
        items: Sequence[MissionItem],
        to_local: Callable[[float, float], tuple[float, float]],
    ) -> None:
        areas: list[FenceArea] = []
        i = 0
        while i < len(items):
            item = items[i]
            inclusion = item.command in _INCLUSION
            if item.command in POLYGON_COMMANDS:
                n = _vertex_count(item)
                corners = [to_local(v.latitude, v.longitude) for v in items[i : i + n]]
                shape = shapely.make_valid(Polygon(corners))
                areas.append(FenceArea(inclusion, shape))
                i += n
                continue
            if item.command in CIRCLE_COMMANDS:
                centre = shapely.Point(to_local(item.latitude, item.longitude))
                areas.append(FenceArea(inclusion, centre.buffer(item.param1, quad_segs=32)))
            i += 1
        for area in areas:
            shapely.prepare(area.shape)
        self.areas = tuple(areas)
        self.discarded = 0

    def discard_excluding(self, north: float, east: float) -> int:
        """Drop the areas that the local point ``(north, east)`` (m) breaches; how many.

        PX4 discards an area that does not contain home (``Geofence::_updateFence``, with
        ``checkHomeRequirementsForGeofence``: "Geofence invalid, doesn't contain Home
        position"); the vehicle calls this with its home.
        """
        kept = tuple(a for a in self.areas if _allows(a, north, east))
        dropped = len(self.areas) - len(kept)
        self.areas, self.discarded = kept, self.discarded + dropped
        return dropped

    @property
    def empty(self) -> bool:
        """True if the fence has no area (then it contains every position)."""
        return not self.areas

    def contains(self, north: float, east: float) -> bool:
        """True if the local position ``(north, east)`` (m) is inside the fence.

        Inside every inclusion area and outside every exclusion area; a point on a boundary
        counts as inside an inclusion area and outside an exclusion area.
        """
        return all(_allows(area, north, east) for area in self.areas)


def _allows(area: FenceArea, north: float, east: float) -> bool:
    """True if the local point ``(north, east)`` (m) obeys ``area`` (inside it, or out of it)."""
    if area.inclusion:
        return bool(shapely.intersects_xy(area.shape, north, east))
    return not shapely.contains_xy(area.shape, north, east)
