"""ArduPilot's habits in the mission protocol: item 0 is home, and MISSION_CURRENT leaves it out.

``AP_Mission::read_cmd_from_storage`` (``libraries/AP_Mission/AP_Mission.cpp``) answers for
command #0 with a NAV_WAYPOINT at the current home ("special handling for command #0 which
is home"), whatever was uploaded there: an upload carries a placeholder at seq 0, its
MISSION_COUNT includes it, and a download returns home as item 0 (a vehicle with no mission
reports a count of 1). ``GCS_MAVLINK::send_mission_current`` sends ``total`` without home
("exclude home location from the count").

AUTO is not simulated (see :mod:`ecfleet.fleet.sim.ardupilot_modes`): the stored items are
kept, transferred and cleared, not flown.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ecfleet.fleet.mavlink.codec import Message, mavlink
from ecfleet.fleet.sim.messages import VehicleMessageBuilder
from ecfleet.fleet.sim.mission import MissionItem, MissionServer
from ecfleet.fleet.sim.mission_mode import MissionMode

if TYPE_CHECKING:
    from ecfleet.fleet.sim.vehicle import Vehicle

__all__ = ["ArduMissionMode", "ArduMissionServer"]

M = mavlink


class ArduMissionServer(MissionServer):
    """The mission store with home as item 0.

    Parameters
    ----------
    build : VehicleMessageBuilder
        The vehicle's message builder: its current home (``home_local``) is item 0.
    """

    def __init__(self, build: VehicleMessageBuilder) -> None:
        super().__init__()
        self._build = build

    def home_item(self) -> MissionItem:
        """Item 0: a NAV_WAYPOINT at the current home, altitude AMSL (MAV_FRAME_GLOBAL)."""
        n, e, d = self._build.home_local
        home = self._build.to_geodetic(n, e, d)
        return MissionItem(
            M.MAV_FRAME_GLOBAL,
            M.MAV_CMD_NAV_WAYPOINT,
            1,
            0.0,
            0.0,
            0.0,
            0.0,
            round(home.latitude * 1e7),
            round(home.longitude * 1e7),
            float(home.altitude),
        )

    def handle(self, msg: Message, now: float) -> list[Message]:
        """As :meth:`MissionServer.handle`, with home counted and returned as item 0."""
        kind = msg.get_type()
        if kind == "MISSION_REQUEST_LIST" and msg.mission_type == M.MAV_MISSION_TYPE_MISSION:
            sender = (msg.get_srcSystem(), msg.get_srcComponent())
            count = max(1, self.count)
            return [M.MAVLink_mission_count_message(*sender, count, msg.mission_type)]
        if (
            kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST")
            and msg.seq == 0
            and msg.mission_type == M.MAV_MISSION_TYPE_MISSION
        ):
            sender = (msg.get_srcSystem(), msg.get_srcComponent())
            legacy = kind == "MISSION_REQUEST"
            return [self.home_item().message(0, self.current == 0, sender, legacy)]
        return super().handle(msg, now)


class ArduMissionMode(MissionMode):
    """MISSION_CURRENT as ArduCopter sends it: ``total`` without home; the mission is never flown."""

    def state(self, v: Vehicle) -> int:
        """MISSION_STATE: NO_MISSION with home alone, else NOT_STARTED (AUTO is not simulated)."""
        if self.server.count <= 1:
            return M.MISSION_STATE_NO_MISSION
        return M.MISSION_STATE_NOT_STARTED

    def current_message(self, v: Vehicle) -> Message:
        """MISSION_CURRENT: current item, items without home, state, not in a mission mode (2)."""
        s = self.server
        return M.MAVLink_mission_current_message(s.current, max(0, s.count - 1), self.state(v), 2)
