"""Inbound MAVLink handling of the PX4-like vehicle: commands, setpoints, parameters, ping, mission."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import TYPE_CHECKING

from ecfleet.errors import ParameterError
from ecfleet.fleet.mavlink import px4
from ecfleet.fleet.mavlink.codec import Message, mavlink
from ecfleet.fleet.mavlink.frames import Geodetic
from ecfleet.fleet.sim.messages import ProtocolVersionMessage, ftp_nak
from ecfleet.fleet.sim.mission import MISSION_MESSAGES
from ecfleet.fleet.sim.mission_mode import cmd_mission_start, cmd_set_mission_current
from ecfleet.fleet.sim.physics import KinematicCommand, stopping_point

if TYPE_CHECKING:
    from ecfleet.fleet.sim.vehicle import Vehicle

__all__ = ["BROADCAST", "COMMANDS", "HANDLERS", "REPLY", "dispatch", "run_command"]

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
_CANCELLED = 6  # MAV_RESULT_CANCELLED (MAVLink; pymavlink 2.4.50 omits it, MAVSDK decodes it)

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
    """SET_MESSAGE_INTERVAL p1 message id, p2 us (0 default, -1 off) on the link it came in on.

    PX4 keeps stream rates per MAVLink instance; a mission's own command sets every link.
    """
    msg_id = _i(p[0], -1)
    micros = p[1] if math.isfinite(p[1]) else 0.0
    links = v.streams if v.inbound_link is None else [v.streams[v.inbound_link]]
    if not all([s.set_interval(msg_id, micros, now) for s in links]):
        return _UNSUPPORTED, []
    return _ACCEPTED, []


def _cmd_get_message_interval(v: Vehicle, p: tuple[float, ...], now: float) -> CommandResult:
    """GET_MESSAGE_INTERVAL p1 message id: MESSAGE_INTERVAL of the link it came in on (PX4)."""
    msg_id = _i(p[0], -1)
    link = v.inbound_link if v.inbound_link is not None else 0
    reply = M.MAVLink_message_interval_message(msg_id, v.streams[link].interval_us(msg_id))
    return _ACCEPTED, [(reply, REPLY)]


def _send_once(v: Vehicle, msg_id: int) -> CommandResult:
    """The message once, ACCEPTED; DENIED for a message this vehicle never sends (PX4)."""
    msg = v.message(msg_id)
    if msg is None:
        return _DENIED, []
    return _ACCEPTED, [(msg, REPLY)]


def _cmd_request_message(v: Vehicle, p: tuple[float, ...], now: float) -> CommandResult:
    return _send_once(v, _i(p[0], -1))


def _cmd_capabilities(v: Vehicle, p: tuple[float, ...], now: float) -> CommandResult:
    return _send_once(v, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)


def _cmd_get_home(v: Vehicle, p: tuple[float, ...], now: float) -> CommandResult:
    return _send_once(v, M.MAVLINK_MSG_ID_HOME_POSITION)


def _local_point(
    v: Vehicle, lat: float, lon: float, alt: float
) -> tuple[float, float, float] | None:
    """Local NED of degrees / m AMSL, NaN keeping the vehicle's own; None if not a position."""
    s = v.state
    here = v.build.to_geodetic(s.north, s.east, s.down)
    try:
        g = Geodetic(
            lat if math.isfinite(lat) else here.latitude,
            lon if math.isfinite(lon) else here.longitude,
            alt if math.isfinite(alt) else here.altitude,
        )
    except ParameterError:
        return None
    return v.build.to_local(g)


def _cmd_reposition(v: Vehicle, p: tuple[float, ...], now: float) -> CommandResult:
    """DO_REPOSITION (MAVSDK goto_location, QGC's go-to and change altitude), as PX4's navigator.

    Holds at p5/p6 degrees, p7 m AMSL, flying at p1 m/s when p1 > 0 (else the cruise speed;
    entering from another mode resets it to MPC_XY_CRUISE). Without both p5 and p6 (NaN; in
    COMMAND_INT, INT32_MAX) the horizontal target stays (the hold point in HOLD, else the
    vehicle's position) and only the altitude changes; a NaN p7 keeps the present altitude;
    all of p4..p7 NaN pauses at the stopping point.
    """
    if not v.armed or v.state.on_ground:
        return _TEMP, []
    s, (lat, lon, alt) = v.state, p[4:7]
    if math.isfinite(lat) and math.isfinite(lon):
        point = _local_point(v, lat, lon, alt)
    elif math.isfinite(alt) or math.isfinite(p[3]):
        n, e = v.target[:2] if v.mode == "HOLD" else (s.north, s.east)
        g = v.build.to_geodetic(n, e, s.down)
        point = _local_point(v, g.latitude, g.longitude, alt)
    else:
        point = stopping_point(s, v.limits)  # a pause (PX4 preproject_stop_point)
    if point is None:
        return _DENIED, []
    n, e, d = point
    speed = p[0] if math.isfinite(p[0]) and p[0] > 0 else None
    if speed is None and v.mode != "HOLD":
        v.cruise = max(0.1, v.params["MPC_XY_CRUISE"])
    v.enter_mode("HOLD")
    v.target = (n, e, min(d, -0.5))  # never a target below half a metre above home
    if speed is not None:
        v.cruise = min(speed, v.limits.max_speed)
    return _ACCEPTED, []


# DO_CHANGE_SPEED param1 -> the limit it sets, and the MPC_* parameter that caps it.
_SPEED_TYPES = {
    0: ("max_speed", "MPC_XY_VEL_MAX"),  # airspeed: no wind, so ground speed
    1: ("max_speed", "MPC_XY_VEL_MAX"),
    2: ("max_climb", "MPC_Z_VEL_MAX_UP"),
    3: ("max_descent", "MPC_Z_VEL_MAX_DN"),
}


def _cmd_change_speed(v: Vehicle, p: tuple[float, ...], now: float) -> CommandResult:
    """DO_CHANGE_SPEED: p1 0/1 horizontal, 2 climb, 3 descent; p2 m/s (-1 keep, -2 default).

    The speed caps every mode (offboard, hold, goto, return) up to its MPC_* parameter.
    """
    kind = _SPEED_TYPES.get(_i(p[0], -1))
    speed = p[1]
    if kind is None or not math.isfinite(speed) or (speed <= 0 and speed not in (-1.0, -2.0)):
        return _DENIED, []
    if speed == -1.0:
        return _ACCEPTED, []
    field, param = kind
    ceiling = max(0.1, v.params[param])
    v.limits = replace(v.limits, **{field: ceiling if speed == -2.0 else min(speed, ceiling)})
    if field == "max_speed":  # PX4: the new cruise speed of the autonomous modes; -2 its default
        v.cruise = max(0.1, v.params["MPC_XY_CRUISE"]) if speed == -2.0 else v.limits.max_speed
    return _ACCEPTED, []


def _cmd_set_home(v: Vehicle, p: tuple[float, ...], now: float) -> CommandResult:
    """DO_SET_HOME: p1 = 1 the current position, else p5/p6 degrees and p7 m AMSL.

    Moves HOME_POSITION, the return point and the reference of relative altitudes; the
    local NED origin (GPS_GLOBAL_ORIGIN) stays, as on PX4.
    """
    s = v.state
    point: tuple[float, float, float] | None
    if _i(p[0]) == 1:
        point = (s.north, s.east, s.down)
    elif all(math.isfinite(x) for x in p[4:7]):
        point = _local_point(v, p[4], p[5], p[6])
    else:
        point = None
    if point is None:
        return _DENIED, []
    v.build.home_local = point
    home = v.message(M.MAVLINK_MSG_ID_HOME_POSITION)
    return _ACCEPTED, [(home, BROADCAST)]


def _cmd_land_start(v: Vehicle, p: tuple[float, ...], now: float) -> CommandResult:
    """DO_LAND_START without a mission landing sequence: CANCELLED, as PX4's navigator answers."""
    v.status(M.MAV_SEVERITY_WARNING, "Planned mission landing not available")
    return _CANCELLED, []


def _cmd_reboot(v: Vehicle, p: tuple[float, ...], now: float) -> CommandResult:
    """PREFLIGHT_REBOOT_SHUTDOWN p1 = 1: reboot after the ACK, only while disarmed (PX4)."""
    if v.armed:
        v.status(M.MAV_SEVERITY_CRITICAL, "Reboot denied: vehicle armed")
        return _DENIED, []
    if _i(p[0]) != 1:
        return _UNSUPPORTED, []  # nothing for the autopilot (0), or no shutdown / bootloader
    v.reboot_requested = True
    return _ACCEPTED, []


def _cmd_protocol_version(v: Vehicle, p: tuple[float, ...], now: float) -> CommandResult:
    return _send_once(v, ProtocolVersionMessage.id)


_COMMANDS: dict[int, Callable[[Vehicle, tuple[float, ...], float], CommandResult]] = {
    M.MAV_CMD_COMPONENT_ARM_DISARM: _cmd_arm,
    M.MAV_CMD_NAV_TAKEOFF: _cmd_takeoff,
    M.MAV_CMD_NAV_LAND: _cmd_land,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH: _cmd_rtl,
    M.MAV_CMD_DO_SET_MODE: _cmd_set_mode,
    M.MAV_CMD_SET_MESSAGE_INTERVAL: _cmd_message_interval,
    M.MAV_CMD_GET_MESSAGE_INTERVAL: _cmd_get_message_interval,
    M.MAV_CMD_REQUEST_MESSAGE: _cmd_request_message,
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _cmd_capabilities,
    M.MAV_CMD_GET_HOME_POSITION: _cmd_get_home,
    M.MAV_CMD_DO_REPOSITION: _cmd_reposition,
    M.MAV_CMD_DO_CHANGE_SPEED: _cmd_change_speed,
    M.MAV_CMD_DO_SET_HOME: _cmd_set_home,
    M.MAV_CMD_DO_LAND_START: _cmd_land_start,
    M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: _cmd_reboot,
    M.MAV_CMD_REQUEST_PROTOCOL_VERSION: _cmd_protocol_version,
    M.MAV_CMD_MISSION_START: cmd_mission_start,
    M.MAV_CMD_DO_SET_MISSION_CURRENT: cmd_set_mission_current,
}


def _command(
    v: Vehicle, msg: Message, command: int, params: tuple[float, ...] | None, now: float
) -> list[Outgoing]:
    """Run ``command`` and ACK it; ``params`` None: DENIED without running it."""
    if not _targets(v, msg.target_system, msg.target_component):
        return []
    handler = v.commands.get(command)
    extra: list[Outgoing]
    if params is None:
        result, extra = _DENIED, []
    else:
        result, extra = handler(v, params, now) if handler else (_UNSUPPORTED, [])
    ack = M.MAVLink_command_ack_message(
        command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
    )
    return [(ack, REPLY), *extra]


def run_command(v: Vehicle, command: int, params: tuple[float, ...], now: float) -> int:
    """Run one MAV_CMD for the vehicle itself (a mission's DO_ item); its MAV_RESULT."""
    handler = v.commands.get(command)
    return handler(v, params, now)[0] if handler else _UNSUPPORTED


def _on_command_long(v: Vehicle, msg: Message, now: float) -> list[Outgoing]:
    params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
    return _command(v, msg, msg.command, tuple(float(x) for x in params), now)


_RELATIVE_FRAMES = (
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    M.MAV_FRAME_GLOBAL_TERRAIN_ALT,  # the terrain is flat, at home altitude
    M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
)
_ABSOLUTE_FRAMES = (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT)
_POSITION_COMMANDS = (M.MAV_CMD_DO_REPOSITION, M.MAV_CMD_DO_SET_HOME)


_INT32_MAX = 2**31 - 1  # x and y both INT32_MAX: no latitude / longitude given
_NAN_AS_INT = 0x7FF80000  # a float NaN's bits sent as an int by mistake


def _on_command_int(v: Vehicle, msg: Message, now: float) -> list[Outgoing]:
    # As PX4's mavlink_receiver: x = y = INT32_MAX become NaN ("unchanged"), and a NaN sent
    # as an integer is DENIED rather than read as 214 degrees.
    if msg.x == _NAN_AS_INT and msg.y == _NAN_AS_INT:
        return _command(v, msg, msg.command, None, now)
    unset = msg.x == _INT32_MAX and msg.y == _INT32_MAX
    x, y = (math.nan, math.nan) if unset else (float(msg.x), float(msg.y))
    z = float(msg.z)
    if msg.command in _POSITION_COMMANDS:
        # Global frames carry degrees * 1e7 in x/y; make z AMSL like COMMAND_LONG's param7.
        x, y = x * 1e-7, y * 1e-7
        if msg.frame in _RELATIVE_FRAMES:
            z += v.build.home_altitude()
    params = (float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4), x, y, z)
    return _command(v, msg, msg.command, params, now)


# --------------------------------------------------------------------------- setpoints
_OFFSET_FRAMES = (M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED)
_BODY_FRAMES = (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED)
_LOCAL_FRAMES = (M.MAV_FRAME_LOCAL_NED, *_OFFSET_FRAMES)
Axes = list[float | None]


def _axes(values: tuple[float, float, float], bits: tuple[int, ...], mask: int) -> Axes:
    """The three values with ignored (type_mask) or non-finite ones as None."""
    (x, y, z), (bx, by, bz), finite = values, bits, math.isfinite
    return [
        x if not mask & bx and finite(x) else None,
        y if not mask & by and finite(y) else None,
        z if not mask & bz and finite(z) else None,
    ]


def _from_body(axes: Axes, yaw: float) -> Axes:
    """Forward / right / down at heading ``yaw`` (rad) to north / east / down."""
    if axes[0] is None and axes[1] is None:
        return axes
    fwd, right = axes[0] or 0.0, axes[1] or 0.0
    c, sn = math.cos(yaw), math.sin(yaw)
    return [c * fwd - sn * right, sn * fwd + c * right, axes[2]]


def _kinematic(v: Vehicle, pos: Axes, vel: Axes, yaw: float) -> KinematicCommand | None:
    """Position (unset axes keep the current position) wins over velocity (unset axes 0).

    A position with a velocity is a moving target: the velocity is the feed-forward PX4's
    position controller adds to its output (a trajectory setpoint, MAVSDK's
    ``set_position_velocity_ned``).
    """
    s = v.state
    n, e, d = pos
    vn, ve, vd = vel
    if n is not None or e is not None or d is not None:
        return KinematicCommand(
            "position",
            s.north if n is None else n,
            s.east if e is None else e,
            s.down if d is None else d,
            v_north=vn or 0.0,
            v_east=ve or 0.0,
            v_down=vd or 0.0,
            yaw=yaw,
        )
    if vn is not None or ve is not None or vd is not None:
        return KinematicCommand(
            "velocity", v_north=vn or 0.0, v_east=ve or 0.0, v_down=vd or 0.0, yaw=yaw
        )
    return None


def _yaw(msg: Message) -> float:
    """The absolute heading target of a setpoint, rad (NaN: keep the heading)."""
    return msg.yaw if not msg.type_mask & _IGNORE_YAW and math.isfinite(msg.yaw) else math.nan


def setpoint_command(v: Vehicle, msg: Message) -> KinematicCommand | None:
    """Turn a SET_POSITION_TARGET_LOCAL_NED into a kinematic command, or None if it sets nothing.

    LOCAL_NED positions are absolute; LOCAL_OFFSET_NED, BODY_NED and BODY_OFFSET_NED
    positions are offsets from the current position (MAVProxy's ``position`` sends
    BODY_NED), in north / east / down for the first and forward / right / down at the
    current heading for the body frames, whose velocities are forward / right / down too.
    Ignored (or NaN) position axes keep the current position; ignored velocity axes are
    zero. Position wins over velocity, which it takes as feed-forward; yaw is absolute in
    every frame.
    """
    mask, s, frame = msg.type_mask, v.state, msg.coordinate_frame
    pos = _axes((msg.x, msg.y, msg.z), _IGNORE_POS, mask)
    vel = _axes((msg.vx, msg.vy, msg.vz), _IGNORE_VEL, mask)
    if frame in _BODY_FRAMES:
        pos, vel = _from_body(pos, s.yaw), _from_body(vel, s.yaw)
    if frame in _OFFSET_FRAMES and any(x is not None for x in pos):
        here = (s.north, s.east, s.down)
        pos = [h + (x or 0.0) for h, x in zip(here, pos, strict=True)]
    return _kinematic(v, pos, vel, _yaw(msg))


def _offset_key(msg: Message) -> tuple[float, ...]:
    fields = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.yaw)
    return (msg.coordinate_frame, msg.type_mask, *fields)


def _on_setpoint(v: Vehicle, msg: Message, now: float) -> list[Outgoing]:
    if not _targets(v, msg.target_system, msg.target_component):
        return []
    frame = msg.coordinate_frame
    if frame not in _LOCAL_FRAMES:
        v.status(M.MAV_SEVERITY_CRITICAL, f"coordinate frame {frame} unsupported")
        return []
    # A stream repeating one offset setpoint keeps the target it first resolved to, so the
    # vehicle goes the offset once instead of chasing a target that moves with it.
    key = _offset_key(msg) if frame in _OFFSET_FRAMES else None
    held = v.offset_setpoint
    if key is not None and held is not None and held[0] == key and v.has_offboard_signal(now):
        command: KinematicCommand | None = held[1]
    else:
        command = setpoint_command(v, msg)
        if key is not None and command is not None and command.kind == "position":
            v.offset_setpoint = (key, command)
    return _use_setpoint(v, command, now)


def _use_setpoint(v: Vehicle, command: KinematicCommand | None, now: float) -> list[Outgoing]:
    """Record a valid setpoint: the offboard target and the proof of life (any mode)."""
    if command is not None:
        v.offboard = command
        v.last_setpoint = now
    return []


def global_setpoint_command(v: Vehicle, msg: Message) -> KinematicCommand | None:
    """Turn a SET_POSITION_TARGET_GLOBAL_INT into a kinematic command (None: sets nothing).

    ``lat_int`` / ``lon_int`` are degrees * 1e7, ``alt`` metres AMSL (GLOBAL, GLOBAL_INT) or
    above home (the relative and terrain frames: the terrain is flat at home altitude);
    velocities are north / east / down m/s. Type mask as for the local setpoint.
    """
    mask = msg.type_mask
    lat, lon, alt = _axes((msg.lat_int * 1e-7, msg.lon_int * 1e-7, msg.alt), _IGNORE_POS, mask)
    vel = _axes((msg.vx, msg.vy, msg.vz), _IGNORE_VEL, mask)
    pos: Axes = [None, None, None]
    if lat is not None or lon is not None or alt is not None:
        if alt is not None and msg.coordinate_frame in _RELATIVE_FRAMES:
            alt += v.build.home_altitude()
        nan = math.nan
        point = _local_point(
            v, nan if lat is None else lat, nan if lon is None else lon, nan if alt is None else alt
        )
        if point is None:
            return None
        pos = list(point)
    return _kinematic(v, pos, vel, _yaw(msg))


def _on_setpoint_global(v: Vehicle, msg: Message, now: float) -> list[Outgoing]:
    if not _targets(v, msg.target_system, msg.target_component):
        return []
    frame = msg.coordinate_frame
    if frame not in _ABSOLUTE_FRAMES + _RELATIVE_FRAMES:
        v.status(M.MAV_SEVERITY_CRITICAL, f"coordinate frame {frame} unsupported")
        return []
    return _use_setpoint(v, global_setpoint_command(v, msg), now)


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


def _on_ftp(v: Vehicle, msg: Message, now: float) -> list[Outgoing]:
    """MAVFTP: no file system here, so every request is refused at once with a NAK."""
    if not _targets(v, msg.target_system, msg.target_component):
        return []
    return [(ftp_nak(msg), REPLY)]


def _on_heartbeat(v: Vehicle, msg: Message, now: float) -> list[Outgoing]:
    if msg.type == M.MAV_TYPE_GCS:
        v.gcs_heartbeat(now)
    return []


_HANDLERS: dict[str, Callable[[Vehicle, Message, float], list[Outgoing]]] = {
    "HEARTBEAT": _on_heartbeat,
    "COMMAND_LONG": _on_command_long,
    "COMMAND_INT": _on_command_int,
    "SET_POSITION_TARGET_LOCAL_NED": _on_setpoint,
    "SET_POSITION_TARGET_GLOBAL_INT": _on_setpoint_global,
    "FILE_TRANSFER_PROTOCOL": _on_ftp,
    "PARAM_REQUEST_LIST": _on_param_list,
    "PARAM_REQUEST_READ": _on_param_read,
    "PARAM_SET": _on_param_set,
    "PING": _on_ping,
    "TIMESYNC": _on_timesync,
    **dict.fromkeys(MISSION_MESSAGES, _on_mission),
}


def dispatch(v: Vehicle, msg: Message, now: float) -> list[Outgoing]:
    """Handle one inbound message; return the replies (``REPLY``) and broadcasts (``BROADCAST``).

    The vehicle's own tables (:attr:`Vehicle.handlers`, :attr:`Vehicle.commands`) say how:
    an autopilot flavour brings its own.
    """
    handler = v.handlers.get(msg.get_type())
    return handler(v, msg, now) if handler else []


#: The PX4 vehicle's command handlers by MAV_CMD, and message handlers by message type.
COMMANDS = _COMMANDS
HANDLERS = _HANDLERS
