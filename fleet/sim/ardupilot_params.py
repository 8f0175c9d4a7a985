"""ArduCopter's parameters in the simulated vehicle: names, storage types, defaults, float encoding.

A representative set, with ArduCopter 4.5's names, storage types (``AP_Int8`` ->
MAV_PARAM_TYPE_INT8, ``AP_Int16`` -> INT16, ``AP_Int32`` -> INT32, ``AP_Float`` -> REAL32)
and defaults, from ``ArduCopter/Parameters.cpp``, ``ArduCopter/config.h``,
``libraries/AC_WPNav/AC_WPNav.cpp``, ``libraries/AP_BattMonitor/AP_BattMonitor_Params.cpp``
and ``libraries/AC_Fence/AC_Fence.cpp``. Where the simulator has a value of its own it
takes that one, as the PX4 flavour does: the speeds and accelerations from the simulator's
limits, the battery thresholds and actions for the simulated pack (ArduPilot's
BATT_LOW_VOLT of 10.5 V is a 3S pack's; BATT_FS_LOW_ACT / BATT_FS_CRT_ACT default to 0,
the simulator returns and lands, as a configured vehicle does).

PARAM_VALUE carries the value cast to float with the parameter's own MAV_PARAM_TYPE
(``GCS_MAVLINK::queued_param_send`` in ``libraries/GCS_MAVLink/GCS_Param.cpp``:
``vp->cast_to_float(type)``), not PX4's bytewise integers; a PARAM_SET is stored with the
parameter's own type whatever type it says (``handle_param_set``: ``user_set_value``), and
one for an unknown name gets no answer.

The battery failsafe is BATT_FS_LOW_ACT / BATT_FS_CRT_ACT (1 Land, 2 RTL, ...): ArduCopter
3.5's FS_BATT_ENABLE was replaced by them in 3.6 and is not a 4.x parameter.
"""

from __future__ import annotations

import math

from ecfleet.fleet.mavlink.codec import mavlink
from ecfleet.fleet.sim.battery import BatteryModel
from ecfleet.fleet.sim.messages import ParamTable, _param_id
from ecfleet.fleet.sim.physics import Limits

__all__ = ["ArduParamTable", "copter_params", "low_volt", "critical_volt"]

_I8 = mavlink.MAV_PARAM_TYPE_INT8
_I16 = mavlink.MAV_PARAM_TYPE_INT16
_I32 = mavlink.MAV_PARAM_TYPE_INT32
_F = mavlink.MAV_PARAM_TYPE_REAL32
_RANGES = {_I8: (-128, 127), _I16: (-32768, 32767), _I32: (-(2**31), 2**31 - 1)}

# The simulated pack's resting voltage per cell at 15 % and 7 % charge (battery.py's linear model).
_LOW_CELL_V = 3.6675
_CRITICAL_CELL_V = 3.6315


def low_volt(model: BatteryModel) -> float:
    """BATT_LOW_VOLT of the simulated pack, V (its resting voltage at 15 % charge)."""
    return round(model.cells * _LOW_CELL_V, 2)


def critical_volt(model: BatteryModel) -> float:
    """BATT_CRT_VOLT of the simulated pack, V (its resting voltage at 7 % charge)."""
    return round(model.cells * _CRITICAL_CELL_V, 2)


def copter_params(
    system_id: int, limits: Limits, battery: BatteryModel
) -> dict[str, tuple[float, int]]:
    """The ArduCopter parameters of one simulated vehicle, in index order.

    Parameters
    ----------
    system_id : int
        SYSID_THISMAV.
    limits : Limits
        The simulator's kinematic limits (WPNAV_SPEED, WPNAV_SPEED_UP / _DN, WPNAV_ACCEL).
    battery : BatteryModel
        The simulated pack (BATT_CAPACITY, BATT_LOW_VOLT, BATT_CRT_VOLT).

    Returns
    -------
    dict
        ``name -> (value, MAV_PARAM_TYPE)``; speeds in cm/s, altitudes in cm, as ArduPilot.
    """
    return {
        "SYSID_THISMAV": (system_id, _I16),
        "SYSID_MYGCS": (255, _I16),
        "FRAME_CLASS": (1, _I8),  # 1 Quad (ArduPilot's default is 0, undefined)
        "FRAME_TYPE": (1, _I8),  # 1 X
        "ARMING_CHECK": (1, _I32),  # 1: all checks
        "DISARM_DELAY": (10, _I8),  # s, AUTO_DISARMING_DELAY
        "INITIAL_MODE": (0, _I8),  # STABILIZE
        "AUTO_OPTIONS": (0, _I32),
        "GUID_OPTIONS": (0, _I32),
        "GUID_TIMEOUT": (3.0, _F),  # s, velocity targets only
        "PILOT_TKOFF_ALT": (0.0, _F),  # cm
        "WPNAV_SPEED": (round(100.0 * limits.max_speed), _F),  # cm/s (ArduPilot: 1000)
        "WPNAV_SPEED_UP": (round(100.0 * limits.max_climb), _F),  # cm/s (250)
        "WPNAV_SPEED_DN": (round(100.0 * limits.max_descent), _F),  # cm/s (150)
        "WPNAV_ACCEL": (round(100.0 * limits.max_accel), _F),  # cm/s^2 (250)
        "WPNAV_RADIUS": (200.0, _F),  # cm
        "WP_YAW_BEHAVIOR": (2, _I8),  # 2: face the next waypoint except RTL
        "RTL_ALT": (1500, _I32),  # cm
        "RTL_ALT_FINAL": (0, _I32),  # cm, 0 lands
        "RTL_SPEED": (0, _I16),  # cm/s, 0: WPNAV_SPEED
        "RTL_LOIT_TIME": (5000, _I32),  # ms
        "RTL_CLIMB_MIN": (0, _I16),  # cm
        "LAND_SPEED": (50, _I16),  # cm/s
        "LAND_SPEED_HIGH": (0, _I16),  # cm/s, 0: WPNAV_SPEED_DN
        "LAND_ALT_LOW": (1000, _I16),  # cm
        "FS_GCS_ENABLE": (0, _I8),  # 0 off, 1 RTL, 3 SmartRTL or RTL, 4 SmartRTL or Land, 5 Land
        "FS_GCS_TIMEOUT": (5.0, _F),  # s
        "FS_OPTIONS": (16, _I32),
        "FS_THR_ENABLE": (1, _I8),
        "BATT_MONITOR": (4, _I8),  # 4: analog voltage and current
        "BATT_CAPACITY": (round(battery.capacity_mah), _I32),  # mAh (ArduPilot: 3300)
        "BATT_LOW_VOLT": (low_volt(battery), _F),  # V (ArduPilot: 10.5, a 3S pack)
        "BATT_CRT_VOLT": (critical_volt(battery), _F),  # V (ArduPilot: 0, off)
        "BATT_LOW_MAH": (0.0, _F),
        "BATT_CRT_MAH": (0.0, _F),
        "BATT_LOW_TIMER": (10, _I8),  # s below the threshold before it counts
        "BATT_FS_VOLTSRC": (1, _I8),  # 1: sag-compensated voltage (ArduPilot: 0, raw)
        "BATT_FS_LOW_ACT": (2, _I8),  # 2 RTL (ArduPilot: 0, warn)
        "BATT_FS_CRT_ACT": (1, _I8),  # 1 Land (ArduPilot: 0, warn)
        "FENCE_ENABLE": (0, _I8),
        "FENCE_TYPE": (7, _I8),  # ALT_MAX | CIRCLE | POLYGON
        "FENCE_ACTION": (1, _I8),  # RTL or Land
        "FENCE_ALT_MAX": (100.0, _F),  # m
        "FENCE_RADIUS": (300.0, _F),  # m
        "FENCE_MARGIN": (2.0, _F),  # m
    }


class ArduParamTable(ParamTable):
    """The parameter table with ArduPilot's encoding: values as floats with their own type."""

    @staticmethod
    def encode(value: float, param_type: int) -> float:
        """The float PARAM_VALUE carries: the value itself, cast (``AP_Param::cast_to_float``)."""
        return float(value)

    @staticmethod
    def decode(value: float, param_type: int) -> float:
        """The value of a PARAM_SET float: the float itself."""
        return float(value)

    def set(self, raw_id: str | bytes, value: float, param_type: int) -> str | None:
        """Store a PARAM_SET with the parameter's own type (``AP_Param::set_float``).

        An integer parameter takes the value rounded and clamped to its type's range; the
        ``param_type`` the sender gives is not used. Returns the name, or None for an
        unknown name or a non-finite value (no reply, as ArduPilot).
        """
        name = _param_id(raw_id)
        if name not in self._values or not math.isfinite(value):
            return None
        bounds = _RANGES.get(self._types[name])
        if bounds is None:
            self._values[name] = float(value)
        else:
            self._values[name] = float(min(max(round(value), bounds[0]), bounds[1]))
        return name
