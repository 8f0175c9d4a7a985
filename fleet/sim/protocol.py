"""Inbound MAVLink handling of the PX4-like vehicle: commands, setpoints, parameters, ping, mission."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

from ecfleet.fleet.mavlink import px4
from ecfleet.fleet.mavlink.codec import Message, mavlink
from ecfleet.fleet.sim.messages import global_to_local, local_to_global
from ecfleet.fleet.sim.mission import MISSION_MESSAGES
from ecfleet.fleet.sim.mission_mode import cmd_mission_start, cmd_set_mission_current
from ecfleet.fleet.sim.physics import KinematicCommand

if TYPE_CHECKING:
    from ecfleet.fleet.sim.vehicle import Vehicle

__all__ = ["BROADCAST", "REPLY", "dispatch"]

M = mavlink
REPLY = "reply"  # send to the address the handled message came from
BROADCAST = "all"  # send to every telemetry destination
Outgoing = tuple[Message, str]

FORCE_MAGIC = 21196  # ARM_DISARM param2 that forces arming / in-air disarming
_MODE_BY_PAIR = {(int(main), int(sub)): name for name, (main, sub) in px4.MODES.items()}
_NO_RC_MODES = {"MANUAL", "ALTCTL", "STABILIZED", "ACRO"}
_ACCEPTED = M.MAV_RESULT_ACCEPTED
_TEMP = M.MAV_RESULT_TEMPORARILY_REJECTED
_DENIED = M.MAV_RESULT_DENIED
_UNSUPPORTED = M.MAV_RESULT_UNSUPPORTED

# type_mask ignore bits of SET_POSITION_TARGET_LOCAL_NED
_IGNORE_POS = (1, 2, 4)
_IGNORE_VEL = (8, 16, 32)
_IGNORE_YAW = 1024


def _i(x: float, default: int = 0) -> int:
    return int(round(x)) if math.isfinite(x) else default


def _targets(v: Vehicle, target_system: int, target_component: int) -> bool:
    return target_system in (0, v.system_id) and target_component in (0, 1)


# --------------------------------------------------------------------------- commands
CommandResult = tuple[int, list[Outgoing]]


def _cmd_arm(v: Vehicle, p: tuple[float, ...], now: float) -> CommandResult:
    want = _i(p[0], -1)
    force = _i(p[1], 0) == FORCE_MAGIC
    if want not in (0, 1):
        v.status(M.MAV_SEVERITY_CRITICAL, "Unsupported ARM_DISARM param")
        return _DENIED, []
    if want == 1:
        if v.armed:
            return _ACCEPTED, []
        if not v.state.on_ground and not force:
            return _TEMP, []
        if v.mode == "OFFBOARD" and not v.has_offboard_signal(now):
            v.status(M.MAV_SEVERITY_CRITICAL, "Arming denied: offboard signal lost")
            return _TEMP, []
        v.arm(now)
        return _ACCEPTED, []
    if not v.armed:
        return _ACCEPTED, []
    if not v.state.on_ground and not force:
        v.status(M.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
        return _TEMP, []
    v.disarm("Disarmed by external command")
    return _ACCEPTED, []


def _takeoff_altitude(v: Vehicle, amsl: float) -> float:
    """Height above home for NAV_TAKEOFF's param7 (AMSL; NaN -> MIS_TAKEOFF_ALT)."""
    default = v.params["MIS_TAKEOFF_ALT"]
    if not math.isfinite(amsl):
        return default
    height = amsl - v.build.home.altitude
    if height < 1.0:
        v.status(M.MAV_SEVERITY_WARNING, "Takeoff altitude below home, using MIS_TAKEOFF_ALT")
        return default
    return height


def _cmd_takeoff(v: Vehicle, p: tuple[float, ...], now: float) -> CommandResult:
    if not v.armed:
        v.status(M.MAV_SEVERITY_CRITICAL, "Takeoff denied: disarmed")
        return _TEMP, []
    v.enter_mode("TAKEOFF", _takeoff_altitude(v, p[6]))
    return _ACCEPTED, []


def _cmd_land(v: Vehicle, p: tuple[float, ...], now: float) -> CommandResult:
    v.enter_mode("LAND")
    return _ACCEPTED, []


def _cmd_rtl(v: Vehicle, p: tuple[float, ...], now: float) -> CommandResult:
    v.enter_mode("RTL")
    return _ACCEPTED, []


def _cmd_set_mode(v: Vehicle, p: tuple[float, ...], now: float) -> CommandResult:
    if not _i(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return _UNSUPPORTED, []
    main, sub = _i(p[1]), _i(p[2])
    name = _MODE_BY_PAIR.get((main, sub if main == px4.MainMode.AUTO else 0))
    if name is None:
        return _DENIED, []
    if name == v.mode:
        return _ACCEPTED, []
    if name == "OFFBOARD" and not v.has_offboard_signal(now):
        v.status(M.MAV_SEVERITY_CRITICAL, "Switching to Offboard is currently not available")
        return _TEMP, []
    if name == "TAKEOFF" and not v.armed:
        return _TEMP, []
    if name == "MISSION":
        return v.mission_mode.start(v), []
    if name in _NO_RC_MODES:
        v.status(M.MAV_SEVERITY_CRITICAL, "No manual control input")
        return _TEMP, []
    v.enter_mode(name)
    return _ACCEPTED, []


def _cmd_message_interval(v: Vehicle, p: tuple[float, ...], now: float) -> CommandResult:
    msg_id = _i(p[0], -1)
    if msg_id not in v.intervals:
        return _UNSUPPORTED, []
    micros = p[1] if math.isfinite(p[1]) else 0.0
    if micros < 0:
        v.intervals[msg_id] = None
    else:
        v.intervals[msg_id] = v.default_interval(msg_id) if micros == 0 else micros / 1e6
        v.due[msg_id] = now
    return _ACCEPTED, []


def _send_once(v: Vehicle, msg_id: int) -> CommandResult:
    msg = v.message(msg_id)
    if msg is None:
        return _UNSUPPORTED, []
    return _ACCEPTED, [(msg, REPLY)]


def _cmd_request_message(v: Vehicle, p: tuple[float, ...], now: float) -> CommandResult:
    return _send_once(v, _i(p[0], -1))


def _cmd_capabilities(v: Vehicle, p: tuple[float, ...], now: float) -> CommandResult:
    return _send_once(v, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)


def _cmd_get_home(v: Vehicle, p: tuple[float, ...], now: float) -> CommandResult:
    return _send_once(v, M.MAVLINK_MSG_ID_HOME_POSITION)


def _cmd_reposition(v: Vehicle, p: tuple[float, ...], now: float) -> CommandResult:
    """DO_REPOSITION (MAVSDK goto_location): hold at p5/p6 degrees, p7 m AMSL; NaN keeps the axis."""
    if not v.armed or v.state.on_ground:
        return _TEMP, []
    s = v.state
    lat, lon, alt = local_to_global(v.build.home, s.north, s.east, s.down)
    n, e, d = global_to_local(
        v.build.home,
        p[4] if math.isfinite(p[4]) else lat,
        p[5] if math.isfinite(p[5]) else lon,
        p[6] if math.isfinite(p[6]) else alt,
    )
    v.enter_mode("HOLD")
    v.target = (n, e, min(d, -0.5))  # never a target below half a metre above home
    return _ACCEPTED, []


_COMMANDS: dict[int, Callable[[Vehicle, tuple[float, ...], float], CommandResult]] = {
    M.MAV_CMD_COMPONENT_ARM_DISARM: _cmd_arm,
    M.MAV_CMD_NAV_TAKEOFF: _cmd_takeoff,
    M.MAV_CMD_NAV_LAND: _cmd_land,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH: _cmd_rtl,
    M.MAV_CMD_DO_SET_MODE: _cmd_set_mode,
    M.MAV_CMD_SET_MESSAGE_INTERVAL: _cmd_message_interval,
    M.MAV_CMD_REQUEST_MESSAGE: _cmd_request_message,
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _cmd_capabilities,
    M.MAV_CMD_GET_HOME_POSITION: _cmd_get_home,
    M.MAV_CMD_DO_REPOSITION: _cmd_reposition,
    M.MAV_CMD_MISSION_START: cmd_mission_start,
    M.MAV_CMD_DO_SET_MISSION_CURRENT: cmd_set_mission_current,
}


def _command(
    v: Vehicle, msg: Message, command: int, params: tuple[float, ...], now: float
) -> list[Outgoing]:
    if not _targets(v, msg.target_system, msg.target_component):
        return []
    handler = _COMMANDS.get(command)
    result, extra = handler(v, params, now) if handler else (_UNSUPPORTED, [])
    ack = M.MAVLink_command_ack_message(
        command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
    )
    return [(ack, REPLY), *extra]


def _on_command_long(v: Vehicle, msg: Message, now: float) -> list[Outgoing]:
    params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
    return _command(v, msg, msg.command, tuple(float(x) for x in params), now)


_RELATIVE_FRAMES = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)


def _on_command_int(v: Vehicle, msg: Message, now: float) -> list[Outgoing]:
    x, y, z = float(msg.x), float(msg.y), float(msg.z)
    if msg.command == M.MAV_CMD_DO_REPOSITION:
        # Global frames carry degrees * 1e7 in x/y; make z AMSL like COMMAND_LONG's param7.
        x, y = x * 1e-7, y * 1e-7
        if msg.frame in _RELATIVE_FRAMES:
            z += v.build.home.altitude
    params = (float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4), x, y, z)
    return _command(v, msg, msg.command, params, now)


# --------------------------------------------------------------------------- setpoints
def setpoint_command(v: Vehicle, msg: Message) -> KinematicCommand | None:
    """Turn a SET_POSITION_TARGET_LOCAL_NED into a kinematic command, or None if it sets nothing.

    Position axes that are ignored (or NaN) while others are set keep the current
    position; ignored velocity axes are zero. Position wins over velocity.
    """
    mask, s = msg.type_mask, v.state
    yaw = msg.yaw if not mask & _IGNORE_YAW and math.isfinite(msg.yaw) else math.nan
    pos = [
        x if not mask & bit and math.isfinite(x) else None
        for x, bit in zip((msg.x, msg.y, msg.z), _IGNORE_POS, strict=True)
    ]
    vel = [
        x if not mask & bit and math.isfinite(x) else None
        for x, bit in zip((msg.vx, msg.vy, msg.vz), _IGNORE_VEL, strict=True)
    ]
    if msg.coordinate_frame == M.MAV_FRAME_BODY_NED:
        pos = [None, None, None]
        if any(x is not None for x in vel):
            fwd, right = vel[0] or 0.0, vel[1] or 0.0
            c, sn = math.cos(s.yaw), math.sin(s.yaw)
            vel = [c * fwd - sn * right, sn * fwd + c * right, vel[2]]
    if any(x is not None for x in pos):
        current = (s.north, s.east, s.down)
        n, e, d = (x if x is not None else c for x, c in zip(pos, current, strict=True))
        return KinematicCommand("position", n, e, d, yaw=yaw)
    if any(x is not None for x in vel):
        vn, ve, vd = (x or 0.0 for x in vel)
        return KinematicCommand("velocity", v_north=vn, v_east=ve, v_down=vd, yaw=yaw)
    return None


def _on_setpoint(v: Vehicle, msg: Message, now: float) -> list[Outgoing]:
    if not _targets(v, msg.target_system, msg.target_component):
        return []
    if msg.coordinate_frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED):
        v.status(M.MAV_SEVERITY_CRITICAL, f"coordinate frame {msg.coordinate_frame} unsupported")
        return []
    command = setpoint_command(v, msg)
    if command is None:
        return []
    v.offboard = command
    v.last_setpoint = now
    return []


# --------------------------------------------------------------------------- parameters, misc
def _on_param_list(v: Vehicle, msg: Message, now: float) -> list[Outgoing]:
    if not _targets(v, msg.target_system, msg.target_component):
        return []
    return [(m, REPLY) for m in v.params.all_messages()]


def _on_param_read(v: Vehicle, msg: Message, now: float) -> list[Outgoing]:
    if not _targets(v, msg.target_system, msg.target_component):
        return []
    name = v.params.lookup(msg.param_id, msg.param_index)
    return [] if name is None else [(v.params.value_message(name), REPLY)]


def _on_param_set(v: Vehicle, msg: Message, now: float) -> list[Outgoing]:
    if not _targets(v, msg.target_system, msg.target_component):
        return []
    name = v.params.set(msg.param_id, msg.param_value, msg.param_type)
    if name is None:
        v.status(M.MAV_SEVERITY_WARNING, "Parameter set rejected")
        return []
    v.apply_params()
    return [(v.params.value_message(name), REPLY)]


def _on_ping(v: Vehicle, msg: Message, now: float) -> list[Outgoing]:
    if msg.target_system != 0:
        return []  # a reply to someone's ping, not a request
    reply = M.MAVLink_ping_message(
        msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
    )
    return [(reply, REPLY)]


def _on_timesync(v: Vehicle, msg: Message, now: float) -> list[Outgoing]:
    if msg.tc1 != 0:
        return []
    tc1 = max(1, int((now - v.boot) * 1e9))  # 0 would read as a request
    return [(M.MAVLink_timesync_message(tc1, msg.ts1), REPLY)]


def _on_mission(v: Vehicle, msg: Message, now: float) -> list[Outgoing]:
    if not _targets(v, msg.target_system, msg.target_component):
        return []
    return [(m, REPLY) for m in v.mission.handle(msg, now)]


def _on_heartbeat(v: Vehicle, msg: Message, now: float) -> list[Outgoing]:
    if msg.type == M.MAV_TYPE_GCS:
        v.gcs_heartbeat(now)
    return []


_HANDLERS: dict[str, Callable[[Vehicle, Message, float], list[Outgoing]]] = {
    "HEARTBEAT": _on_heartbeat,
    "COMMAND_LONG": _on_command_long,
    "COMMAND_INT": _on_command_int,
    "SET_POSITION_TARGET_LOCAL_NED": _on_setpoint,
    "PARAM_REQUEST_LIST": _on_param_list,
    "PARAM_REQUEST_READ": _on_param_read,
    "PARAM_SET": _on_param_set,
    "PING": _on_ping,
    "TIMESYNC": _on_timesync,
    **dict.fromkeys(MISSION_MESSAGES, _on_mission),
}


def dispatch(v: Vehicle, msg: Message, now: float) -> list[Outgoing]:
    """Handle one inbound message; return the replies (``REPLY``) and broadcasts (``BROADCAST``)."""
    handler = _HANDLERS.get(msg.get_type())
    return handler(v, msg, now) if handler else []
