"""Inbound MAVLink of the ArduCopter vehicle: its commands, SET_MODE, GUIDED targets, streams, params.

The PX4 vehicle's tables (:mod:`ecfleet.fleet.sim.protocol`) with ArduCopter's handlers in
place of PX4's where the two differ. Each handler names the ArduPilot function it follows:
``libraries/GCS_MAVLink/GCS_Common.cpp`` (``GCS_MAVLINK::...``) and
``ArduCopter/GCS_MAVLink_Copter.cpp`` (``GCS_MAVLINK_Copter::...``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

from ecfleet.fleet.mavlink import ardupilot
from ecfleet.fleet.mavlink.codec import Message, mavlink
from ecfleet.fleet.sim.physics import KinematicCommand
from ecfleet.fleet.sim.protocol import (
    BROADCAST,
    COMMANDS,
    HANDLERS,
    REPLY,
    CommandResult,
    Outgoing,
    _command,
    _local_point,
    _targets,
)

if TYPE_CHECKING:
    from ecfleet.fleet.sim.ardupilot_vehicle import ArduCopterVehicle

__all__ = ["ARDUPILOT_COMMANDS", "ARDUPILOT_HANDLERS", "STREAM_GROUPS", "guided_target"]

M = mavlink
_ACCEPTED = M.MAV_RESULT_ACCEPTED
_DENIED = M.MAV_RESULT_DENIED
_FAILED = M.MAV_RESULT_FAILED
_UNSUPPORTED = M.MAV_RESULT_UNSUPPORTED
FORCE_ARM = (2989, 21196)  # ARM_DISARM param2 that skips the arming checks
FORCE_DISARM = 21196  # ARM_DISARM param2 that skips the disarm checks (disarms in the air)

#: REQUEST_DATA_STREAM stream id -> the messages of that group this vehicle sends
#: (``GCS_MAVLINK_Parameters`` stream tables; MAV_DATA_STREAM_ALL sets them all).
STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (
        M.MAVLINK_MSG_ID_SYS_STATUS,
        152,  # MEMINFO (ardupilotmega)
        M.MAVLINK_MSG_ID_MISSION_CURRENT,
        M.MAVLINK_MSG_ID_GPS_RAW_INT,
    ),
    M.MAV_DATA_STREAM_POSITION: (
        M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    ),
    M.MAV_DATA_STREAM_EXTRA1: (M.MAVLINK_MSG_ID_ATTITUDE, 178),  # AHRS2
    M.MAV_DATA_STREAM_EXTRA2: (M.MAVLINK_MSG_ID_VFR_HUD,),
    M.MAV_DATA_STREAM_EXTRA3: (
        163,  # AHRS
        M.MAVLINK_MSG_ID_SYSTEM_TIME,
        M.MAVLINK_MSG_ID_BATTERY_STATUS,
    ),
}


def _i(x: float, default: int = 0) -> int:
    return int(round(x)) if math.isfinite(x) else default


# --------------------------------------------------------------------------- commands
def _cmd_arm(v: ArduCopterVehicle, p: tuple[float, ...], now: float) -> CommandResult:
    """``handle_command_component_arm_disarm``: ACCEPTED / FAILED, UNSUPPORTED for another param1."""
    want, magic = _i(p[0], -1), _i(p[1])
    if want == 1:
        if v.armed:
            return _ACCEPTED, []
        return (_ACCEPTED if v.try_arm(now, checks=magic not in FORCE_ARM) else _FAILED), []
    if want == 0:
        if not v.armed:
            return _ACCEPTED, []
        return (_ACCEPTED if v.try_disarm(checks=magic != FORCE_DISARM) else _FAILED), []
    return _UNSUPPORTED, []


def _cmd_takeoff(v: ArduCopterVehicle, p: tuple[float, ...], now: float) -> CommandResult:
    """``handle_MAV_CMD_NAV_TAKEOFF``: param7 m above home, param3 0 = the mode must navigate."""
    altitude = p[6] if math.isfinite(p[6]) else 0.0
    must_navigate = _i(p[2]) == 0
    return (_ACCEPTED if v.user_takeoff(altitude, must_navigate) else _FAILED), []


def _mode_result(v: ArduCopterVehicle, name: str) -> CommandResult:
    return (_ACCEPTED if v.set_mode(name) else _FAILED), []


def _cmd_set_mode(v: ArduCopterVehicle, p: tuple[float, ...], now: float) -> CommandResult:
    """``handle_command_do_set_mode``: param1 needs CUSTOM_MODE_ENABLED, param2 the mode number."""
    if not _i(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return _DENIED, []
    number = _i(p[1], -1)
    name = ardupilot.mode_name(number)
    if name.startswith("UNKNOWN"):
        return _FAILED, []
    return _mode_result(v, name)


def _cmd_land(v: ArduCopterVehicle, p: tuple[float, ...], now: float) -> CommandResult:
    return _mode_result(v, "LAND")


def _cmd_rtl(v: ArduCopterVehicle, p: tuple[float, ...], now: float) -> CommandResult:
    return _mode_result(v, "RTL")


def _cmd_loiter(v: ArduCopterVehicle, p: tuple[float, ...], now: float) -> CommandResult:
    return _mode_result(v, "LOITER")


def _cmd_mission_start(v: ArduCopterVehicle, p: tuple[float, ...], now: float) -> CommandResult:
    """``handle_MAV_CMD_MISSION_START``: param1, param2 must be 0; then AUTO (not simulated)."""
    if _i(p[0]) != 0 or _i(p[1]) != 0:
        return _DENIED, []
    return _mode_result(v, "AUTO")


def _cmd_land_start(v: ArduCopterVehicle, p: tuple[float, ...], now: float) -> CommandResult:
    """DO_LAND_START: no landing sequence in the (unflown) mission, so FAILED."""
    return _FAILED, []


def _cmd_change_speed(v: ArduCopterVehicle, p: tuple[float, ...], now: float) -> CommandResult:
    """``handle_MAV_CMD_DO_CHANGE_SPEED``: param2 > 0 m/s; param1 0/1 ground, 2 climb, 3 descent."""
    kind, speed = _i(p[0], -1), p[1]
    if not (math.isfinite(speed) and speed > 0):
        return _DENIED, []
    if kind not in (0, 1, 2, 3) or v.mode != "GUIDED":
        return _FAILED, []  # the mode does not implement set_speed_*
    v.change_speed(kind, speed)
    return _ACCEPTED, []


def _cmd_message_interval(v: ArduCopterVehicle, p: tuple[float, ...], now: float) -> CommandResult:
    """``handle_command_set_message_interval``: param3 must be 0; an unknown id is DENIED."""
    if p[2] != 0:  # NaN too (not ``is_zero``, GCS_Common.cpp)
        return _DENIED, []
    micros = p[1] if math.isfinite(p[1]) else 0.0
    if micros < 0 and micros != -1:
        return _DENIED, []
    result, extra = COMMANDS[M.MAV_CMD_SET_MESSAGE_INTERVAL](v, p, now)
    return (_ACCEPTED if result == _ACCEPTED else _DENIED), extra


def _cmd_request_message(v: ArduCopterVehicle, p: tuple[float, ...], now: float) -> CommandResult:
    """``handle_command_request_message``: the message once, FAILED if this vehicle has none."""
    msg = v.message(_i(p[0], -1))
    return (_ACCEPTED, [(msg, REPLY)]) if msg is not None else (_FAILED, [])


def _cmd_get_home(v: ArduCopterVehicle, p: tuple[float, ...], now: float) -> CommandResult:
    """``MAV_CMD_GET_HOME_POSITION``: HOME_POSITION and GPS_GLOBAL_ORIGIN; FAILED while home is unset."""
    home = v.message(M.MAVLINK_MSG_ID_HOME_POSITION)
    origin = v.message(M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
    if home is None or origin is None:
        return _FAILED, []
    return _ACCEPTED, [(home, REPLY), (origin, REPLY)]


def _cmd_reposition(v: ArduCopterVehicle, p: tuple[float, ...], now: float) -> CommandResult:
    """``handle_command_int_do_reposition`` (reached from COMMAND_INT only): fly to p5/p6/p7 in GUIDED."""
    if v.mode != "GUIDED" and not _i(p[1]) & M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
        return _DENIED, []
    point = _local_point(v, p[4], p[5], p[6])
    if point is None:
        return _DENIED, []
    if v.mode != "GUIDED" and not v.set_mode("GUIDED"):
        return _FAILED, []
    n, e, d = point
    v.set_guided(KinematicCommand("position", n, e, d), velocity=False, now=now)
    return _ACCEPTED, []


ARDUPILOT_COMMANDS: dict[
    int, Callable[[ArduCopterVehicle, tuple[float, ...], float], CommandResult]
]
ARDUPILOT_COMMANDS = {
    **COMMANDS,
    M.MAV_CMD_COMPONENT_ARM_DISARM: _cmd_arm,
    M.MAV_CMD_NAV_TAKEOFF: _cmd_takeoff,
    M.MAV_CMD_NAV_LAND: _cmd_land,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH: _cmd_rtl,
    M.MAV_CMD_NAV_LOITER_UNLIM: _cmd_loiter,
    M.MAV_CMD_DO_SET_MODE: _cmd_set_mode,
    M.MAV_CMD_MISSION_START: _cmd_mission_start,
    M.MAV_CMD_DO_LAND_START: _cmd_land_start,
    M.MAV_CMD_DO_CHANGE_SPEED: _cmd_change_speed,
    M.MAV_CMD_SET_MESSAGE_INTERVAL: _cmd_message_interval,
    M.MAV_CMD_REQUEST_MESSAGE: _cmd_request_message,
    M.MAV_CMD_GET_HOME_POSITION: _cmd_get_home,
    M.MAV_CMD_DO_REPOSITION: _cmd_reposition,
}
for _gone in (M.MAV_CMD_DO_SET_MISSION_CURRENT, M.MAV_CMD_REQUEST_PROTOCOL_VERSION):
    ARDUPILOT_COMMANDS.pop(_gone, None)  # PX4's; ArduCopter answers them otherwise or not at all


# --------------------------------------------------------------------------- messages
def _on_command_long(v: ArduCopterVehicle, msg: Message, now: float) -> list[Outgoing]:
    if msg.command == M.MAV_CMD_DO_REPOSITION:  # try_command_long_as_command_int refuses it
        ack = M.MAVLink_command_ack_message(
            msg.command,
            M.MAV_RESULT_COMMAND_INT_ONLY,
            0,
            0,
            msg.get_srcSystem(),
            msg.get_srcComponent(),
        )
        return [(ack, REPLY)] if _targets(v, msg.target_system, msg.target_component) else []
    return HANDLERS["COMMAND_LONG"](v, msg, now)


def _on_command_int(v: ArduCopterVehicle, msg: Message, now: float) -> list[Outgoing]:
    """COMMAND_INT; NAV_TAKEOFF only in MAV_FRAME_GLOBAL_RELATIVE_ALT (else DENIED), z in m."""
    if msg.command == M.MAV_CMD_NAV_TAKEOFF:
        if msg.frame not in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            if not _targets(v, msg.target_system, msg.target_component):
                return []
            ack = M.MAVLink_command_ack_message(
                msg.command, _DENIED, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
            return [(ack, REPLY)]
        params = (float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4))
        return _command(v, msg, msg.command, (*params, 0.0, 0.0, float(msg.z)), now)
    return HANDLERS["COMMAND_INT"](v, msg, now)


def _on_set_mode(v: ArduCopterVehicle, msg: Message, now: float) -> list[Outgoing]:
    """SET_MODE (``handle_set_mode``): acts only with CUSTOM_MODE_ENABLED; no ACK, as ArduPilot."""
    if msg.target_system not in (0, v.system_id):
        return []
    if msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        name = ardupilot.mode_name(msg.custom_mode)
        if not name.startswith("UNKNOWN"):
            v.set_mode(name)
    return []


_POS_BITS = 0b111
_VEL_BITS = 0b111 << 3
_ACC_BITS = 0b111 << 6
_FORCE_SET = 512
_YAW_IGNORE = 1024
_OFFSET_FRAMES = (M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED)
_BODY_FRAMES = (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED)
_LOCAL_FRAMES = (M.MAV_FRAME_LOCAL_NED, *_OFFSET_FRAMES)
_AMSL_FRAMES = (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT)
_HOME_FRAMES = (
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    M.MAV_FRAME_GLOBAL_TERRAIN_ALT,  # flat terrain at home altitude
    M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
)


def _rotate(x: float, y: float, yaw: float) -> tuple[float, float]:
    c, s = math.cos(yaw), math.sin(yaw)
    return c * x - s * y, s * x + c * y


def guided_target(
    v: ArduCopterVehicle, msg: Message, position: tuple[float, float, float] | None
) -> tuple[KinematicCommand | None, bool]:
    """The GUIDED target of a SET_POSITION_TARGET_* message, and whether it is a velocity one.

    ArduCopter reads the type_mask by group (``GCS_MAVLINK_Copter::
    handle_message_set_position_target_local_ned``): any bit of the position, velocity or
    acceleration group ignores the whole group; position with or without velocity is a
    position target (velocity as feed-forward), velocity alone a velocity target, anything
    else (acceleration alone here, or nothing) stops: the target is then None. ``position``
    is the target already resolved to local NED, or None when the group is ignored.
    """
    mask, s = msg.type_mask, v.state
    use_vel = not mask & _VEL_BITS
    if mask & _FORCE_SET and not mask & _ACC_BITS:
        return None, False
    vel = (float(msg.vx), float(msg.vy), float(msg.vz)) if use_vel else None
    if vel is not None and not all(math.isfinite(x) and abs(x) <= 1000.0 for x in vel):
        return None, False  # sane_vel_or_acc_vector
    yaw = float(msg.yaw) if not mask & _YAW_IGNORE and math.isfinite(msg.yaw) else math.nan
    if position is not None:
        vn, ve, vd = vel if vel is not None else (0.0, 0.0, 0.0)
        n, e, d = position
        return KinematicCommand("position", n, e, d, vn, ve, vd, yaw), vel is not None
    if vel is not None:
        return KinematicCommand("velocity", s.north, s.east, s.down, *vel, yaw), True
    return None, False


def _on_setpoint_local(v: ArduCopterVehicle, msg: Message, now: float) -> list[Outgoing]:
    """SET_POSITION_TARGET_LOCAL_NED: ignored outside GUIDED; LOCAL_NED from the EKF origin."""
    if not _targets(v, msg.target_system, msg.target_component) or v.mode != "GUIDED":
        return []
    frame, s = msg.coordinate_frame, v.state
    if frame not in _LOCAL_FRAMES:
        v.guided_stop(now)
        return []
    position = None
    if not msg.type_mask & _POS_BITS:
        x, y, z = float(msg.x), float(msg.y), float(msg.z)
        if not all(math.isfinite(c) for c in (x, y, z)):
            v.guided_stop(now)
            return []
        if frame in _BODY_FRAMES:
            x, y = _rotate(x, y, s.yaw)
        if frame in _OFFSET_FRAMES:
            x, y, z = s.north + x, s.east + y, s.down + z
        position = (x, y, z)
    command, velocity = guided_target(v, msg, position)
    if command is not None and frame in _BODY_FRAMES and command.kind == "velocity":
        vn, ve = _rotate(command.v_north, command.v_east, s.yaw)
        command = command._replace(v_north=vn, v_east=ve)
    if command is not None and frame in _BODY_FRAMES and math.isfinite(command.yaw):
        command = command._replace(yaw=s.yaw + command.yaw)  # yaw relative in body frames
    if command is None:
        v.guided_stop(now)
    else:
        v.set_guided(command, velocity, now)
    return []


def _on_setpoint_global(v: ArduCopterVehicle, msg: Message, now: float) -> list[Outgoing]:
    """SET_POSITION_TARGET_GLOBAL_INT: ignored outside GUIDED; alt AMSL or above home by frame."""
    if not _targets(v, msg.target_system, msg.target_component) or v.mode != "GUIDED":
        return []
    position = None
    if not msg.type_mask & _POS_BITS:
        frame = msg.coordinate_frame
        if frame not in _AMSL_FRAMES + _HOME_FRAMES:
            v.guided_stop(now)
            return []
        alt = float(msg.alt) + (v.build.home_altitude() if frame in _HOME_FRAMES else 0.0)
        position = _local_point(v, msg.lat_int * 1e-7, msg.lon_int * 1e-7, alt)
        if position is None or not math.isfinite(alt):
            v.guided_stop(now)
            return []
    command, velocity = guided_target(v, msg, position)
    if command is None:
        v.guided_stop(now)
    else:
        v.set_guided(command, velocity, now)
    return []


def _on_mission_item(v: ArduCopterVehicle, msg: Message, now: float) -> list[Outgoing]:
    """MISSION_ITEM(_INT) with ``current`` 2 is a guided fly-to (MAVProxy ``guided``), else an upload item.

    ``handle_mission_item`` -> ``handle_guided_request`` -> ``ModeAuto::do_guided``: accepted
    only in GUIDED, answered with MISSION_ACK ACCEPTED or ERROR; the altitude is AMSL
    (GLOBAL frames) or above home (the relative and terrain frames).
    """
    if msg.current != 2:
        return HANDLERS[msg.get_type()](v, msg, now)
    if not _targets(v, msg.target_system, msg.target_component):
        return []
    scale = 1e-7 if msg.get_type() == "MISSION_ITEM_INT" else 1.0
    frame, alt = msg.frame, float(msg.z)
    point = None
    if frame in _AMSL_FRAMES + _HOME_FRAMES and v.mode == "GUIDED":
        alt += v.build.home_altitude() if frame in _HOME_FRAMES else 0.0
        point = _local_point(v, msg.x * scale, msg.y * scale, alt)
    result = M.MAV_MISSION_ERROR
    if point is not None:
        v.set_guided(KinematicCommand("position", *point), velocity=False, now=now)
        result = M.MAV_MISSION_ACCEPTED
    ack = M.MAVLink_mission_ack_message(
        msg.get_srcSystem(), msg.get_srcComponent(), result, msg.mission_type
    )
    return [(ack, REPLY)]


def _on_request_data_stream(v: ArduCopterVehicle, msg: Message, now: float) -> list[Outgoing]:
    """REQUEST_DATA_STREAM (``handle_request_data_stream``): a group's rate in Hz, 0 or stop: off."""
    if not _targets(v, msg.target_system, msg.target_component):
        return []
    if msg.start_stop not in (0, 1):
        return []
    rate = float(msg.req_message_rate) if msg.start_stop == 1 else 0.0
    if msg.req_stream_id == M.MAV_DATA_STREAM_ALL:
        groups = list(STREAM_GROUPS)
    elif msg.req_stream_id in STREAM_GROUPS:
        groups = [msg.req_stream_id]
    else:
        return []
    for group in groups:
        v.set_stream_rate(STREAM_GROUPS[group], rate, now)
    return []


def _on_heartbeat(v: ArduCopterVehicle, msg: Message, now: float) -> list[Outgoing]:
    """A GCS HEARTBEAT counts for the GCS failsafe only from SYSID_MYGCS (``sysid_is_gcs``)."""
    if msg.type == M.MAV_TYPE_GCS and msg.get_srcSystem() == int(v.params["SYSID_MYGCS"]):
        v.gcs_heartbeat(now)
    return []


def _on_param_list(v: ArduCopterVehicle, msg: Message, now: float) -> list[Outgoing]:
    """PARAM_REQUEST_LIST: the banner (``send_banner``), then every PARAM_VALUE."""
    if not _targets(v, msg.target_system, msg.target_component):
        return []
    banner = [(v.build.statustext(M.MAV_SEVERITY_INFO, text), BROADCAST) for text in v.banner()]
    return banner + [(m, REPLY) for m in v.params.all_messages()]


def _on_param_set(v: ArduCopterVehicle, msg: Message, now: float) -> list[Outgoing]:
    """PARAM_SET (``handle_param_set``): stored with the parameter's type; unknown names: silence."""
    if not _targets(v, msg.target_system, msg.target_component):
        return []
    name = v.params.set(msg.param_id, msg.param_value, msg.param_type)
    if name is None:
        return []
    v.apply_params()
    return [(v.params.value_message(name), BROADCAST)]


ARDUPILOT_HANDLERS: dict[str, Callable[[ArduCopterVehicle, Message, float], list[Outgoing]]]
ARDUPILOT_HANDLERS = {
    **HANDLERS,
    "HEARTBEAT": _on_heartbeat,
    "COMMAND_LONG": _on_command_long,
    "COMMAND_INT": _on_command_int,
    "SET_MODE": _on_set_mode,
    "SET_POSITION_TARGET_LOCAL_NED": _on_setpoint_local,
    "SET_POSITION_TARGET_GLOBAL_INT": _on_setpoint_global,
    "REQUEST_DATA_STREAM": _on_request_data_stream,
    "MISSION_ITEM_INT": _on_mission_item,
    "MISSION_ITEM": _on_mission_item,
    "PARAM_REQUEST_LIST": _on_param_list,
    "PARAM_SET": _on_param_set,
}
