"""PX4's geofence breach handling for the simulated vehicle: detect, report, count, act (pure).

PX4's navigator checks the vehicle's position against the stored fence and, on the transition
from inside to outside, sends "Geofence violation" once (``src/modules/navigator/
navigator_main.cpp``, ``geofence_breach_check``: the warning is re-armed when the vehicle is
back inside); the commander then takes the ``GF_ACTION`` action (``src/modules/navigator/
geofence_params.yaml``: 0 none, 1 warning, 2 hold mode (the default), 3 return mode,
4 terminate, 5 land mode). The check runs while the vehicle is armed and in the air.
An area that does not contain home is discarded when the fence is loaded, as PX4's
``geofence.cpp`` does ("Geofence invalid, doesn't contain Home position").
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ecfleet.fleet.mavlink.codec import mavlink
from ecfleet.fleet.mavlink.frames import Geodetic
from ecfleet.fleet.sim.geofence import FenceGeometry

if TYPE_CHECKING:
    from ecfleet.fleet.sim.vehicle import Vehicle

__all__ = ["BREACH_TEXT", "GF_ACTION_MODES", "HOME_OUTSIDE_TEXT", "FenceMonitor"]

M = mavlink
BREACH_TEXT = "Geofence violation"  # PX4 navigator's STATUSTEXT (critical)
HOME_OUTSIDE_TEXT = "Geofence invalid, doesn't contain Home position"  # PX4 geofence.cpp
# GF_ACTION -> the mode the vehicle switches to (1 warns only, 4 terminates: see FenceMonitor.step).
GF_ACTION_MODES = {2: "HOLD", 3: "RTL", 5: "LAND"}
# Severity of the modes a breach may switch to; any other mode is 0.
_SEVERITY = {"HOLD": 1, "RTL": 2, "LAND": 3}
_TERMINATE = 4


class FenceMonitor:
    """The vehicle's geofence state: the geometry of the stored fence, the breach flag and count.

    Attributes
    ----------
    breached : bool
        True while the vehicle is outside the fence (the SYS_STATUS geofence health bit is
        cleared meanwhile).
    breaches : int
        Breaches since boot (each transition from inside to outside counts once).
    geometry : FenceGeometry or None
        The containment test of the stored fence; None before the first check.
    """

    def __init__(self) -> None:
        self.breached = False
        self.breaches = 0
        self.geometry: FenceGeometry | None = None
        self._revision = -1

    def _geometry(self, v: Vehicle) -> FenceGeometry:
        """The stored fence's geometry, rebuilt when the stored fence changed."""
        server = v.mission
        if self.geometry is None or self._revision != server.fence_revision:
            frame = v.build.frame  # the local NED frame: origin at the boot home

            def to_local(latitude: float, longitude: float) -> tuple[float, float]:
                n, e, _ = frame.from_geodetic(Geodetic(latitude, longitude, frame.origin.altitude))
                return n, e

            geometry = FenceGeometry(server.fence, to_local)
            hn, he, _ = v.build.home_local
            if geometry.discard_excluding(hn, he):
                v.status(M.MAV_SEVERITY_CRITICAL, HOME_OUTSIDE_TEXT)
            self.geometry = geometry
            self._revision = server.fence_revision
        return self.geometry

    def active(self, v: Vehicle) -> bool:
        """True if a fence with at least one area is stored."""
        return not self._geometry(v).empty

    def step(self, v: Vehicle) -> None:
        """Check the vehicle's current position; on a new breach report, count and act."""
        s = v.state
        if not v.armed or s.on_ground or not v.mission.fence:
            self.breached = False
            return
        inside = self._geometry(v).contains(s.north, s.east)
        if inside or self.breached:
            self.breached = not inside
            return
        self.breached = True
        self.breaches += 1
        action = int(v.params["GF_ACTION"])
        if action == 0:
            return
        v.status(M.MAV_SEVERITY_CRITICAL, BREACH_TEXT)
        if action == _TERMINATE:
            v.disarm("Flight termination active")
            return
        mode = GF_ACTION_MODES.get(action)
        # PX4 orders its failsafe actions by severity (hold < return < land, docs/en/config/
        # safety.md): a vehicle already in as severe a mode keeps it, so a landing lands.
        if mode is not None and _SEVERITY[mode] > _SEVERITY.get(v.mode, 0):
            v.enter_mode(mode)
            v.failsafe = True
            v.emit(v.build.heartbeat(v.mode, v.armed, v.failsafe))
