"""The mission area as every vehicle's own geofence: its vertices, and the upload before take-off.

The controller keeps its targets inside the domain (``GeofenceViolation``); the vehicle's own
fence backs it up with the domain, and every vehicle's home, grown by a margin, and each hole
of the domain (a no-fly zone) shrunk by the same margin as an exclusion polygon
(:func:`fence_margin`: the arrival tolerance, the braking distance from full speed and
:data:`FENCE_MARGIN` metres), so the controller's check trips first and a vehicle told to
land or hold at full speed stops inside its fence. The vertices go from the
mission frame to latitude and longitude through the fleet link's
:class:`~ecfleet.fleet.mavlink.frames.MissionFrame`, the conversion every setpoint and global
position takes. A vehicle that refuses the fence, or does not answer, flies on without it
(a warning in the log).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Sequence

import shapely
from shapely.geometry import MultiPoint, Polygon

from ecfleet.fleet.gcs.link import Fleet
from ecfleet.fleet.mavlink.codec import mavlink
from ecfleet.fleet.mavlink.errors import FleetError
from ecfleet.fleet.mavlink.frames import MissionFrame
from ecfleet.missions.files.specs import SimSpec

__all__ = ["FENCE_MARGIN", "area_fence", "fence_margin", "hole_fences", "upload_area_fence"]

FENCE_MARGIN = 3.0  # m beyond the tolerance and the braking distance, domain to vehicles' fence


def fence_margin(arrival_tolerance: float, sim: SimSpec) -> float:
    """Distance from the domain to the vehicles' fence, m.

    The arrival tolerance, plus the distance a vehicle at the mission's full speed needs to
    stop at its acceleration (``v^2 / 2a``: a land or hold command mid-leg, at the end of the
    mission or on a failsafe, brakes where the vehicle is), plus :data:`FENCE_MARGIN`.
    """
    return arrival_tolerance + sim.max_speed**2 / (2.0 * sim.max_accel) + FENCE_MARGIN


EventSink = Callable[..., None]


def area_fence(
    domain: Polygon,
    margin: float,
    frame: MissionFrame,
    homes: Sequence[tuple[float, float]] = (),
) -> list[tuple[float, float]]:
    """The fence polygon of a mission area: ``domain`` and the homes, grown by ``margin``.

    PX4 discards a fence area that does not contain home ("Geofence invalid, doesn't
    contain Home position"), and a vehicle spawned outside the area is flown into it: the
    fence is the convex hull of the area and every vehicle's home, grown by ``margin``.

    Parameters
    ----------
    domain : shapely.Polygon
        The mission area, mission-frame ``(north, east)`` metres (its outline is used: the
        holes are :func:`hole_fences`).
    margin : float
        Metres the fence lies outside the hull (mitred corners: the hull keeps its vertex
        count).
    frame : MissionFrame
        The mission frame (origin).
    homes : sequence of (float, float)
        The vehicles' homes, mission-frame ``(north, east)`` metres.

    Returns
    -------
    list of (float, float)
        ``(latitude, longitude)`` degrees of the fence's vertices, in order, not closed.
    """
    points = [*domain.exterior.coords, *homes]
    grown = MultiPoint(points).convex_hull.buffer(margin, join_style="mitre", mitre_limit=10.0)
    corners = list(grown.exterior.coords)[:-1]
    geodetic = (frame.to_geodetic(float(n), float(e), 0.0) for n, e in corners)
    return [(g.latitude, g.longitude) for g in geodetic]


def hole_fences(
    domain: Polygon, margin: float, frame: MissionFrame
) -> tuple[list[list[tuple[float, float]]], list[int]]:
    """The exclusion polygons of a mission area's holes: each hole shrunk by ``margin``.

    The vehicle's fence lies the margin beyond the area, so it keeps a vehicle the margin
    inside each no-fly zone; a hole no wider than twice the margin vanishes (and one that
    shrinks into pieces gives a polygon per piece).

    Parameters
    ----------
    domain : shapely.Polygon
        The mission area with its holes, mission-frame ``(north, east)`` metres.
    margin : float
        Metres each exclusion polygon lies inside its hole (mitred corners).
    frame : MissionFrame

    Returns
    -------
    exclusions : list of lists of (float, float)
        ``(latitude, longitude)`` degrees of each exclusion polygon's vertices, not closed.
    vanished : list of int
        The holes (their index in ``domain.interiors``) that left no exclusion polygon.
    """
    exclusions, vanished = [], []
    for i, ring in enumerate(domain.interiors):
        shrunk = Polygon(ring).buffer(-margin, join_style="mitre", mitre_limit=10.0)
        parts = [g for g in getattr(shrunk, "geoms", [shrunk]) if isinstance(g, Polygon)]
        parts = [g for g in parts if not g.is_empty and g.area > 0.0]
        if not parts:
            vanished.append(i)
        for part in parts:
            corners = shapely.get_coordinates(part.exterior)[:-1]
            geodetic = (frame.to_geodetic(float(n), float(e), 0.0) for n, e in corners)
            exclusions.append([(g.latitude, g.longitude) for g in geodetic])
    return exclusions, vanished


async def upload_area_fence(
    fleet: Fleet,
    vehicles: list[int],
    vertices: list[tuple[float, float]],
    event: EventSink,
    exclusions: Sequence[Sequence[tuple[float, float]]] = (),
    vanished: Sequence[int] = (),
) -> list[int]:
    """Upload the fence to every vehicle at once; the vehicles that stored it.

    The fence is the inclusion polygon ``vertices`` and the ``exclusions`` polygons (see
    :func:`hole_fences`; ``vanished`` names the holes too small to leave one, a ``warning``).
    Each refusal (a MISSION_ACK other than ACCEPTED) or silence is a ``warning`` event naming
    the vehicle; one ``info`` event lists the fence's vertices and who stored it.
    """
    stored: list[int] = []
    if vanished:
        which = ", ".join(str(i) for i in vanished)
        holes = f"holes {which} are" if len(vanished) > 1 else f"hole {which} is"
        event(
            "warning",
            "geofence",
            f"{holes} no wider than twice the fence margin: no exclusion polygon in the "
            "vehicles' fence (the controller's paths still keep out)",
        )

    async def one(v: int) -> None:
        try:
            result = await fleet.upload_fence(v, vertices, exclusions)
        except FleetError as exc:
            event("warning", "geofence", f"fence not uploaded, flying without it: {exc}", v)
            return
        if result != mavlink.MAV_MISSION_ACCEPTED:
            name = mavlink.enums["MAV_MISSION_RESULT"][result].name
            event("warning", "geofence", f"fence refused ({name}), flying without it", v)
            return
        stored.append(v)

    await asyncio.gather(*(one(v) for v in vehicles))
    corners = ", ".join(f"({lat:.7f}, {lon:.7f})" for lat, lon in vertices)
    excluded = f" and {len(exclusions)} exclusion polygons" if exclusions else ""
    event(
        "info",
        "geofence",
        f"inclusion fence of {len(vertices)} vertices{excluded} stored by {len(stored)} of "
        f"{len(vehicles)} vehicles: {corners}",
    )
    return sorted(stored)
