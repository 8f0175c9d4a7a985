"""The telemetry the ground station asks each vehicle for: what it reads, at the rates it needs.

PX4 streams a fixed set of messages on every link (on its onboard link LOCAL_POSITION_NED at
30 Hz, ATTITUDE, VFR_HUD, ...). A fleet link reads only some of them; at 200 vehicles the rest
is most of the traffic both ends pay for. Before launch the ground station therefore sends
MAV_CMD_SET_MESSAGE_INTERVAL on its own link (PX4 keeps the intervals per MAVLink instance, so a
QGroundControl link to the same vehicle keeps its streams): LOCAL_POSITION_NED at the
position rate, EXTENDED_SYS_STATE (the landed state) at 1 Hz, and the streams nothing here
reads turned off (interval -1).

The streams kept at their defaults: HEARTBEAT, SYS_STATUS and BATTERY_STATUS (battery),
HOME_POSITION and GPS_GLOBAL_ORIGIN (the local frame), and everything event-like
(STATUSTEXT, COMMAND_ACK, readings).
"""

from __future__ import annotations

from ecfleet.fleet.mavlink.codec import mavlink

__all__ = ["DEFAULT_POSITION_RATE_HZ", "UNREAD_STREAMS", "stream_requests"]

# 10 Hz keeps the reading-tagging error at a few millimetres (see fleet/gcs/readings.py:
# a_max T^2 / 8 = 5 mm at 4 m/s^2) and arrival checks within 0.1 s.
DEFAULT_POSITION_RATE_HZ = 10.0

M = mavlink
#: Streams PX4 (and the built-in simulator) send that the fleet link never reads.
UNREAD_STREAMS = (
    M.MAVLINK_MSG_ID_ATTITUDE,
    M.MAVLINK_MSG_ID_VFR_HUD,
    M.MAVLINK_MSG_ID_ALTITUDE,
    M.MAVLINK_MSG_ID_SYSTEM_TIME,
    M.MAVLINK_MSG_ID_GPS_RAW_INT,
    M.MAVLINK_MSG_ID_MISSION_CURRENT,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
)


# EXTENDED_SYS_STATE (the landed state) at 1 Hz, the rate PX4's mavlink module configures on
# its normal link (the built-in simulator sends it at 5 Hz).
LANDED_STATE_INTERVAL_US = 1e6


def stream_requests(position_rate_hz: float) -> list[tuple[int, float]]:
    """``(message id, interval)`` pairs for MAV_CMD_SET_MESSAGE_INTERVAL, in the order sent.

    Parameters
    ----------
    position_rate_hz : float
        LOCAL_POSITION_NED rate, Hz (vehicle time).

    Returns
    -------
    list of (int, float)
        Message id and interval in microseconds (param2 of the command; -1 turns it off).
    """
    position = (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1e6 / position_rate_hz)
    landed = (M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, LANDED_STATE_INTERVAL_US)
    return [position, landed] + [(msg_id, -1.0) for msg_id in UNREAD_STREAMS]
