"""Sans-I/O ArduCopter-like vehicle: the PX4-like vehicle's shell with ArduCopter's flight logic.

The kinematics, battery pack, sensor, streams machinery and link handling are the
simulator's (:class:`~ecfleet.fleet.sim.vehicle.Vehicle`); what ArduCopter does differently
is here and in the modules it names:

* HEARTBEAT (``GCS_MAVLINK::send_heartbeat``, ``GCS_MAVLINK_Copter::base_mode`` and
  ``vehicle_system_status`` in ``ArduCopter/GCS_MAVLink_Copter.cpp``): MAV_TYPE_QUADROTOR,
  MAV_AUTOPILOT_ARDUPILOTMEGA, the mode number in custom_mode
  (:mod:`ecfleet.fleet.mavlink.ardupilot`), base_mode 0x51 + GUIDED_ENABLED while the
  position controller flies + SAFETY_ARMED; system_status CRITICAL in a failsafe, STANDBY
  on the ground, ACTIVE in the air.
* Modes and arming: :mod:`ecfleet.fleet.sim.ardupilot_modes`; commands and targets:
  :mod:`ecfleet.fleet.sim.ardupilot_protocol`; parameters:
  :mod:`ecfleet.fleet.sim.ardupilot_params`; failsafes:
  :mod:`ecfleet.fleet.sim.ardupilot_failsafe`; streams and its own messages:
  :mod:`ecfleet.fleet.sim.ardupilot_messages`; mission item 0:
  :mod:`ecfleet.fleet.sim.ardupilot_mission`.
* Boot: STABILIZE (INITIAL_MODE 0); no position estimate for :data:`POSITION_DELAY` s (no
  LOCAL_POSITION_NED, GLOBAL_POSITION_INT or home until then, as ArduPilot sends none
  without one); only HEARTBEAT is streamed until a ground station asks (Copter's SRn_*
  stream rates default to 0).
* GUIDED holds the last position target for ever (no offboard-loss failsafe); a velocity
  target stops after GUID_TIMEOUT (``ModeGuided::velaccel_control_run``, ``mode_guided.cpp``).
* LAND and RTL disarm at touchdown (``ModeLand::gps_run``, ``ModeRTL::land_run``); RTL climbs
  to RTL_ALT (cm) above home (or keeps a higher altitude), returns, loiters RTL_LOIT_TIME
  (ms) and lands (``ArduCopter/mode_rtl.cpp``).
* Auto-disarm: armed on the ground, not taking off, for DISARM_DELAY s (``Copter::
  auto_disarm_check``, ``ArduCopter/motors.cpp``).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any, ClassVar

import numpy as np

from ecfleet.coverage.fields import GaussianBumps
from ecfleet.fleet.mavlink import ardupilot
from ecfleet.fleet.mavlink.codec import Message, mavlink
from ecfleet.fleet.mavlink.frames import Geodetic
from ecfleet.fleet.sim.ardupilot_failsafe import (
    GCS_ACTIONS,
    PILOT_MODES,
    BatteryFailsafe,
    gcs_failsafe_due,
)
from ecfleet.fleet.sim.ardupilot_messages import BANNER, BUILDERS, NEEDS_POSITION, boot_streams
from ecfleet.fleet.sim.ardupilot_mission import ArduMissionMode, ArduMissionServer
from ecfleet.fleet.sim.ardupilot_modes import (
    RULES,
    arming_refusal,
    mode_change_refusal,
    takeoff_allowed,
)
from ecfleet.fleet.sim.ardupilot_params import ArduParamTable, copter_params
from ecfleet.fleet.sim.ardupilot_protocol import ARDUPILOT_COMMANDS, ARDUPILOT_HANDLERS
from ecfleet.fleet.sim.battery import (
    DEFAULT_BATTERY,
    BatteryModel,
    open_circuit_voltage,
    power_draw,
)
from ecfleet.fleet.sim.physics import KinematicCommand, Limits, stopping_point
from ecfleet.fleet.sim.vehicle import PHYSICS_DT, Vehicle

__all__ = ["POSITION_DELAY", "ArduCopterVehicle"]

M = mavlink
POSITION_DELAY = 2.0  # sim s from boot to the first position estimate ("EKF3 IMU0 is using GPS")
# The pack's own PX4 warning levels are not ArduPilot's: they stay off (see ArduBattery below).
_NO_PX4_LEVELS = {"BAT_LOW_THR": -1.0, "BAT_CRIT_THR": -1.0, "BAT_EMERGEN_THR": -1.0}
_NO_PX4_LEVELS["COM_LOW_BAT_ACT"] = 0.0
_BASE_MODE = (
    M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    | M.MAV_MODE_FLAG_STABILIZE_ENABLED
    | M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
)


class ArduCopterVehicle(Vehicle):
    """One ArduCopter-like quadrotor; the parameters and use are those of :class:`Vehicle`.

    Attributes
    ----------
    mode : str
        ArduCopter mode name (a key of :data:`ecfleet.fleet.mavlink.ardupilot.MODES`).
    position_ok : bool
        The position estimate exists (from :data:`POSITION_DELAY` s after boot).
    takeoff_alt : float or None
        Height above home of the user takeoff in progress, m.
    guided : KinematicCommand or None
        GUIDED's target (None: hold :attr:`target`).
    failsafes : set of str
        The failsafes in force (``"gcs"``, ``"battery"``).
    """

    autopilot: ClassVar[str] = "ardupilot"
    enforces_fence: ClassVar[bool] = False  # the fence list is stored, not enforced
    commands: ClassVar[Any] = ARDUPILOT_COMMANDS
    handlers: ClassVar[Any] = ARDUPILOT_HANDLERS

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
        super().__init__(
            system_id,
            start,
            home,
            limits,
            now,
            field=field,
            noise_std=noise_std,
            sensor_rate_hz=sensor_rate_hz,
            rng=rng,
            unix_offset=unix_offset,
            battery=battery,
            charge=charge,
            links=links,
            offboard_floor=offboard_floor,
        )
        self.mission = ArduMissionServer(self.build)
        self.mission_mode = ArduMissionMode(self.mission)
        self.params = ArduParamTable(copter_params(system_id, limits, battery))
        self.apply_params()
        self.mode = ardupilot.mode_name(int(self.params["INITIAL_MODE"]))
        self.streams = [boot_streams(now) for _ in range(links)]
        self.position_ok = False
        self.takeoff_alt: float | None = None
        self.auto_armed = False  # a takeoff was commanded since arming (ArduCopter's auto_armed)
        self.guided: KinematicCommand | None = None
        self.guided_velocity = False
        self.guided_time = now
        self.rtl_until = math.inf
        self.failsafes: set[str] = set()
        self.batt_failsafe = BatteryFailsafe()

    # ------------------------------------------------------------------ views
    def _heartbeat(self) -> Message:
        s = self.state
        base = _BASE_MODE
        flying = self.armed and not s.on_ground
        if flying and self.mode not in ("STABILIZE", "ACRO", "ALT_HOLD", "SPORT"):
            base |= M.MAV_MODE_FLAG_GUIDED_ENABLED  # pos_control->is_active_NE()
        if self.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        if self.failsafes:
            status = M.MAV_STATE_CRITICAL
        elif s.on_ground:
            status = M.MAV_STATE_STANDBY
        else:
            status = M.MAV_STATE_ACTIVE
        return M.MAVLink_heartbeat_message(
            M.MAV_TYPE_QUADROTOR,
            M.MAV_AUTOPILOT_ARDUPILOTMEGA,
            base,
            ardupilot.custom_mode_for(self.mode),
            status,
            3,
        )

    def landed_state(self) -> int:
        """``GCS_MAVLINK_Copter::landed_state``: ON_GROUND, LANDING, TAKEOFF or IN_AIR."""
        if self.state.on_ground:
            return M.MAV_LANDED_STATE_ON_GROUND
        if self.mode == "LAND" or (self.mode == "RTL" and self.rtl_phase == "land"):
            return M.MAV_LANDED_STATE_LANDING
        if self.takeoff_alt is not None:
            return M.MAV_LANDED_STATE_TAKEOFF
        return M.MAV_LANDED_STATE_IN_AIR

    def banner(self) -> tuple[str, ...]:
        """The STATUSTEXTs of ``send_banner`` (firmware, frame)."""
        return BANNER

    def message(self, msg_id: int) -> Message | None:
        """Build one message by id; None for one that needs a position before the estimate exists."""
        if not self.position_ok and msg_id in NEEDS_POSITION:
            return None
        build = BUILDERS.get(msg_id)
        if build is not None:
            return build(self)
        return super().message(msg_id)

    def due_streams(self, link: int, now: float) -> list[Message]:
        """As :meth:`Vehicle.due_streams`, leaving out what has no position estimate yet."""
        built = self._built
        out = []
        for msg_id in self.streams[link].pop_due(now):
            msg = built.get(msg_id)
            if msg is None:
                msg = self.message(msg_id)
                if msg is None:
                    continue
                built[msg_id] = msg
            out.append(msg)
        return out

    def has_offboard_signal(self, now: float) -> bool:
        """GUIDED needs no setpoint stream: true while in GUIDED."""
        return self.mode == "GUIDED"

    def set_stream_rate(self, msg_ids: tuple[int, ...], rate_hz: float, now: float) -> None:
        """REQUEST_DATA_STREAM on the link it came in on: ``rate_hz`` > 0 sets, 0 stops."""
        links = self.streams if self.inbound_link is None else [self.streams[self.inbound_link]]
        micros = 1e6 / rate_hz if rate_hz > 0 else -1.0
        for streams in links:
            for msg_id in msg_ids:
                streams.set_interval(msg_id, micros, now)

    # ------------------------------------------------------------------ modes
    def set_mode(self, name: str) -> bool:
        """``Copter::set_mode`` from a ground station: True if the vehicle is (now) in ``name``."""
        if name == self.mode:
            return True
        why = mode_change_refusal(name, self.armed, self.position_ok)
        if why is not None:
            self.status(M.MAV_SEVERITY_WARNING, f"Mode change to {name} failed: {why}")
            return False
        self.enter_mode(name)
        return True

    def enter_mode(self, mode: str, altitude: float | None = None) -> None:
        """Switch to ``mode`` and set its target from the current state (each mode's ``init``)."""
        s = self.state
        here = (s.north, s.east, 0.0) if s.on_ground else stopping_point(s, self.limits)
        self.target = here
        self.takeoff_alt = None
        self.guided = None
        if mode == "LAND":
            self.target = (here[0], here[1], 0.0)
        elif mode == "RTL":
            home_down = self.build.home_local[2]
            rtl_alt = max(home_down - s.down, self.params["RTL_ALT"] / 100.0)
            self.target = (here[0], here[1], home_down - rtl_alt)
            self.rtl_phase = "climb"
        changed = mode != self.mode
        self.mode = mode
        if changed:
            self._events.append(self._heartbeat())

    def failsafe_action(self, mode: str) -> None:
        """Run a failsafe's action: ``"DISARM"``, or the mode (LAND if it is refused)."""
        if mode == "DISARM":
            self.disarm("Disarming motors")
        elif not self.set_mode(mode):
            self.set_mode("LAND")

    # ------------------------------------------------------------------ arming and takeoff
    def try_arm(self, now: float, checks: bool = True) -> bool:
        """Arm if the checks pass (a forced arm keeps the mandatory position check)."""
        if checks:
            refusal = arming_refusal(self.mode, self.position_ok, int(self.params["AUTO_OPTIONS"]))
        elif (
            RULES.get(self.mode) is not None
            and RULES[self.mode].requires_gps
            and not self.position_ok
        ):
            refusal = "PreArm: Need Position Estimate"
        else:
            refusal = None
        if refusal is not None:
            self.status(M.MAV_SEVERITY_CRITICAL, refusal)
            return False
        self.armed = True
        self.auto_armed = False
        self.ground_since = max(self.t, now)
        self.flown = False
        s = self.state
        self.build.home_local = (s.north, s.east, s.down)  # home is reset to where it arms
        self.target = (s.north, s.east, 0.0) if s.on_ground else self.target
        self.status(M.MAV_SEVERITY_INFO, "Arming motors")
        self._events.append(self._heartbeat())
        return True

    def try_disarm(self, checks: bool = True) -> bool:
        """Disarm; with the checks only on the ground (``AP_Arming_Copter::disarm``)."""
        if checks and not self.state.on_ground:
            return False
        self.disarm("Disarming motors")
        return True

    def disarm(self, reason: str) -> None:
        """Disarm (the mode stays, as on ArduCopter)."""
        self.armed = False
        self.auto_armed = False
        self.takeoff_alt = None
        self.status(M.MAV_SEVERITY_INFO, reason)
        self._events.append(self._heartbeat())

    def user_takeoff(self, altitude: float, must_navigate: bool) -> bool:
        """``Mode::do_user_takeoff``: climb to ``altitude`` m above home; False if refused."""
        s = self.state
        above_home = self.build.home_local[2] - s.down
        if not self.armed or not s.on_ground or not takeoff_allowed(self.mode, must_navigate):
            return False
        if altitude <= above_home:
            return False
        self.guided = None
        self.takeoff_alt = altitude
        self.auto_armed = True
        self.target = (s.north, s.east, self.build.home_local[2] - altitude)
        return True

    # ------------------------------------------------------------------ GUIDED
    def set_guided(self, command: KinematicCommand, velocity: bool, now: float) -> None:
        """A GUIDED target: held until the next (a velocity one stops after GUID_TIMEOUT)."""
        self.takeoff_alt = None
        self.guided = command
        self.guided_velocity = velocity
        self.guided_time = now

    def guided_stop(self, now: float) -> None:
        """``ModeGuided::init(true)``: stop and hold (an unusable target)."""
        s = self.state
        n, e, d = (s.north, s.east, 0.0) if s.on_ground else stopping_point(s, self.limits)
        self.set_guided(KinematicCommand("position", n, e, d), False, now)

    def change_speed(self, kind: int, speed: float) -> None:
        """DO_CHANGE_SPEED in GUIDED: 0/1 horizontal, 2 climb, 3 descent, m/s."""
        field = {0: "max_speed", 1: "max_speed", 2: "max_climb", 3: "max_descent"}[kind]
        self.limits = replace(self.limits, **{field: speed})

    def apply_params(self) -> None:
        """Refresh the kinematic limits from WPNAV_SPEED, WPNAV_SPEED_UP / _DN, WPNAV_ACCEL (cm)."""
        p = self.params
        self.limits = replace(
            self.limits,
            max_speed=max(0.1, p["WPNAV_SPEED"] / 100.0),
            max_climb=max(0.1, p["WPNAV_SPEED_UP"] / 100.0),
            max_descent=max(0.1, p["WPNAV_SPEED_DN"] / 100.0),
            max_accel=max(0.1, p["WPNAV_ACCEL"] / 100.0),
        )
        # No PX4 cruise cap: WPNAV_SPEED is the speed of every autonomous mode.
        self.cruise = math.inf

    # ------------------------------------------------------------------ physics
    def _command(self) -> KinematicCommand:
        s = self.state
        if not self.armed:
            return KinematicCommand("idle")
        n, e, d = self.target
        if self.mode == "LAND" or (self.mode == "RTL" and self.rtl_phase == "land"):
            return KinematicCommand("land", n, e)
        if s.on_ground and not self.auto_armed:
            return KinematicCommand("position", s.north, s.east, 0.0)  # spooled, not taking off
        if self.mode == "GUIDED" and self.guided is not None:
            timeout = max(self.params["GUID_TIMEOUT"], 0.1)
            if self.guided_velocity and self.t - self.guided_time > timeout:
                self.guided_stop(self.t)
            assert self.guided is not None
            return self.guided
        return KinematicCommand("position", n, e, d)

    def _after_step(self) -> None:
        s, t = self.state, self.t
        if not self.position_ok and t - self.boot >= POSITION_DELAY:
            self.position_ok = True
            self.status(M.MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS")
        if self.takeoff_alt is not None and abs(s.down - self.target[2]) < 0.1:
            self.takeoff_alt = None  # takeoff complete: GUIDED / LOITER hold there
        if self.mode == "RTL":
            self._rtl_progress()
        if not self.armed:
            return
        if not s.on_ground:
            self.ground_since = t
            self.flown = True
        elif self.flown and (
            self.mode == "LAND" or (self.mode == "RTL" and self.rtl_phase == "land")
        ):
            self.disarm("Disarming motors")  # LAND and RTL disarm at touchdown
            return
        elif self.takeoff_alt is not None:
            self.ground_since = t
        delay = self.params["DISARM_DELAY"]
        if s.on_ground and delay > 0 and t - self.ground_since >= delay:
            self.disarm("Disarming motors")
            return
        self._check_gcs_link(t)

    def _rtl_progress(self) -> None:
        s = self.state
        n, e, d = self.target
        hn, he, home_down = self.build.home_local
        if self.rtl_phase == "climb" and abs(s.down - d) < 0.2:
            self.rtl_phase, self.target = "return", (hn, he, d)
        elif self.rtl_phase == "return" and math.hypot(s.north - hn, s.east - he) < 0.3:
            self.rtl_phase = "loiter"
            self.rtl_until = self.t + self.params["RTL_LOIT_TIME"] / 1000.0
        elif self.rtl_phase == "loiter" and self.t >= self.rtl_until:
            final = self.params["RTL_ALT_FINAL"] / 100.0
            if final > 0:
                self.rtl_phase, self.target = "final", (hn, he, home_down - final)
            else:
                self.rtl_phase, self.target = "land", (hn, he, 0.0)

    # ------------------------------------------------------------------ failsafes
    def gcs_heartbeat(self, now: float) -> None:
        """A HEARTBEAT from SYSID_MYGCS: the GCS failsafe clears."""
        self.last_gcs = now
        if "gcs" in self.failsafes:
            self.failsafes.discard("gcs")
            self.status(M.MAV_SEVERITY_WARNING, "GCS Failsafe Cleared")
            self._events.append(self._heartbeat())

    def _check_gcs_link(self, t: float) -> None:
        """``Copter::failsafe_gcs_check`` / ``failsafe_gcs_on_event``."""
        p = self.params.values
        if not gcs_failsafe_due(t, self.last_gcs, p, self.armed, "gcs" in self.failsafes):
            return
        self.failsafes.add("gcs")
        if self.state.on_ground:
            self.status(M.MAV_SEVERITY_WARNING, "GCS Failsafe")
            self.disarm("Disarming motors")
        elif self.mode in PILOT_MODES and int(p["FS_OPTIONS"]) & 16:
            self.status(M.MAV_SEVERITY_WARNING, "GCS Failsafe - Continuing Pilot Control")
            self._events.append(self._heartbeat())
        else:
            self.status(M.MAV_SEVERITY_WARNING, "GCS Failsafe")
            self.failsafe_action(GCS_ACTIONS.get(int(p["FS_GCS_ENABLE"]), "RTL"))
            self._events.append(self._heartbeat())

    def _battery_step(self) -> None:
        """Drain the pack; ArduPilot's voltage failsafe (BATT_LOW_VOLT, BATT_CRT_VOLT)."""
        s, armed = self.state, self.armed
        flying = armed and not s.on_ground
        speed = math.sqrt(s.v_north**2 + s.v_east**2 + s.v_down**2) if flying else 0.0
        power = power_draw(self.battery.model, armed, s.on_ground, speed)
        self.battery.step(power, PHYSICS_DT, _NO_PX4_LEVELS, armed, flying)
        p = self.params.values
        pack = self.battery.state
        resting = open_circuit_voltage(self.battery.model, pack.remaining)
        voltage = resting if int(p["BATT_FS_VOLTSRC"]) == 1 else pack.voltage
        level = self.batt_failsafe.update(self.t, voltage, p)
        self.battery.level = self.batt_failsafe.level  # BATTERY_STATUS charge_state
        if level is None:
            return
        severity = (
            M.MAV_SEVERITY_CRITICAL
            if level == M.MAV_BATTERY_CHARGE_STATE_CRITICAL
            else M.MAV_SEVERITY_WARNING
        )
        self.status(severity, BatteryFailsafe.text(level, voltage, pack.consumed_mah))
        action = BatteryFailsafe.action(level, p)
        if action is None or not armed:
            return
        self.failsafes.add("battery")
        if s.on_ground:
            self.disarm("Disarming motors")
        else:
            self.failsafe_action(action)
        self._events.append(self._heartbeat())
