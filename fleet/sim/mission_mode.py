"""PX4's mission mode (AUTO.MISSION) in the simulated vehicle: the stored mission flown item by item.

Like PX4 on a multicopter: a vehicle started on the ground climbs vertically first
(to the first item's altitude, at least MIS_TAKEOFF_ALT) unless the first item is a
NAV_TAKEOFF; NAV_WAYPOINT is reached inside its acceptance radius (param2, else
NAV_ACC_RAD) and NAV_MC_ALT_RAD, then held for param1 seconds; DO_CHANGE_SPEED sets
the horizontal speed; other DO_ / CONDITION_ items are skipped; NAV_LAND lands (the
vehicle then disarms on its own); NAV_RETURN_TO_LAUNCH hands over to RTL; after the
last item the vehicle holds (AUTO.LOITER). Positions go through the vehicle's own
geodetic conversion (its message builder's frame); relative altitudes are above the
current home.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from ecfleet.fleet.mavlink.codec import Message, mavlink
from ecfleet.fleet.mavlink.frames import Geodetic
from ecfleet.fleet.sim.mission import NAV_FLOWN, RELATIVE_FRAMES, MissionItem, MissionServer
from ecfleet.fleet.sim.physics import KinematicCommand, stopping_point

if TYPE_CHECKING:
    from ecfleet.fleet.sim.protocol import Outgoing
    from ecfleet.fleet.sim.vehicle import Vehicle

__all__ = ["MissionMode", "cmd_mission_start", "cmd_set_mission_current"]

M = mavlink
_SKIPPED_BELOW = M.MAV_CMD_NAV_LAST  # commands above this id are DO_ / CONDITION_ items
_CLIMB_PHASES = ("climb", "takeoff")


class MissionMode:
    """The mission executor of one vehicle, reading the items of a :class:`MissionServer`.

    The vehicle calls :meth:`command` for the setpoint of each physics step while in
    MISSION mode, and :meth:`step` after every physics step (in every mode: it
    also announces MISSION_CURRENT changes and restores the speed on leaving).

    Parameters
    ----------
    server : MissionServer
        The stored mission and current item.
    """

    def __init__(self, server: MissionServer) -> None:
        self.server = server
        self._revision = server.revision
        self._entered: tuple[int, int] | None = None  # (revision, seq) the targets are for
        self._phase = ""  # climb, takeoff, goto, hold, loiter, land
        self._target = (0.0, 0.0, 0.0)  # local NED, m
        self._yaw = math.nan
        self._hold_until = math.inf
        self._reached = False
        self._speed_set = False
        self._started = False
        self.completed = False
        self._announced: tuple[int, int, bool, bool, bool] | None = None

    # ------------------------------------------------------------------ views
    def state(self, v: Vehicle) -> int:
        """MISSION_STATE of the stored mission."""
        if self.server.count == 0:
            return M.MISSION_STATE_NO_MISSION
        if self.completed:
            return M.MISSION_STATE_COMPLETE
        if not self._started:
            return M.MISSION_STATE_NOT_STARTED
        return M.MISSION_STATE_ACTIVE if v.mode == "MISSION" else M.MISSION_STATE_PAUSED

    def current_message(self, v: Vehicle) -> Message:
        """MISSION_CURRENT: current item, item count, mission state, in mission mode (1) or not (2)."""
        s = self.server
        in_mode = 1 if v.mode == "MISSION" else 2
        return M.MAVLink_mission_current_message(s.current, s.count, self.state(v), in_mode)

    def landed_state(self) -> int:
        """MAV_LANDED_STATE while airborne in mission mode (taking off, landing or flying)."""
        if self._phase in _CLIMB_PHASES:
            return M.MAV_LANDED_STATE_TAKEOFF
        if self._phase == "land":
            return M.MAV_LANDED_STATE_LANDING
        return M.MAV_LANDED_STATE_IN_AIR

    def command(self, v: Vehicle) -> KinematicCommand:
        """Setpoint of the next physics step (the vehicle is armed and in MISSION mode)."""
        n, e, d = self._target
        if self._entered is None:
            s = v.state
            n, e, d = s.north, s.east, s.down
        kind = "land" if self._phase == "land" else "position"
        return KinematicCommand(kind, n, e, d, yaw=self._yaw)

    # ------------------------------------------------------------------ transitions
    def has_mission(self) -> bool:
        """True if the stored mission has an item the mission mode flies."""
        return any(item.command in NAV_FLOWN for item in self.server.items)

    def start(self, v: Vehicle) -> int:
        """Enter MISSION mode (MISSION_START or DO_SET_MODE); MAV_RESULT, DENIED without a mission."""
        if not self.has_mission():
            v.status(M.MAV_SEVERITY_CRITICAL, "Mission start denied! No valid mission")
            return M.MAV_RESULT_DENIED
        if self.completed:
            self.server.current = 0
            self.completed = False
        self._started = True
        v.enter_mode("MISSION")
        self._enter(v)
        return M.MAV_RESULT_ACCEPTED

    def set_current(self, v: Vehicle, seq: int | None, reset: bool) -> int:
        """DO_SET_MISSION_CURRENT: jump to ``seq`` (None keeps it); MAV_RESULT, FAILED out of range."""
        if seq is not None and not self.server.set_current(seq):
            return M.MAV_RESULT_FAILED
        if seq is not None or reset:
            self.completed = False
        v.emit(self.current_message(v))
        return M.MAV_RESULT_ACCEPTED

    def step(self, v: Vehicle) -> None:
        """Advance the mission after a physics step and announce MISSION_CURRENT changes.

        Runs after every physics step of every vehicle, so the idle path is a few
        comparisons: MISSION_CURRENT is built only when one of its inputs changed.
        """
        s = self.server
        in_mission = v.mode == "MISSION"
        if s.revision != self._revision:  # a new upload or a clear
            self._revision = s.revision
            self._started = self.completed = False
            self._entered = None
        if self._speed_set and (not in_mission or self.completed):
            self._speed_set = False  # PX4 drops a mission's cruise speed when the mission ends
            v.apply_params()
        if not in_mission:
            self._entered = None
        elif s.count == 0:
            v.status(M.MAV_SEVERITY_INFO, "Mission cleared, holding")
            v.enter_mode("HOLD")
        elif v.armed and not self.completed:
            if (s.revision, s.current) != self._entered:
                self._started = True
                self._enter(v)
            else:
                self._progress(v)
        # The inputs of current_message (state() reads count, completed, started and the mode).
        key = (s.current, s.count, self.completed, self._started, v.mode == "MISSION")
        if key != self._announced:
            self._announced = key
            v.emit(self.current_message(v))

    def _enter(self, v: Vehicle) -> None:
        """Make the current item (after skipping DO_ items) the active one and aim at it."""
        s = self.server
        seq = s.current
        while seq < s.count and s.items[seq].command > _SKIPPED_BELOW:
            self._apply(v, s.items[seq])
            seq += 1
        if seq >= s.count:
            self._finish(v)
            return
        s.current = seq
        self._entered = (s.revision, seq)
        self._reached = False
        self._yaw = math.nan
        self._hold_until = math.inf
        item = s.items[seq]
        climb_first = item.command not in (M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND)
        if v.state.on_ground and climb_first and item.command != M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            st = v.state
            _, _, d = self._position(v, item)
            self._phase = "climb"
            self._target = (st.north, st.east, min(d, -v.params["MIS_TAKEOFF_ALT"]))
            return
        self._aim(v, item)

    def _apply(self, v: Vehicle, item: MissionItem) -> None:
        """Run DO_CHANGE_SPEED as the vehicle's command (as PX4's navigator does); skip other DO_ items."""
        if item.command != M.MAV_CMD_DO_CHANGE_SPEED:
            return
        params = (item.param1, item.param2, item.param3, item.param4, item.x, item.y, item.z)
        if v.run_command(item.command, tuple(float(p) for p in params)) == M.MAV_RESULT_ACCEPTED:
            self._speed_set = True

    def _position(self, v: Vehicle, item: MissionItem) -> tuple[float, float, float]:
        """Local NED target of a positional item; latitude and longitude 0 mean "here"."""
        alt = item.z + (v.build.home_altitude() if item.frame in RELATIVE_FRAMES else 0.0)
        if item.x == 0 and item.y == 0:
            st = v.state
            return st.north, st.east, v.build.home.altitude - alt
        return v.build.to_local(Geodetic(item.latitude, item.longitude, alt))

    def _aim(self, v: Vehicle, item: MissionItem) -> None:
        st = v.state
        cmd = item.command
        if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            # PX4 sends no MISSION_ITEM_REACHED for it (MAVSDK counts on that): the mission is over.
            self.completed = True
            v.enter_mode("RTL")
            return
        if cmd == M.MAV_CMD_NAV_DELAY:
            self._phase = "hold"
            self._target = stopping_point(st, v.limits)
            self._hold_until = v.t + max(0.0, item.param1 if math.isfinite(item.param1) else 0.0)
            return
        n, e, d = self._position(v, item)
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            self._phase, self._target = "takeoff", (st.north, st.east, min(d, -1.0))
            return
        if cmd == M.MAV_CMD_NAV_LAND:
            if item.x == 0 and item.y == 0:
                n, e, _ = stopping_point(st, v.limits)
            self._phase, self._target = "land", (n, e, 0.0)
            return
        self._phase, self._target = "goto", (n, e, d)
        if math.isfinite(item.param4) and cmd == M.MAV_CMD_NAV_WAYPOINT:
            self._yaw = math.radians(item.param4)

    def _progress(self, v: Vehicle) -> None:
        st, phase = v.state, self._phase
        n, e, d = self._target
        alt_ok = abs(st.down - d) < v.params["NAV_MC_ALT_RAD"]
        item = self.server.items[self.server.current]
        if phase == "climb" and alt_ok:
            self._aim(v, item)
        elif phase == "takeoff" and alt_ok:
            self._advance(v)
        elif (
            phase == "goto" and alt_ok and math.hypot(st.north - n, st.east - e) < _radius(v, item)
        ):
            self._reach(v)
            if item.command == M.MAV_CMD_NAV_LOITER_UNLIM:
                self._phase = "loiter"
                return
            hold = item.param1 if math.isfinite(item.param1) else 0.0
            self._phase, self._hold_until = "hold", v.t + max(0.0, hold)
        elif phase == "hold" and v.t >= self._hold_until - 1e-9:
            self._advance(v)
        elif phase == "land" and st.on_ground:
            self._reach(v)
            self.completed = True

    def _reach(self, v: Vehicle) -> None:
        if not self._reached:
            self._reached = True
            v.emit(M.MAVLink_mission_item_reached_message(self.server.current))

    def _advance(self, v: Vehicle) -> None:
        self._reach(v)
        s = self.server
        if s.current + 1 >= s.count:
            self._finish(v)
            return
        s.current += 1
        self._enter(v)

    def _finish(self, v: Vehicle) -> None:
        """The last item is done: hold where the vehicle is (PX4 switches to AUTO.LOITER)."""
        self.completed = True
        self._entered = None
        v.status(M.MAV_SEVERITY_INFO, "Mission finished, loitering")
        v.enter_mode("HOLD")


def _radius(v: Vehicle, item: MissionItem) -> float:
    """Acceptance radius of a positional item: NAV_WAYPOINT's param2 if positive, else NAV_ACC_RAD."""
    r = item.param2
    if item.command == M.MAV_CMD_NAV_WAYPOINT and math.isfinite(r) and r > 0:
        return r
    return v.params["NAV_ACC_RAD"]


# --------------------------------------------------------------------------- commands
def cmd_mission_start(v: Vehicle, p: tuple[float, ...], now: float) -> tuple[int, list[Outgoing]]:
    """MAV_CMD_MISSION_START like PX4's commander: switch to MISSION and arm.

    DENIED without a valid mission or when param1 (the first item; -1 keeps the current
    one) is not in ``[-1, count)``.
    """
    first, mode = p[0], v.mission_mode
    if mode.has_mission() and not (math.isfinite(first) and -1 <= first < v.mission.count):
        return M.MAV_RESULT_DENIED, []
    if mode.has_mission() and first >= 0:
        v.mission.set_current(round(first))
        mode.completed = False
    result = mode.start(v)
    if result == M.MAV_RESULT_ACCEPTED and not v.armed:
        if not v.state.on_ground:
            return M.MAV_RESULT_TEMPORARILY_REJECTED, []
        v.arm(now)
    return result, []


def cmd_set_mission_current(
    v: Vehicle, p: tuple[float, ...], now: float
) -> tuple[int, list[Outgoing]]:
    """MAV_CMD_DO_SET_MISSION_CURRENT: param1 the item (-1 keeps it), param2 = 1 resets."""
    seq = round(p[0]) if math.isfinite(p[0]) and p[0] >= 0 else None
    reset = math.isfinite(p[1]) and round(p[1]) == 1
    return v.mission_mode.set_current(v, seq, reset), []
