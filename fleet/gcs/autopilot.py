"""The autopilots the ground station flies, chosen per vehicle from its HEARTBEAT: PX4 and ArduCopter.

Flying a vehicle takes the same verbs on both (arm, take off, position control, hold, land,
return); what differs is which mode each verb is, how a mode is commanded and recognised,
what has to happen first, and which telemetry must be asked for:

========================  ==================================  ==================================
                          PX4                                 ArduCopter
========================  ==================================  ==================================
HEARTBEAT.autopilot       MAV_AUTOPILOT_PX4 (12)              MAV_AUTOPILOT_ARDUPILOTMEGA (3)
custom_mode               main << 16 | sub << 24              the mode number (``mode.h``)
DO_SET_MODE               param2 main, param3 sub             param2 the mode number
before arming             nothing                             GUIDED (NAV_TAKEOFF needs it)
take-off                  NAV_TAKEOFF, param7 m AMSL;         NAV_TAKEOFF, param7 m above home;
                          heartbeat TAKEOFF, then HOLD        the heartbeat stays GUIDED
position control          OFFBOARD, after > 1 s of            GUIDED, no setpoints needed first
                          setpoints (the proof of life)       (a position target is held)
hold                      HOLD (AUTO.LOITER)                  LOITER
land / return             LAND / RTL                          LAND / RTL
streams                   on by default (the link turns       off by default (SRn_* = 0): the
                          off what it does not read)          link asks for what it reads
========================  ==================================  ==================================

Sources: PX4's ``px4_custom_mode.h`` and ``Commander.cpp`` (see
:mod:`ecfleet.fleet.mavlink.px4`); ArduPilot's ``ArduCopter/mode.h``,
``ArduCopter/GCS_MAVLink_Copter.cpp`` (``handle_MAV_CMD_NAV_TAKEOFF``: param7 is metres
above home), ``ArduCopter/mode_guided.cpp`` and ``libraries/GCS_MAVLink/GCS_Common.cpp``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ecfleet.fleet.gcs.rates import LANDED_STATE_INTERVAL_US, stream_requests
from ecfleet.fleet.mavlink import ardupilot, px4
from ecfleet.fleet.mavlink.codec import mavlink

__all__ = [
    "ARDUPILOT",
    "ArduPilot",
    "AUTOPILOTS",
    "PX4",
    "Autopilot",
    "autopilot_of",
    "is_homing",
    "is_position_control",
]

M = mavlink
# The modes in which the ground station's setpoints steer the vehicle, of either autopilot.
_POSITION_CONTROL = frozenset(("OFFBOARD", "GUIDED"))
# The modes of a vehicle coming home or down by itself, of either autopilot.
_HOMING = frozenset(("RTL", "LAND", "SMART_RTL", "AUTO_RTL"))
HOME_POSITION_INTERVAL_US = 2e6  # 0.5 Hz, as PX4 streams it


def is_position_control(mode: str) -> bool:
    """True for the mode the setpoint stream steers (PX4 OFFBOARD, ArduCopter GUIDED)."""
    return mode in _POSITION_CONTROL


def is_homing(mode: str) -> bool:
    """True for a mode that brings the vehicle home or down by itself (RTL, LAND, ...)."""
    return mode in _HOMING


@dataclass(frozen=True)
class Autopilot:
    """One autopilot flavour as the ground station sees it (PX4's encodings; see :class:`ArduPilot`).

    Attributes
    ----------
    name : str
        ``"px4"`` or ``"ardupilot"`` (the names of ``ecfleet sim --autopilot``).
    mav_autopilot : int
        HEARTBEAT.autopilot (MAV_AUTOPILOT).
    offboard, hold, land, rtl : str
        The mode names of position control, holding, landing and returning.
    takeoff_modes : tuple of str
        The modes a heartbeat shows once a take-off is accepted.
    arm_mode : str or None
        The mode to be in before arming (None: any).
    prestream : bool
        Setpoints must stream before the position-control mode is accepted (PX4).
    mode_commands : bool
        Land and return by NAV_LAND / NAV_RETURN_TO_LAUNCH (PX4); else by DO_SET_MODE.
    streams_by_default : bool
        The vehicle streams its telemetry from boot (PX4); else only once asked.
    """

    name: str = "px4"
    mav_autopilot: int = M.MAV_AUTOPILOT_PX4
    offboard: str = "OFFBOARD"
    hold: str = "HOLD"
    land: str = "LAND"
    rtl: str = "RTL"
    takeoff_modes: tuple[str, ...] = ("TAKEOFF", "HOLD")
    arm_mode: str | None = None
    prestream: bool = True
    mode_commands: bool = True
    streams_by_default: bool = True

    def mode_name(self, custom_mode: int) -> str:
        """The mode name in a HEARTBEAT.custom_mode (PX4: main and sub mode packed)."""
        return px4.mode_name(custom_mode)

    @staticmethod
    def base_mode(armed: bool) -> float:
        """DO_SET_MODE param1: MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, and SAFETY_ARMED when armed."""
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        return float(base | M.MAV_MODE_FLAG_SAFETY_ARMED if armed else base)

    def set_mode_params(self, mode: str, armed: bool) -> list[float]:
        """DO_SET_MODE params 1-3 for ``mode``: base mode, main mode, sub mode.

        Raises
        ------
        KeyError
            For a name that is not a mode of this autopilot.
        """
        main, sub = px4.MODES[mode]
        return [self.base_mode(armed), float(main), float(sub)]

    def takeoff_params(self, home_amsl: float, altitude: float) -> list[float]:
        """NAV_TAKEOFF's seven params for ``altitude`` m above a home at ``home_amsl`` m.

        PX4 takes param7 as an AMSL altitude; the other params NaN (unused).
        """
        return [math.nan] * 6 + [home_amsl + float(altitude)]

    def stream_requests(self, position_rate_hz: float) -> list[tuple[int, float]]:
        """``(message id, interval us)`` for SET_MESSAGE_INTERVAL (:mod:`ecfleet.fleet.gcs.rates`).

        PX4 streams everything by default: the link turns off what it does not read.
        """
        return stream_requests(position_rate_hz)

    def interval_params(self, msg_id: int, interval: float) -> list[float]:
        """SET_MESSAGE_INTERVAL's params: the message id and the interval (the rest unused)."""
        return [float(msg_id), interval]


@dataclass(frozen=True)
class ArduPilot(Autopilot):
    """ArduCopter: flat mode numbers, GUIDED, take-off above home, streams asked for."""

    name: str = "ardupilot"
    mav_autopilot: int = M.MAV_AUTOPILOT_ARDUPILOTMEGA
    offboard: str = "GUIDED"
    hold: str = "LOITER"
    takeoff_modes: tuple[str, ...] = ("GUIDED",)
    arm_mode: str | None = "GUIDED"
    prestream: bool = False
    mode_commands: bool = False  # LAND and RTL by DO_SET_MODE, as MAVProxy's "mode land"
    streams_by_default: bool = False  # SRn_* default 0

    def mode_name(self, custom_mode: int) -> str:
        """The mode name in a HEARTBEAT.custom_mode (ArduCopter: the mode number)."""
        return ardupilot.mode_name(custom_mode)

    def set_mode_params(self, mode: str, armed: bool) -> list[float]:
        """DO_SET_MODE params 1-3 for ``mode``: base mode, the mode number, 0."""
        return [self.base_mode(armed), float(ardupilot.custom_mode_for(mode)), 0.0]

    def takeoff_params(self, home_amsl: float, altitude: float) -> list[float]:
        """NAV_TAKEOFF: param7 metres above home, param3 0 (the mode must navigate), the rest 0."""
        return [0.0] * 6 + [float(altitude)]

    def stream_requests(self, position_rate_hz: float) -> list[tuple[int, float]]:
        """ArduCopter streams nothing but HEARTBEAT until asked: ask for what the link reads.

        The position, the landed state, the battery (SYS_STATUS, BATTERY_STATUS) and home.
        """
        return [
            (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1e6 / position_rate_hz),
            (M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, LANDED_STATE_INTERVAL_US),
            (M.MAVLINK_MSG_ID_SYS_STATUS, 1e6),
            (M.MAVLINK_MSG_ID_BATTERY_STATUS, 1e6),
            (M.MAVLINK_MSG_ID_HOME_POSITION, HOME_POSITION_INTERVAL_US),
        ]

    def interval_params(self, msg_id: int, interval: float) -> list[float]:
        """SET_MESSAGE_INTERVAL's params with param3 0: ArduPilot refuses any other (DENIED)."""
        return [float(msg_id), interval, 0.0, 0.0, 0.0, 0.0, 0.0]


PX4 = Autopilot()
ARDUPILOT = ArduPilot()
AUTOPILOTS: dict[str, Autopilot] = {a.name: a for a in (PX4, ARDUPILOT)}


def autopilot_of(mav_autopilot: int) -> Autopilot:
    """The flavour of a HEARTBEAT.autopilot: ArduPilot for ARDUPILOTMEGA, else PX4 (as before)."""
    return ARDUPILOT if mav_autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA else PX4
