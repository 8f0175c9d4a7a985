"""A pymavlink ground station flying one ArduCopter: run as ``python ardupilot_client.py PORT``.

mavutil picks MAVLink 2 only with ``MAVLINK20`` set before it is imported, and its dialect is
process-global: the test runs this in a child process with ``MAVLINK20=1``. It listens on
PORT (``udpin``, where ``ecfleet sim`` sends), decodes with the ardupilotmega dialect and
flies what ArduPilot's own documentation for GUIDED describes: streams, GUIDED, arm, take
off to 10 m, a local NED position target, LAND, disarmed on the ground. It prints one JSON
line: the steps passed, every message type seen and how many frames failed to decode.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

from pymavlink import mavutil

TIMEOUT = 120.0  # real s per step (the host may be loaded)
TARGET = (12.0, -6.0, -10.0)  # local NED, m from the EKF origin
POSITION_ONLY = 0x0DF8


def main(port: int) -> dict[str, Any]:
    conn = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", dialect="ardupilotmega", source_system=255, source_component=190
    )
    seen: Counter[str] = Counter()
    latest: dict[str, Any] = {}
    steps: list[str] = []
    texts: list[str] = []
    beat = [0.0]

    def pump(until: Callable[[], bool], what: str) -> None:
        deadline = time.monotonic() + TIMEOUT
        while not until():
            if time.monotonic() > deadline:
                raise TimeoutError(f"{what}; last {latest.get('HEARTBEAT')}; texts {texts[-5:]}")
            if time.monotonic() - beat[0] >= 1.0:
                beat[0] = time.monotonic()
                conn.mav.heartbeat_send(
                    mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
                )
            msg = conn.recv_msg()
            if msg is None:
                time.sleep(0.005)
                continue
            kind = msg.get_type()
            seen[kind] += 1
            latest[kind] = msg
            if kind == "STATUSTEXT":
                texts.append(msg.text)
        steps.append(what)

    def ack(command: int) -> Callable[[], bool]:
        latest.pop("COMMAND_ACK", None)
        return lambda: "COMMAND_ACK" in latest and latest["COMMAND_ACK"].command == command

    pump(lambda: "HEARTBEAT" in latest, "heartbeat")
    hb = latest["HEARTBEAT"]
    conn.target_system, conn.target_component = hb.get_srcSystem(), hb.get_srcComponent()
    conn.mav.request_data_stream_send(
        conn.target_system, 1, mavutil.mavlink.MAV_DATA_STREAM_ALL, 4, 1
    )
    pump(lambda: "LOCAL_POSITION_NED" in latest and "GLOBAL_POSITION_INT" in latest, "position")

    until = ack(mavutil.mavlink.MAV_CMD_DO_SET_MODE)
    conn.set_mode("GUIDED")  # pymavlink: DO_SET_MODE(CUSTOM_MODE_ENABLED, 4) for ArduCopter
    pump(until, "set mode ack")
    pump(lambda: conn.flightmode == "GUIDED", "GUIDED")
    until = ack(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
    conn.arducopter_arm()
    pump(until, "arm ack")
    pump(lambda: conn.motors_armed(), "armed")
    until = ack(mavutil.mavlink.MAV_CMD_NAV_TAKEOFF)
    conn.mav.command_long_send(
        conn.target_system, 1, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 10
    )
    pump(until, "takeoff ack")
    takeoff_result = latest["COMMAND_ACK"].result
    pump(lambda: latest["GLOBAL_POSITION_INT"].relative_alt > 9500, "10 m")
    conn.mav.set_position_target_local_ned_send(
        0,
        conn.target_system,
        1,
        mavutil.mavlink.MAV_FRAME_LOCAL_NED,
        POSITION_ONLY,
        *TARGET,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
    )

    def at_target() -> bool:
        p = latest["LOCAL_POSITION_NED"]
        return math.dist((p.x, p.y, p.z), TARGET) < 0.3

    pump(at_target, "target reached")
    conn.set_mode("LAND")
    pump(lambda: conn.flightmode == "LAND", "LAND")
    pump(lambda: not conn.motors_armed(), "disarmed")
    pump(lambda: latest["GLOBAL_POSITION_INT"].relative_alt < 200, "on the ground")
    return {
        "steps": steps,
        "types": sorted(seen),
        "bad": conn.mav.total_receive_errors,
        "unknown": seen.get("UNKNOWN", 0) + seen.get("BAD_DATA", 0),
        "autopilot": hb.autopilot,
        "mav_type": hb.type,
        "wire": conn.WIRE_PROTOCOL_VERSION,
        "takeoff_result": takeoff_result,
        "texts": texts,
    }


if __name__ == "__main__":
    print(json.dumps(main(int(sys.argv[1]))))
