"""Sans-I/O PX4-like vehicle: MAVLink messages in, messages out, kinematics stepped on the caller's clock."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any, ClassVar

import numpy as np

from ecfleet.coverage.fields import GaussianBumps
from ecfleet.errors import ParameterError
from ecfleet.fleet.mavlink.codec import Message, mavlink
from ecfleet.fleet.mavlink.frames import Geodetic
from ecfleet.fleet.sim.battery import (
    DEFAULT_BATTERY,
    BatteryModel,
    SimBattery,
    battery_params,
    power_draw,
)
from ecfleet.fleet.sim.fence_breach import FenceMonitor
from ecfleet.fleet.sim.messages import (
    ParamTable,
    ProtocolVersionMessage,
    VehicleMessageBuilder,
    default_params,
)
from ecfleet.fleet.sim.mission import MissionServer
from ecfleet.fleet.sim.mission_mode import MissionMode
from ecfleet.fleet.sim.physics import KinematicCommand, KinematicState, Limits, step, stopping_point
from ecfleet.fleet.sim.protocol import (
    BROADCAST,
    COMMANDS,
    HANDLERS,
    REPLY,
    Outgoing,
    dispatch,
    run_command,
)
from ecfleet.fleet.sim.px4_params import px4_setup_params
from ecfleet.fleet.sim.streams import StreamSchedule

__all__ = ["BROADCAST", "PHYSICS_DT", "REPLY", "Vehicle", "VehicleTruth"]


PHYSICS_DT = 0.02  # s, 50 Hz physics
_HOLD_LIKE = {"HOLD", "POSCTL", "READY"}
_IDLE = KinematicCommand("idle")

M = mavlink
# Default stream intervals (sim seconds) by message id; SET_MESSAGE_INTERVAL changes them per link.
DEFAULT_INTERVALS: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 0.1,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1.0 / 30.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.2,  # PX4 GCS link rate; each one is a geodetic conversion
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 2.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 2.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 0.2,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    M.MAVLINK_MSG_ID_ALTITUDE: 1.0,
    M.MAVLINK_MSG_ID_VFR_HUD: 0.25,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
}


@dataclass(frozen=True, slots=True)
class VehicleTruth:
    """The simulated vehicle's true state in the mission frame (for tests and scoring).

    Attributes
    ----------
    north, east : float
        Mission-frame position, m from the mission origin.
    up : float
        Height above the origin altitude, m.
    v_north, v_east, v_up : float
        Velocity, m/s.
    mode : str
        PX4 mode name (see :mod:`ecfleet.fleet.mavlink.px4`).
    armed, landed : bool
        Armed flag; resting on the ground.
    """

    north: float
    east: float
    up: float
    v_north: float
    v_east: float
    v_up: float
    mode: str
    armed: bool
    landed: bool


class Vehicle:
    """One PX4-like quadrotor: the protocol state machine around :func:`ecfleet.fleet.sim.physics.step`.

    Feed received messages to :meth:`handle` (with the link they came in on) and call
    :meth:`step_to` regularly, then :meth:`due_streams` for each link; all return the
    messages to send. :meth:`tick` is both for a vehicle with one link. Times are
    sim-clock seconds.

    Like PX4, which keeps stream rates per MAVLink instance, each link has its own stream
    schedule (:attr:`streams`): a SET_MESSAGE_INTERVAL changes the streams of the link it
    came in on only. Events (STATUSTEXT, mode changes), readings and mission traffic go
    to every link.

    Parameters
    ----------
    system_id : int
        MAVLink system id (component is always 1).
    start : tuple of float
        Spawn point ``(north, east)`` in the mission frame, m; the local NED origin.
    home : Geodetic
        Geodetic position of the spawn point on the ground.
    limits : Limits
        Kinematic limits.
    now : float
        Boot time on the sim clock, s.
    field : GaussianBumps or None
        True field sampled by the sensor (mission-frame metres); None disables the sensor.
    noise_std : float
        Standard deviation of the additive Gaussian sensor noise.
    sensor_rate_hz : float
        Sensor sampling rate, Hz (sim time).
    rng : numpy.random.Generator or None
        Source of sensor noise; required when ``noise_std > 0``.
    unix_offset : float
        Unix time minus sim time, s (for SYSTEM_TIME).
    battery : BatteryModel
        The pack and power draw (:mod:`ecfleet.fleet.sim.battery`).
    charge : float
        Battery charge at boot, fraction 0..1.
    links : int
        Number of MAVLink links (1: the main link; 2: also the GCS link).
    offboard_floor : float
        Sim seconds without a setpoint before OFFBOARD counts as lost, at the least (default
        0: COM_OF_LOSS_T alone, as PX4). A simulator faster than real time sets a real-time
        floor here: at speed-up 10, PX4's 1 s would be 0.1 s of the host's time.

    Attributes
    ----------
    streams : list of StreamSchedule
        The stream schedule of each link, by link index.
    inbound_link : int or None
        The link of the message being handled; None outside :meth:`handle` (a mission's own
        command then applies to every link).
    cruise : float
        Horizontal speed of the autonomous modes (hold, go-to, takeoff, mission, return,
        land), m/s: PX4's MPC_XY_CRUISE, or the speed of the last DO_CHANGE_SPEED; offboard
        flies up to ``limits.max_speed`` (MPC_XY_VEL_MAX).
    autopilot : str
        The autopilot flavour (``"px4"``; see :mod:`ecfleet.fleet.sim.flavours`).
    commands, handlers : Mapping
        The flavour's command handlers by MAV_CMD and message handlers by message type
        (:func:`ecfleet.fleet.sim.protocol.dispatch` reads them).
    geofence : FenceMonitor
        The stored fence's breach state and count (:mod:`ecfleet.fleet.sim.fence_breach`).
    enforces_fence : bool
        True if the flavour acts on a breach of the stored fence (PX4's GF_ACTION).
    """

    enforces_fence: ClassVar[bool] = True

    autopilot: ClassVar[str] = "px4"
    commands: ClassVar[Mapping[int, Callable[[Any, tuple[float, ...], float], Any]]] = COMMANDS
    handlers: ClassVar[Mapping[str, Callable[[Any, Message, float], list[Outgoing]]]] = HANDLERS

    def __init__(
        self,
        system_id: int,
        start: tuple[float, float],
        home: Geodetic,
        limits: Limits,
        now: float,
        *,
        field: GaussianBumps | None = None,
        noise_std: float = 0.0,
        sensor_rate_hz: float = 5.0,
        rng: np.random.Generator | None = None,
        unix_offset: float = 0.0,
        battery: BatteryModel = DEFAULT_BATTERY,
        charge: float = 1.0,
        links: int = 1,
        offboard_floor: float = 0.0,
    ) -> None:
        if noise_std > 0 and rng is None:
            raise ParameterError("rng", "Vehicle", "a numpy Generator when noise_std > 0", rng)
        self.system_id = system_id
        self.start = (float(start[0]), float(start[1]))
        self.limits = limits
        self.field = field
        self.noise_std = noise_std
        self.sensor_interval = 1.0 / sensor_rate_hz
        self.rng = rng
        self.unix_offset = unix_offset
        self.offboard_floor = float(offboard_floor)
        self.build = VehicleMessageBuilder(system_id, home)
        self.mission = MissionServer()
        self.mission_mode = MissionMode(self.mission)
        self.geofence = FenceMonitor()
        self.params = ParamTable(
            px4_setup_params(limits) | default_params(system_id, limits) | battery_params(battery)
        )
        # Horizontal speed of the autonomous modes (PX4 MPC_XY_CRUISE, or a DO_CHANGE_SPEED), m/s.
        self.cruise = self.params["MPC_XY_CRUISE"]
        self._cruise_limits: tuple[Limits, Limits] | None = None  # (limits, capped copy)
        self.battery = SimBattery(battery, charge)
        self.boot = now
        self.t = now  # time of self.state
        self.state = KinematicState()
        self.mode = "HOLD"
        self.armed = False
        self.failsafe = False
        self.target = (0.0, 0.0, 0.0)  # hold / takeoff / land / RTL point, local NED
        self.rtl_phase = ""
        self.offboard: KinematicCommand | None = None
        # The last offset-frame setpoint and the target it resolved to (see protocol._on_setpoint).
        self.offset_setpoint: tuple[tuple[float, ...], KinematicCommand] | None = None
        self.last_setpoint = -math.inf
        self.ground_since = now
        self.flown = False
        self.next_sample = now
        self.skipped = 0.0  # seconds of physics skipped by step_to's max_span
        self.last_gcs = -math.inf  # no GCS heard yet: data-link loss needs a link first
        self.gcs_lost = False
        self.streams = [StreamSchedule(DEFAULT_INTERVALS, now) for _ in range(links)]
        self.inbound_link: int | None = None
        self._built: dict[int, Message] = {}  # stream messages built for the current state
        self._events: list[Message] = []
        self.reboot_requested = False  # PREFLIGHT_REBOOT_SHUTDOWN accepted: the simulator reboots

    # ------------------------------------------------------------------ views
    def time_boot_ms(self) -> int:
        """Milliseconds since boot of the current state (the LOCAL_POSITION_NED clock)."""
        return int(round((self.t - self.boot) * 1000.0))

    def truth(self) -> VehicleTruth:
        """The true state in the mission frame."""
        s = self.state
        return VehicleTruth(
            self.start[0] + s.north,
            self.start[1] + s.east,
            0.0 - s.down,
            s.v_north,
            s.v_east,
            0.0 - s.v_down,
            self.mode,
            self.armed,
            s.on_ground,
        )

    def landed_state(self) -> int:
        """MAV_LANDED_STATE of the current state."""
        if self.state.on_ground:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.mode == "TAKEOFF":
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.mode == "MISSION":
            return self.mission_mode.landed_state()
        if self.mode == "LAND" or (self.mode == "RTL" and self.rtl_phase == "land"):
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    # ------------------------------------------------------------------ events
    def status(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT for every destination."""
        self._events.append(self.build.statustext(severity, text))

    def run_command(self, command: int, params: tuple[float, ...]) -> int:
        """Run a MAV_CMD (7 params) as a command to this vehicle, now; its MAV_RESULT."""
        return run_command(self, command, params, self.t)

    def emit(self, msg: Message) -> None:
        """Queue an event message (MISSION_CURRENT, MISSION_ITEM_REACHED) for every destination."""
        self._events.append(msg)

    def _heartbeat(self) -> Message:
        return self.build.heartbeat(self.mode, self.armed, self.failsafe)

    def enter_mode(self, mode: str, altitude: float | None = None) -> None:
        """Switch the flight mode and set the mode's target from the current state."""
        s = self.state
        if mode in _HOLD_LIKE:
            self.target = (s.north, s.east, 0.0) if s.on_ground else stopping_point(s, self.limits)
        elif mode == "TAKEOFF":
            alt = self.params["MIS_TAKEOFF_ALT"] if altitude is None else altitude
            self.target = (s.north, s.east, -alt)
        elif mode == "LAND":
            n, e, _ = stopping_point(s, self.limits)
            self.target = (n, e, 0.0)
        elif mode == "RTL":
            n, e, _ = stopping_point(s, self.limits)
            self.target = (n, e, -max(-s.down, self.params["RTL_RETURN_ALT"]))
            self.rtl_phase = "climb"
        changed = mode != self.mode
        self.mode = mode
        self.failsafe = False
        if changed:
            self._events.append(self._heartbeat())

    def arm(self, now: float) -> None:
        """Arm at sim time ``now`` (the caller checked the preconditions)."""
        self.armed = True
        self.ground_since = max(self.t, now)
        self.flown = False
        self.status(mavlink.MAV_SEVERITY_INFO, "Armed by external command")
        self._events.append(self._heartbeat())

    def disarm(self, reason: str) -> None:
        """Disarm; a finished takeoff, landing or return mode falls back to HOLD."""
        self.armed = False
        self.status(mavlink.MAV_SEVERITY_INFO, reason)
        if self.mode in ("LAND", "RTL", "TAKEOFF"):
            self.enter_mode("HOLD")
        self._events.append(self._heartbeat())

    def has_offboard_signal(self, now: float) -> bool:
        """True if a valid setpoint arrived within COM_OF_LOSS_T (and the offboard floor)."""
        timeout = max(self.params.values["COM_OF_LOSS_T"], self.offboard_floor)
        return self.offboard is not None and now - self.last_setpoint <= timeout

    def apply_params(self) -> None:
        """Refresh the kinematic limits from the MPC_* parameters."""
        p = self.params
        self.limits = replace(
            self.limits,
            max_speed=max(0.1, p["MPC_XY_VEL_MAX"]),
            max_climb=max(0.1, p["MPC_Z_VEL_MAX_UP"]),
            max_descent=max(0.1, p["MPC_Z_VEL_MAX_DN"]),
            max_accel=max(0.1, p["MPC_ACC_HOR"]),
            takeoff_altitude=p["MIS_TAKEOFF_ALT"],
        )
        self.cruise = max(0.1, p["MPC_XY_CRUISE"])

    def _step_limits(self) -> Limits:
        """The limits of this step: the autonomous modes fly at most the cruise speed (PX4)."""
        limits = self.limits
        if self.mode == "OFFBOARD" or self.cruise >= limits.max_speed:
            return limits
        cached = self._cruise_limits
        if cached is None or cached[0] is not limits or cached[1].max_speed != self.cruise:
            cached = self._cruise_limits = (limits, replace(limits, max_speed=self.cruise))
        return cached[1]

    # ------------------------------------------------------------------ physics
    def _command(self) -> KinematicCommand:
        if not self.armed:
            return _IDLE
        n, e, d = self.target
        if self.mode == "OFFBOARD" and self.offboard is not None:
            return self.offboard
        if self.mode == "MISSION":
            return self.mission_mode.command(self)
        if self.mode == "LAND" or (self.mode == "RTL" and self.rtl_phase == "land"):
            return KinematicCommand("land", n, e)
        return KinematicCommand("position", n, e, d)

    def _after_step(self) -> None:
        s, t = self.state, self.t
        n, e, d = self.target
        if self.mode == "TAKEOFF" and abs(s.down - d) < 0.1 and abs(s.v_down) < 0.2:
            self.status(mavlink.MAV_SEVERITY_INFO, "Takeoff complete, holding")
            self.enter_mode("HOLD")
            self.target = (n, e, d)  # hold the takeoff altitude itself, not where the climb is
        elif self.mode == "RTL":
            self._rtl_progress()
        elif self.mode == "OFFBOARD" and not self.has_offboard_signal(t):
            self._offboard_lost()
        if not self.armed:
            return
        if not s.on_ground:
            self.ground_since = t
            self.flown = True
            self._check_gcs_link(t)
            return
        if t - self.ground_since < PHYSICS_DT * 1.5 and self.flown and self.mode in ("LAND", "RTL"):
            self.status(mavlink.MAV_SEVERITY_INFO, "Landing detected")
        limit = self.params.values["COM_DISARM_LAND" if self.flown else "COM_DISARM_PRFLT"]
        if limit > 0 and t - self.ground_since >= limit:
            what = "landing" if self.flown else "preflight"
            self.disarm(f"Disarmed by auto {what} disarming")

    def _rtl_progress(self) -> None:
        s = self.state
        n, e, d = self.target
        hn, he, _ = self.build.home_local
        if self.rtl_phase == "climb" and abs(s.down - d) < 0.2:
            self.rtl_phase, self.target = "return", (hn, he, d)
        elif self.rtl_phase == "return" and math.hypot(s.north - hn, s.east - he) < 0.3:
            self.rtl_phase, self.target = "land", (hn, he, 0.0)

    def gcs_heartbeat(self, now: float) -> None:
        """Record a ground-station HEARTBEAT (the data-link proof of life)."""
        if self.gcs_lost:
            self.status(mavlink.MAV_SEVERITY_INFO, "Data link regained")
        self.last_gcs = now
        self.gcs_lost = False

    def _check_gcs_link(self, t: float) -> None:
        """PX4 data-link loss: no GCS HEARTBEAT for COM_DL_LOSS_T -> NAV_DLL_ACT (0 = disabled)."""
        p = self.params.values
        if (
            p["NAV_DLL_ACT"] == 0
            or self.gcs_lost
            or not math.isfinite(self.last_gcs)
            or t - self.last_gcs <= p["COM_DL_LOSS_T"]
        ):
            return
        action = int(p["NAV_DLL_ACT"])
        self.gcs_lost = True
        if action in (5, 6):  # terminate / disarm
            self.status(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe: data link lost, disarming")
            self.disarm("Disarmed by data link loss")
            return
        mode = {2: "RTL", 3: "LAND"}.get(action, "HOLD")
        self.enter_mode(mode)
        self.failsafe = True
        self.status(mavlink.MAV_SEVERITY_CRITICAL, f"Failsafe: data link lost, {mode.lower()}")
        self._events.append(self._heartbeat())

    def _offboard_lost(self) -> None:
        action = int(self.params["COM_OBL_RC_ACT"])
        mode = {3: "RTL", 4: "LAND"}.get(action, "HOLD")
        self.enter_mode(mode)
        self.failsafe = True
        self.status(
            mavlink.MAV_SEVERITY_CRITICAL, f"Failsafe: offboard control lost, {mode.lower()}"
        )
        self._events.append(self._heartbeat())

    def _battery_step(self) -> None:
        """Drain the battery over one physics step; PX4's low-battery warnings and failsafe."""
        s, armed = self.state, self.armed
        flying = armed and not s.on_ground
        speed = math.sqrt(s.v_north**2 + s.v_east**2 + s.v_down**2) if flying else 0.0
        power = power_draw(self.battery.model, armed, s.on_ground, speed)
        alert = self.battery.step(power, PHYSICS_DT, self.params.values, armed, flying)
        if alert is not None:
            self.status(alert.severity, alert.text)
        mode = self.battery.required_mode(self.mode) if flying else None
        if mode is not None:
            self.enter_mode(mode)
            self.failsafe = True
            self._events.append(self._heartbeat())

    def _sample(self) -> Message:
        s, field = self.state, self.field
        assert field is not None  # sampled only with a field
        value = field.at(self.start[0] + s.north, self.start[1] + s.east)
        if self.noise_std > 0:
            value += self.noise_std * float(self.rng.standard_normal())  # type: ignore[union-attr]
        return self.build.named_value_float(self.time_boot_ms(), "FIELD", value)

    # ------------------------------------------------------------------ public API
    def tick(self, now: float) -> list[Message]:
        """:meth:`step_to` ``now``, then the streams of link 0 now due (a vehicle with one link)."""
        out = self.step_to(now)
        out.extend(self.due_streams(0, now))
        return out

    def step_to(self, now: float, max_span: float | None = None) -> list[Message]:
        """Step the physics up to ``now``; the readings, mission traffic and events for every link.

        With ``max_span``, at most that many seconds of physics are stepped: a vehicle further
        behind (its host was paused or too slow) skips the rest as if the world had stood still
        meanwhile (no motion, no readings, no battery drain; timers see the time pass), so one
        call costs at most ``max_span / PHYSICS_DT`` steps. The time skipped adds to
        :attr:`skipped`.
        """
        out: list[Message] = []
        self._built.clear()
        if max_span is not None and now - self.t > max_span:
            gap = now - max_span - self.t
            self.t += gap
            self.skipped += gap
            self.next_sample = max(self.next_sample, self.t)
        end = now + 1e-9
        sampling = self.field is not None
        while self.t + PHYSICS_DT <= end:
            self.state = step(self.state, self._command(), PHYSICS_DT, self._step_limits())
            self.t += PHYSICS_DT
            self._after_step()
            self.mission_mode.step(self)
            if self.enforces_fence:
                self.geofence.step(self)
            self._battery_step()
            if sampling and self.t >= self.next_sample:
                out.append(self._sample())
                self.next_sample = max(
                    self.next_sample + self.sensor_interval, self.t - self.sensor_interval
                )
        out += self.mission.tick(now)
        if self._events:
            out += self.drain_events()
        return out

    def drain_events(self) -> list[Message]:
        """Return and forget the queued event messages (STATUSTEXT, extra HEARTBEATs)."""
        events, self._events = self._events, []
        return events

    def due_streams(self, link: int, now: float) -> list[Message]:
        """The stream messages of link ``link`` due at ``now``, built from the current state.

        A message due on several links in one tick is built once (the same object).
        """
        built = self._built
        out = []
        for msg_id in self.streams[link].pop_due(now):
            msg = built.get(msg_id)
            if msg is None:
                new = self.message(msg_id)
                assert new is not None  # every streamed id has a builder
                msg = built[msg_id] = new
            out.append(msg)
        return out

    def message(self, msg_id: int) -> Message | None:
        """Build one message by id from the current state (streams and REQUEST_MESSAGE)."""
        build = _BUILDERS.get(msg_id)
        return build(self) if build is not None else None

    def time_usec(self) -> int:
        """Microseconds since boot of the current state (GPS_RAW_INT, ALTITUDE, HOME_POSITION)."""
        return int(round((self.t - self.boot) * 1e6))

    def handle(self, msg: Message, now: float, link: int = 0) -> list[Outgoing]:
        """React to one message received on link ``link``; return ``(message, REPLY | BROADCAST)`` pairs.

        ``REPLY`` goes to the sender only, ``BROADCAST`` to every destination of every link.
        """
        self._built.clear()
        self.inbound_link = link
        try:
            out = dispatch(self, msg, now)
        finally:
            self.inbound_link = None
        out.extend((m, BROADCAST) for m in self.drain_events())
        return out


# How each message :meth:`Vehicle.message` builds is made from the vehicle (one lookup per message).
_BUILDERS: dict[int, Callable[[Vehicle], Message]] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: lambda v: v._heartbeat(),
    M.MAVLINK_MSG_ID_SYS_STATUS: lambda v: v.battery.fill_sys_status(
        v.build.sys_status(
            v.battery.percent(), v.enforces_fence and bool(v.mission.fence), v.geofence.breached
        )
    ),
    M.MAVLINK_MSG_ID_SYSTEM_TIME: lambda v: v.build.system_time(
        int((v.t + v.unix_offset) * 1e6), v.time_boot_ms()
    ),
    M.MAVLINK_MSG_ID_GPS_RAW_INT: lambda v: v.build.gps_raw(v.time_usec(), v.state),
    M.MAVLINK_MSG_ID_ATTITUDE: lambda v: v.build.attitude(v.time_boot_ms(), v.state),
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: lambda v: v.build.local_position(
        v.time_boot_ms(), v.state
    ),
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: lambda v: v.build.global_position(
        v.time_boot_ms(), v.state
    ),
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: lambda v: v.build.gps_global_origin(v.time_usec()),
    M.MAVLINK_MSG_ID_HOME_POSITION: lambda v: v.build.home_position(v.time_usec()),
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: lambda v: v.build.extended_sys_state(v.landed_state()),
    M.MAVLINK_MSG_ID_MISSION_CURRENT: lambda v: v.mission_mode.current_message(v),
    M.MAVLINK_MSG_ID_BATTERY_STATUS: lambda v: v.battery.status_message(),
    M.MAVLINK_MSG_ID_ALTITUDE: lambda v: v.build.altitude(v.time_usec(), v.state),
    M.MAVLINK_MSG_ID_VFR_HUD: lambda v: v.build.vfr_hud(v.state, v.armed and not v.state.on_ground),
    ProtocolVersionMessage.id: lambda v: v.build.protocol_version(),
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: lambda v: v.build.autopilot_version(),
}
