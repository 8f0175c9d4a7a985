"""The PX4 parameters a ground station's setup pages read, for a calibrated simulated quadcopter.

Names, types and defaults follow PX4-Autopilot's parameter definitions (v1.14 / v1.15):
``src/modules/commander/commander_params.c`` (COM_*), ``src/modules/navigator/navigator_params.c``,
``mission_params.c``, ``rtl_params.c`` and ``geofence_params.c`` (NAV_*, MIS_*, RTL_*, GF_*),
``src/modules/mc_pos_control/multicopter_*_params.c`` (MPC_*),
``src/modules/mc_att_control/mc_att_control_params.c`` and ``mc_rate_control`` (MC_*),
``src/modules/sensors/sensor_params*.c`` and ``src/lib/sensor_calibration`` (SENS_*, CAL_*,
IMU_*), ``src/modules/sensors/module.yaml`` and ``rc_params.c`` (RC*),
``src/lib/systemlib/system_params.c`` (SYS_*), ``src/lib/circuit_breaker/circuit_breaker_params.c``
(CBRK_*), ``src/modules/mavlink/mavlink_params.c`` and ``module.yaml`` (MAV_*),
``src/modules/logger/params.c`` (SDLOG_*), ``src/modules/land_detector/land_detector_params*.c``
(LNDMC_*), ``src/modules/control_allocator/module.yaml`` (CA_*),
``src/modules/commander/failure_detector/failure_detector_params.c`` (FD_*),
``src/drivers/gps/params.c`` (GPS_*) and ``src/modules/ekf2/params_*.yaml`` (EKF2_*).

Where a value is not PX4's default it is what a set-up vehicle holds, and says so: the
airframe (SYS_AUTOSTART 4001, Generic Quadcopter, with its rotor geometry), the sensor
calibration ids of PX4 SITL's simulated IMU, magnetometer and barometer (non-zero, so a
ground station shows the sensors calibrated), a calibrated radio (channels mapped Mode 2,
1000..2000 us), six assigned flight modes, and PX4 SITL's supply circuit breaker. The
parameters the simulator's behaviour reads (speeds, takeoff and return altitudes, failsafes,
battery) are not here: :func:`~ecfleet.fleet.sim.messages.default_params` and
:func:`~ecfleet.fleet.sim.battery.battery_params` own them, from the simulator's limits; only
``MPC_XY_CRUISE``, the horizontal speed of the autonomous modes, is made here from them.
"""

from __future__ import annotations

from ecfleet.fleet.mavlink.codec import mavlink
from ecfleet.fleet.sim.battery import R_CELL
from ecfleet.fleet.sim.physics import Limits

__all__ = ["AIRFRAME", "px4_setup_params"]

INT = mavlink.MAV_PARAM_TYPE_INT32
REAL = mavlink.MAV_PARAM_TYPE_REAL32

_Row = tuple[str, float, int]  # name, default, MAV_PARAM_TYPE
#: SYS_AUTOSTART: PX4's "Generic Quadcopter" airframe (ROMFS/px4fmu_common/init.d/airframes/4001_quad_x).
AIRFRAME = 4001

# PX4 SITL's simulated sensors (DRV_IMU_DEVTYPE_SIM on the simulation bus, and the sim mag
# and baro): the device ids a PX4 SITL vehicle stores as calibrated.
_ACC_ID = 1310988
_GYRO_ID = 1310988
_MAG_ID = 197388
_BARO_ID = 6620172

_SYSTEM: tuple[_Row, ...] = (
    ("SYS_AUTOSTART", AIRFRAME, INT),
    ("SYS_AUTOCONFIG", 0, INT),
    ("SYS_HITL", 0, INT),
    ("SYS_MC_EST_GROUP", 2, INT),  # EKF2
    ("SYS_HAS_MAG", 1, INT),
    ("SYS_HAS_BARO", 1, INT),
    ("SYS_HAS_NUM_DIST", 0, INT),
    ("SYS_CAL_ACCEL", 0, INT),
    ("SYS_CAL_BARO", 0, INT),
    ("SYS_CAL_GYRO", 0, INT),
    ("SYS_BL_UPDATE", 0, INT),
    ("SYS_FAILURE_EN", 0, INT),
    ("SYS_STCK_EN", 1, INT),
    ("SYS_VEHICLE_RESP", -0.4, REAL),
    ("MAV_TYPE", mavlink.MAV_TYPE_QUADROTOR, INT),
    ("MAV_COMP_ID", 1, INT),
    ("MAV_PROTO_VER", 0, INT),
    ("MAV_FWDEXTSP", 1, INT),
    ("MAV_HB_FORW_EN", 1, INT),
    ("MAV_RADIO_TOUT", 5, INT),
    ("MAV_USEHILGPS", 0, INT),
    ("MAV_0_CONFIG", 101, INT),  # TELEM 1
    ("MAV_0_MODE", 0, INT),  # Normal
    ("MAV_0_RATE", 1200, INT),  # B/s
    ("MAV_0_FORWARD", 1, INT),
    ("MAV_1_CONFIG", 0, INT),
    ("CBRK_SUPPLY_CHK", 894281, INT),  # disabled, as PX4 SITL sets it (no power module)
    ("CBRK_USB_CHK", 0, INT),
    ("CBRK_IO_SAFETY", 0, INT),
    ("CBRK_AIRSPD_CHK", 0, INT),
    ("CBRK_FLIGHTTERM", 121212, INT),
    ("CBRK_VTOLARMING", 0, INT),
    ("CBRK_VELPOSERR", 0, INT),
    ("SDLOG_MODE", 0, INT),  # log from arming to disarming
    ("SDLOG_PROFILE", 1, INT),
    ("SDLOG_MISSION", 0, INT),
    ("SDLOG_BACKEND", 3, INT),
    ("SDLOG_DIRS_MAX", 0, INT),
    ("SDLOG_UTC_OFFSET", 0, INT),  # min
)


def _calibration() -> tuple[_Row, ...]:
    """CAL_* of one calibrated accelerometer, gyroscope, magnetometer and barometer."""
    out: list[_Row] = [
        ("CAL_ACC0_ID", _ACC_ID, INT),
        ("CAL_ACC0_PRIO", 50, INT),
        ("CAL_ACC0_ROT", -1, INT),  # internal: the board rotation applies
    ]
    out += [(f"CAL_ACC0_{a}OFF", 0.0, REAL) for a in "XYZ"]  # m/s^2
    out += [(f"CAL_ACC0_{a}SCALE", 1.0, REAL) for a in "XYZ"]
    out += [
        ("CAL_GYRO0_ID", _GYRO_ID, INT),
        ("CAL_GYRO0_PRIO", 50, INT),
        ("CAL_GYRO0_ROT", -1, INT),
    ]
    out += [(f"CAL_GYRO0_{a}OFF", 0.0, REAL) for a in "XYZ"]  # rad/s
    out += [("CAL_MAG0_ID", _MAG_ID, INT), ("CAL_MAG0_PRIO", 50, INT), ("CAL_MAG0_ROT", -1, INT)]
    out += [(f"CAL_MAG0_{a}OFF", 0.0, REAL) for a in "XYZ"]  # gauss
    out += [(f"CAL_MAG0_{a}SCALE", 1.0, REAL) for a in "XYZ"]
    out += [(f"CAL_MAG0_{a}ODIAG", 0.0, REAL) for a in "XYZ"]
    out += [(f"CAL_MAG0_{a}COMP", 0.0, REAL) for a in "XYZ"]
    out += [
        ("CAL_MAG_COMP_TYP", 0, INT),
        ("CAL_MAG_ROT_AUTO", 1, INT),
        ("CAL_MAG_SIDES", 63, INT),
        ("CAL_BARO0_ID", _BARO_ID, INT),
        ("CAL_BARO0_PRIO", 50, INT),
        ("CAL_BARO0_OFF", 0.0, REAL),  # Pa
        ("SENS_BOARD_ROT", 0, INT),  # no rotation
        ("SENS_BOARD_X_OFF", 0.0, REAL),  # deg
        ("SENS_BOARD_Y_OFF", 0.0, REAL),
        ("SENS_BOARD_Z_OFF", 0.0, REAL),
        ("SENS_DPRES_OFF", 0.0, REAL),  # Pa
        ("SENS_IMU_MODE", 1, INT),
        ("SENS_MAG_MODE", 1, INT),
        ("SENS_EXT_I2C_PRB", 1, INT),
        ("IMU_GYRO_RATEMAX", 400, INT),  # Hz
        ("IMU_INTEG_RATE", 200, INT),  # Hz
        ("IMU_GYRO_CUTOFF", 40.0, REAL),  # Hz
        ("IMU_DGYRO_CUTOFF", 30.0, REAL),  # Hz
        ("IMU_ACCEL_CUTOFF", 30.0, REAL),  # Hz
    ]
    return tuple(out)


def _radio() -> tuple[_Row, ...]:
    """A calibrated 8-channel radio: RCn_* (us), Mode 2 stick mapping, six flight modes."""
    out: list[_Row] = [("RC_CHAN_CNT", 8, INT)]
    for ch in range(1, 9):
        trim = 1000.0 if ch == 3 else 1500.0  # throttle trims at its low end
        out += [
            (f"RC{ch}_MIN", 1000.0, REAL),
            (f"RC{ch}_TRIM", trim, REAL),
            (f"RC{ch}_MAX", 2000.0, REAL),
            (f"RC{ch}_REV", 1.0, REAL),
            (f"RC{ch}_DZ", 10.0, REAL),
        ]
    out += [
        ("RC_MAP_ROLL", 1, INT),
        ("RC_MAP_PITCH", 2, INT),
        ("RC_MAP_THROTTLE", 3, INT),
        ("RC_MAP_YAW", 4, INT),
        ("RC_MAP_FLTMODE", 5, INT),
        ("RC_MAP_RETURN_SW", 0, INT),
        ("RC_MAP_KILL_SW", 0, INT),
        ("RC_MAP_ARM_SW", 0, INT),
        ("RC_MAP_OFFB_SW", 0, INT),
        ("RC_MAP_TRANS_SW", 0, INT),
        ("RC_MAP_FLAPS", 0, INT),
        ("RC_MAP_AUX1", 0, INT),
        ("RC_MAP_AUX2", 0, INT),
        ("RC_MAP_AUX3", 0, INT),
        ("RC_MAP_PARAM1", 0, INT),
        ("RC_MAP_PARAM2", 0, INT),
        ("RC_MAP_PARAM3", 0, INT),
        ("RC_FAILS_THR", 0, INT),  # us
        ("RC_FLT_CUTOFF", 10.0, REAL),  # Hz
        ("RC_FLT_SMP_RATE", 50.0, REAL),  # Hz
        ("COM_RC_IN_MODE", 3, INT),  # RC or joystick, the first one seen
        ("COM_RC_LOSS_T", 0.5, REAL),  # s
        ("COM_RC_ARM_HYST", 1000, INT),  # ms
        ("COM_RC_OVERRIDE", 1, INT),
        ("COM_RC_STICK_OV", 30.0, REAL),  # %
        ("COM_RCL_EXCEPT", 0, INT),
        ("COM_ARM_SWISBTN", 0, INT),
        ("NAV_RCL_ACT", 2, INT),  # RC loss: return
    ]
    # Position, Altitude, Hold, Mission, Return, Offboard (PX4 default: -1, unassigned).
    modes = (2, 1, 4, 3, 5, 7)
    out += [(f"COM_FLTMODE{i}", mode, INT) for i, mode in enumerate(modes, start=1)]
    return tuple(out)


_SAFETY: tuple[_Row, ...] = (
    ("COM_ARM_WO_GPS", 1, INT),
    ("COM_ARM_MAG_STR", 1, INT),
    ("COM_ARM_MAG_ANG", 60, INT),  # deg
    ("COM_ARM_IMU_ACC", 0.7, REAL),  # m/s^2
    ("COM_ARM_IMU_GYR", 0.25, REAL),  # rad/s
    ("COM_ARM_CHK_ESCS", 0, INT),
    ("COM_ARM_SDCARD", 1, INT),
    ("COM_ARM_HFLT_CHK", 1, INT),
    ("COM_ARM_AUTH_REQ", 0, INT),
    ("COM_ARMABLE", 1, INT),
    ("COM_PREARM_MODE", 0, INT),
    ("COM_DISARM_MAN", 1, INT),
    ("COM_KILL_DISARM", 5.0, REAL),  # s
    ("COM_LKDOWN_TKO", 3.0, REAL),  # s
    ("COM_SPOOLUP_TIME", 1.0, REAL),  # s
    ("COM_TAKEOFF_ACT", 0, INT),
    ("COM_HOME_EN", 1, INT),
    ("COM_HOME_H_T", 5.0, REAL),  # m
    ("COM_HOME_V_T", 10.0, REAL),  # m
    ("COM_HLDL_LOSS_T", 120, INT),  # s
    ("COM_HLDL_REG_T", 0, INT),  # s
    ("COM_POSCTL_NAVL", 0, INT),
    ("COM_POS_FS_DELAY", 1, INT),  # s
    ("COM_VEL_FS_EVH", 1.0, REAL),  # m/s
    ("COM_OBS_AVOID", 0, INT),
    ("COM_QC_ACT", 0, INT),
    ("COM_ACT_FAIL_ACT", 0, INT),
    ("COM_IMB_PROP_ACT", 0, INT),
    ("COM_BAT_ACT_T", 5.0, REAL),  # s
    ("COM_FAIL_ACT_T", 5.0, REAL),  # s
    ("COM_MOT_TEST_EN", 1, INT),
    ("COM_CPU_MAX", 95.0, REAL),  # %
    ("COM_RAM_MAX", 95.0, REAL),  # %
    ("COM_PARACHUTE", 0, INT),
    ("COM_POWER_COUNT", 1, INT),
    ("COM_WIND_MAX", -1.0, REAL),  # m/s, disabled
    ("COM_WIND_WARN", -1.0, REAL),  # m/s, disabled
    ("COM_MODE_ARM_CHK", 0, INT),
    ("COM_FLT_PROFILE", 0, INT),
    ("NAV_FW_ALT_RAD", 10.0, REAL),  # m
    ("NAV_LOITER_RAD", 80.0, REAL),  # m
    ("NAV_TRAFF_AVOID", 1, INT),
    ("NAV_TRAFF_A_HOR", 500.0, REAL),  # m
    ("NAV_TRAFF_A_VER", 500.0, REAL),  # m
    ("NAV_MIN_LTR_ALT", -1.0, REAL),  # m
    ("MIS_DIST_1WP", 900.0, REAL),  # m
    ("MIS_YAW_TMT", -1.0, REAL),  # s
    ("MIS_YAW_ERR", 12.0, REAL),  # deg
    ("MIS_MNT_YAW_CTL", 0, INT),
    ("MIS_TKO_LAND_REQ", 0, INT),
    ("MIS_LND_ABRT_ALT", 30, INT),  # m
    ("RTL_DESCEND_ALT", 10.0, REAL),  # m (PX4: 30, at most the return altitude)
    ("RTL_LAND_DELAY", 0.0, REAL),  # s
    ("RTL_MIN_DIST", 10.0, REAL),  # m
    ("RTL_TYPE", 0, INT),
    ("RTL_CONE_ANG", 45, INT),  # deg
    ("RTL_PLD_MD", 0, INT),
    ("RTL_LOITER_RAD", 80.0, REAL),  # m
    ("RTL_TIME_FACTOR", 1.1, REAL),
    ("RTL_TIME_MARGIN", 100, INT),  # s
    ("GF_ACTION", 2, INT),  # hold
    ("GF_ALTMODE", 0, INT),
    ("GF_COUNT", -1, INT),
    ("GF_MAX_HOR_DIST", 0.0, REAL),  # m, 0: no cylinder
    ("GF_MAX_VER_DIST", 0.0, REAL),  # m, 0: no ceiling
    ("GF_SOURCE", 0, INT),
    ("GF_PREDICT", 1, INT),
    ("FD_FAIL_P", 60, INT),  # deg
    ("FD_FAIL_R", 60, INT),  # deg
    ("FD_FAIL_P_TTRI", 0.3, REAL),  # s
    ("FD_FAIL_R_TTRI", 0.3, REAL),  # s
    ("FD_ESCS_EN", 1, INT),
    ("FD_EXT_ATS_EN", 0, INT),
    ("FD_IMB_PROP_THR", 30, INT),
    ("LNDMC_ALT_MAX", -1.0, REAL),  # m
    ("LNDMC_XY_VEL_MAX", 1.5, REAL),  # m/s
    ("LNDMC_Z_VEL_MAX", 0.25, REAL),  # m/s
    ("LNDMC_ROT_MAX", 20.0, REAL),  # deg/s
)

_POWER: tuple[_Row, ...] = (
    ("BAT1_SOURCE", 0, INT),  # power module
    ("BAT1_V_DIV", -1.0, REAL),  # the board's default divider
    ("BAT1_A_PER_V", -1.0, REAL),  # A/V, the board's default
    ("BAT1_V_CHANNEL", -1, INT),
    ("BAT1_I_CHANNEL", -1, INT),
    ("BAT1_R_INTERNAL", R_CELL, REAL),  # ohm per cell: the simulator's voltage sag
    ("BAT_AVRG_CURRENT", 15.0, REAL),  # A
)

_CONTROL: tuple[_Row, ...] = (
    ("MPC_ACC_HOR_MAX", 5.0, REAL),  # m/s^2
    ("MPC_ACC_UP_MAX", 4.0, REAL),  # m/s^2
    ("MPC_ACC_DOWN_MAX", 3.0, REAL),  # m/s^2
    ("MPC_JERK_AUTO", 4.0, REAL),  # m/s^3
    ("MPC_JERK_MAX", 8.0, REAL),  # m/s^3
    ("MPC_LAND_SPEED", 0.7, REAL),  # m/s
    ("MPC_LAND_ALT1", 10.0, REAL),  # m
    ("MPC_LAND_ALT2", 5.0, REAL),  # m
    ("MPC_LAND_RC_HELP", 0, INT),
    ("MPC_TKO_SPEED", 1.5, REAL),  # m/s
    ("MPC_TKO_RAMP_T", 3.0, REAL),  # s
    ("MPC_THR_HOVER", 0.5, REAL),
    ("MPC_THR_MIN", 0.12, REAL),
    ("MPC_THR_MAX", 1.0, REAL),
    ("MPC_USE_HTE", 1, INT),
    ("MPC_MAN_TILT_MAX", 35.0, REAL),  # deg
    ("MPC_TILTMAX_AIR", 45.0, REAL),  # deg
    ("MPC_TILTMAX_LND", 12.0, REAL),  # deg
    ("MPC_VEL_MANUAL", 10.0, REAL),  # m/s
    ("MPC_POS_MODE", 4, INT),  # acceleration based
    ("MPC_YAW_MODE", 0, INT),
    ("MPC_ALT_MODE", 0, INT),
    ("MPC_HOLD_DZ", 0.1, REAL),
    ("MPC_XY_ERR_MAX", 2.0, REAL),  # m/s
    ("MPC_XY_TRAJ_P", 0.5, REAL),
    ("MPC_XY_P", 0.95, REAL),
    ("MPC_Z_P", 1.0, REAL),
    ("MPC_XY_VEL_P_ACC", 1.8, REAL),
    ("MPC_XY_VEL_I_ACC", 0.4, REAL),
    ("MPC_XY_VEL_D_ACC", 0.2, REAL),
    ("MPC_Z_VEL_P_ACC", 4.0, REAL),
    ("MPC_Z_VEL_I_ACC", 2.0, REAL),
    ("MPC_Z_VEL_D_ACC", 0.0, REAL),
    ("MC_ROLL_P", 6.5, REAL),
    ("MC_PITCH_P", 6.5, REAL),
    ("MC_YAW_P", 2.8, REAL),
    ("MC_ROLLRATE_P", 0.15, REAL),
    ("MC_ROLLRATE_I", 0.2, REAL),
    ("MC_ROLLRATE_D", 0.003, REAL),
    ("MC_PITCHRATE_P", 0.15, REAL),
    ("MC_PITCHRATE_I", 0.2, REAL),
    ("MC_PITCHRATE_D", 0.003, REAL),
    ("MC_YAWRATE_P", 0.2, REAL),
    ("MC_YAWRATE_I", 0.1, REAL),
    ("MC_YAWRATE_D", 0.0, REAL),
    ("MC_ROLLRATE_MAX", 220.0, REAL),  # deg/s
    ("MC_PITCHRATE_MAX", 220.0, REAL),  # deg/s
    ("MC_YAWRATE_MAX", 200.0, REAL),  # deg/s
    ("MC_AIRMODE", 0, INT),
    ("MC_BAT_SCALE_EN", 0, INT),
    ("CA_AIRFRAME", 0, INT),  # multirotor
    ("CA_ROTOR_COUNT", 4, INT),
    # 4001_quad_x's rotors: position (m, body frame) and moment ratio (+ counter-clockwise).
    ("CA_ROTOR0_PX", 0.15, REAL),
    ("CA_ROTOR0_PY", 0.25, REAL),
    ("CA_ROTOR0_KM", 0.05, REAL),
    ("CA_ROTOR1_PX", -0.15, REAL),
    ("CA_ROTOR1_PY", -0.25, REAL),
    ("CA_ROTOR1_KM", 0.05, REAL),
    ("CA_ROTOR2_PX", 0.15, REAL),
    ("CA_ROTOR2_PY", -0.25, REAL),
    ("CA_ROTOR2_KM", -0.05, REAL),
    ("CA_ROTOR3_PX", -0.15, REAL),
    ("CA_ROTOR3_PY", 0.25, REAL),
    ("CA_ROTOR3_KM", -0.05, REAL),
    ("GPS_1_CONFIG", 201, INT),  # GPS 1 port
    ("GPS_1_PROTOCOL", 1, INT),  # u-blox
    ("GPS_1_GNSS", 0, INT),
    ("GPS_UBX_DYNMODEL", 7, INT),  # airborne < 2 g
    ("GPS_YAW_OFFSET", 0.0, REAL),  # deg
    ("EKF2_EN", 1, INT),
    ("EKF2_GPS_CTRL", 7, INT),
    ("EKF2_BARO_CTRL", 1, INT),
    ("EKF2_HGT_REF", 1, INT),  # GNSS
    ("EKF2_MAG_TYPE", 0, INT),
    ("EKF2_MAG_DECL", 0.0, REAL),  # deg
    ("EKF2_REQ_EPH", 3.0, REAL),  # m
    ("EKF2_REQ_EPV", 5.0, REAL),  # m
    ("EKF2_REQ_SACC", 0.5, REAL),  # m/s
    ("EKF2_REQ_NSATS", 6, INT),
    ("EKF2_REQ_GPS_H", 10.0, REAL),  # s
)


def px4_setup_params(limits: Limits) -> dict[str, tuple[float, int]]:
    """The setup parameters of one simulated quadcopter, in index order.

    Parameters
    ----------
    limits : Limits
        The vehicle's kinematic limits: ``MPC_XY_CRUISE`` (m/s) is ``max_speed``, so that
        the autonomous modes fly as fast as before unless it is set lower (PX4 ships 5 m/s
        and caps it by ``MPC_XY_VEL_MAX``).

    Returns
    -------
    dict
        ``name -> (value, MAV_PARAM_TYPE)``; INT32 and REAL32 only.
    """
    table = (
        _SYSTEM
        + _calibration()
        + _radio()
        + _SAFETY
        + _POWER
        + (("MPC_XY_CRUISE", limits.max_speed, REAL),)
        + _CONTROL
    )
    return {name: (value, kind) for name, value, kind in table}
