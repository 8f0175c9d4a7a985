"""The mission area as every vehicle's own geofence: its vertices, and the upload before take-off.

The controller keeps its targets inside the domain (``GeofenceViolation``); the vehicle's own
fence backs it up with the domain, and every vehicle's home, grown by a margin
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

from shapely.geometry import MultiPoint, Polygon

from ecfleet.fleet.gcs.link import Fleet
from ecfleet.fleet.mavlink.codec import mavlink
from ecfleet.fleet.mavlink.errors import FleetError
from ecfleet.fleet.mavlink.frames import MissionFrame
from ecfleet.missions.files.specs import SimSpec

__all__ = ["FENCE_MARGIN", "area_fence", "fence_margin", "upload_area_fence"]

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
        The mission area, mission-frame ``(north, east)`` metres (convex).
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


async def upload_area_fence(
    fleet: Fleet, vehicles: list[int], vertices: list[tuple[float, float]], event: EventSink
) -> list[int]:
    """Upload the fence polygon to every vehicle at once; the vehicles that stored it.

    Each refusal (a MISSION_ACK other than ACCEPTED) or silence is a ``warning`` event naming
    the vehicle; one ``info`` event lists the fence's vertices and who stored it.
    """
    stored: list[int] = []

    async def one(v: int) -> None:
        try:
            result = await fleet.upload_fence(v, vertices)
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
    event(
        "info",
        "geofence",
        f"inclusion fence of {len(vertices)} vertices stored by {len(stored)} of "
        f"{len(vehicles)} vehicles: {corners}",
    )
    return sorted(stored)
