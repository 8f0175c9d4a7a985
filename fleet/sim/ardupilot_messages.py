"""The ArduCopter vehicle's streams and the messages it builds itself (ardupilotmega ones among them).

Copter's stream rates (SRn_*) default to 0 (``GCS_MAVLink_Parameters.cpp``): at boot a link
streams HEARTBEAT alone until REQUEST_DATA_STREAM or SET_MESSAGE_INTERVAL asks for more. No
position message goes out before the position estimate exists (``send_local_position``,
``send_home_position`` in ``GCS_Common.cpp``). AHRS, AHRS2 and MEMINFO are
ardupilotmega-dialect messages (``send_ahrs``, ``send_ahrs2``, ``send_meminfo``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega

from ecfleet.fleet.mavlink.codec import Message, mavlink
from ecfleet.fleet.sim.streams import StreamSchedule

if TYPE_CHECKING:
    from ecfleet.fleet.sim.ardupilot_vehicle import ArduCopterVehicle

__all__ = ["BANNER", "BUILDERS", "INTERVALS", "NEEDS_POSITION", "boot_streams"]

M = mavlink
NEEDS_POSITION = (
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    M.MAVLINK_MSG_ID_HOME_POSITION,
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
)
# Stream intervals (sim s) a SET_MESSAGE_INTERVAL of 0 restores; at boot only HEARTBEAT is on.
INTERVALS: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    ardupilotmega.MAVLINK_MSG_ID_MEMINFO: 1.0,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.25,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.25,
    M.MAVLINK_MSG_ID_ATTITUDE: 0.25,
    ardupilotmega.MAVLINK_MSG_ID_AHRS2: 0.25,
    M.MAVLINK_MSG_ID_VFR_HUD: 0.25,
    ardupilotmega.MAVLINK_MSG_ID_AHRS: 1.0,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 2.0,
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 2.0,
}
BANNER = ("ArduCopter V4.5.7 (ecfleet simulator)", "Frame: QUAD/X")


def boot_streams(now: float) -> StreamSchedule:
    """The stream schedule of one link at boot: every stream of :data:`INTERVALS` off but HEARTBEAT."""
    streams = StreamSchedule(INTERVALS, now)
    for msg_id in INTERVALS:
        if msg_id != M.MAVLINK_MSG_ID_HEARTBEAT:
            streams.set_interval(msg_id, -1.0, now)
    return streams


def _ahrs2(v: ArduCopterVehicle) -> Message:
    s = v.state
    g = v.build.to_geodetic(s.north, s.east, s.down)
    yaw = (s.yaw + math.pi) % (2.0 * math.pi) - math.pi
    return ardupilotmega.MAVLink_ahrs2_message(
        0.0, 0.0, yaw, g.altitude, round(g.latitude * 1e7), round(g.longitude * 1e7)
    )


# The messages this flavour builds itself (the rest are the PX4 vehicle's builders).
BUILDERS: dict[int, Callable[[ArduCopterVehicle], Message]] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: lambda v: v._heartbeat(),
    M.MAVLINK_MSG_ID_MISSION_CURRENT: lambda v: v.mission_mode.current_message(v),
    ardupilotmega.MAVLINK_MSG_ID_AHRS: lambda v: ardupilotmega.MAVLink_ahrs_message(
        0.0, 0.0, 0.0, 0.0, 0.0, 0.001, 0.001
    ),
    ardupilotmega.MAVLINK_MSG_ID_AHRS2: _ahrs2,
    ardupilotmega.MAVLINK_MSG_ID_MEMINFO: lambda v: ardupilotmega.MAVLink_meminfo_message(
        0, 65535, 131072
    ),
}
