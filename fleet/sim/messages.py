"""Pure builders of the PX4-like vehicle's outgoing MAVLink messages and its parameter table."""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from types import MappingProxyType

from ecfleet.fleet.mavlink import px4
from ecfleet.fleet.mavlink.codec import Message, mavlink
from ecfleet.fleet.mavlink.frames import Geodetic, MissionFrame
from ecfleet.fleet.sim.physics import KinematicState, Limits

__all__ = [
    "ParamTable",
    "ProtocolVersionMessage",
    "VehicleMessageBuilder",
    "default_params",
    "ftp_nak",
]


_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)
# The geofence is always present; enabled while a fence is stored, healthy unless breached.
# PX4's SYS_STATUS stream leaves its bits clear, which MAVProxy reports as "fence breach".
_GEOFENCE = mavlink.MAV_SYS_STATUS_GEOFENCE
_PRESENT = _HEALTHY = _SENSORS | _GEOFENCE
_CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
)
_FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 0xFF  # "1.15.0 release", PX4 layout
_AUTO_MODES = {"READY", "TAKEOFF", "HOLD", "MISSION", "RTL", "LAND"}

# Accuracies GPS_RAW_INT claims: PX4 SITL's simulated receiver (eph 0.9 m, epv 1.78 m, speed
# 0.4 m/s, course 0.1 rad); the reported fix is the true position, well inside them.
_GPS_H_ACC_MM = 900
_GPS_V_ACC_MM = 1780
_GPS_VEL_ACC_MM_S = 400
_GPS_HDG_ACC_DEGE5 = round(math.degrees(0.1) * 1e5)
_HOVER_THROTTLE = 50  # % (PX4 MPC_THR_HOVER 0.5), VFR_HUD throttle while flying
_NO_RANGE_FINDER = -1.0  # ALTITUDE.bottom_clearance: negative = no measurement

# MAVFTP (FILE_TRANSFER_PROTOCOL payload): header layout, NAK opcode and error codes.
_FTP_HEADER = struct.Struct(
    "<HBBBBBBI"
)  # seq, session, opcode, size, req_opcode, burst, pad, offset
_FTP_NAK = 129
_FTP_ERR_FAIL = 1
_FTP_ERR_FILE_NOT_FOUND = 10
_FTP_READ_OPS = {3, 4, 14, 15}  # ListDirectory, OpenFileRO, CalcFileCRC32, BurstReadFile


def ftp_nak(request: Message) -> Message:
    """The NAK a vehicle without a file system answers a MAVFTP request with.

    Reads (list, open, CRC, burst read) fail with FileNotFound, everything else with Fail,
    so clients such as MAVProxy's parameter download fall back at once instead of timing out.
    """
    payload = bytes(request.payload)
    seq, session, opcode = _FTP_HEADER.unpack_from(payload.ljust(_FTP_HEADER.size, b"\0"))[:3]
    error = _FTP_ERR_FILE_NOT_FOUND if opcode in _FTP_READ_OPS else _FTP_ERR_FAIL
    header = _FTP_HEADER.pack((seq + 1) & 0xFFFF, session, _FTP_NAK, 1, opcode, 0, 0, 0)
    data = (header + bytes([error])).ljust(251, b"\0")
    return mavlink.MAVLink_file_transfer_protocol_message(
        0, request.get_srcSystem(), request.get_srcComponent(), list(data)
    )


class ProtocolVersionMessage(mavlink.MAVLink_message):
    """PROTOCOL_VERSION (id 300), which pymavlink's common dialect does not generate.

    Fields as in MAVLink's ``minimal.xml``: ``version``, ``min_version`` and ``max_version``
    (version * 100), and the first 8 bytes of the spec and library git hashes (0: unknown).
    """

    id = 300
    msgname = "PROTOCOL_VERSION"
    fieldnames = [
        "version",
        "min_version",
        "max_version",
        "spec_version_hash",
        "library_version_hash",
    ]
    ordered_fieldnames = fieldnames
    crc_extra = 217
    unpacker = struct.Struct("<HHH8s8s")
    instance_field = None
    instance_offset = -1

    def __init__(self, version: int = 200, min_version: int = 100, max_version: int = 200) -> None:
        super().__init__(self.id, self.msgname)
        self._fieldnames = self.fieldnames
        self._instance_field = None
        self._instance_offset = -1
        self.version, self.min_version, self.max_version = version, min_version, max_version
        self.spec_version_hash = self.library_version_hash = bytes(8)

    def pack(self, mav: object, force_mavlink1: bool = False) -> bytes:
        """The MAVLink 2 frame (``mav`` supplies the ids and sequence)."""
        body = self.unpacker.pack(
            self.version,
            self.min_version,
            self.max_version,
            self.spec_version_hash,
            self.library_version_hash,
        )
        return bytes(self._pack(mav, self.crc_extra, body, force_mavlink1=force_mavlink1))


def _e7(deg: float) -> int:
    return round(deg * 1e7)


class VehicleMessageBuilder:
    """Builds the vehicle's outgoing messages from plain values and the vehicle's home.

    Geodetic positions go through :class:`~ecfleet.fleet.mavlink.frames.MissionFrame` at the
    vehicle's home (its local NED origin), the conversion between NED metres and WGS84 that the
    ground station and the simulator's spawn points also use.

    Parameters
    ----------
    system_id : int
        The vehicle's MAVLink system id (used in AUTOPILOT_VERSION's uid).
    home : Geodetic
        Home position at boot on the ground, and the local NED origin for the whole boot.

    Attributes
    ----------
    frame : MissionFrame
        The local NED frame (origin ``home``).
    home_local : tuple of float
        Current home in the local frame, ``(north, east, down)`` m; DO_SET_HOME moves it.
    """

    def __init__(self, system_id: int, home: Geodetic) -> None:
        self.system_id = system_id
        self.home = home
        self.frame = MissionFrame(home)
        self.home_local = (0.0, 0.0, 0.0)
        self._last: tuple[tuple[float, float, float], Geodetic] | None = None
        self._home_message: tuple[tuple[float, float, float], Message] | None = None
        self._origin_message: Message | None = None

    def to_geodetic(self, north: float, east: float, down: float) -> Geodetic:
        """Geodetic position of a local NED point (metres from the origin).

        The last answer is kept: the messages due in one tick, and every message of a parked
        vehicle, convert the same point.
        """
        point = (north, east, down)
        if self._last is None or self._last[0] != point:
            self._last = (point, self.frame.to_geodetic(north, east, down))
        return self._last[1]

    def to_local(self, g: Geodetic) -> tuple[float, float, float]:
        """Local NED ``(north, east, down)`` metres of a geodetic position."""
        return self.frame.from_geodetic(g)

    def home_altitude(self) -> float:
        """Altitude of the current home, m AMSL (the reference of relative altitudes)."""
        return self.home.altitude - self.home_local[2]

    @staticmethod
    def heartbeat(mode: str, armed: bool, failsafe: bool) -> Message:
        """HEARTBEAT with PX4's base_mode flags and packed custom_mode (PX4 src/modules/commander/px4_custom_mode.h)."""
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if mode in _AUTO_MODES or mode == "OFFBOARD":
            base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
            base |= mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        elif mode == "POSCTL":
            base |= (
                mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            )
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if not armed:
            status = mavlink.MAV_STATE_STANDBY
        else:
            status = mavlink.MAV_STATE_CRITICAL if failsafe else mavlink.MAV_STATE_ACTIVE
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR,
            mavlink.MAV_AUTOPILOT_PX4,
            base,
            px4.custom_mode_for(mode),
            status,
            3,
        )

    @staticmethod
    def sys_status(
        battery_remaining: int, fence_enabled: bool = False, fence_breached: bool = False
    ) -> Message:
        """SYS_STATUS with every sensor present, enabled and healthy (MAVSDK health_all_ok).

        The geofence bit is present always, enabled when ``fence_enabled`` (a fence is
        stored) and healthy unless ``fence_breached``.
        """
        voltage = int(12600 - 20 * (100 - battery_remaining))
        enabled = _SENSORS | (_GEOFENCE if fence_enabled else 0)
        healthy = _HEALTHY & ~_GEOFENCE if fence_breached else _HEALTHY
        return mavlink.MAVLink_sys_status_message(
            _PRESENT, enabled, healthy, 150, voltage, 500, battery_remaining, 0, 0, 0, 0, 0, 0
        )

    @staticmethod
    def extended_sys_state(landed_state: int) -> Message:
        """EXTENDED_SYS_STATE (landed_state drives MAVSDK's in_air)."""
        return mavlink.MAVLink_extended_sys_state_message(
            mavlink.MAV_VTOL_STATE_UNDEFINED, landed_state
        )

    @staticmethod
    def local_position(time_boot_ms: int, s: KinematicState) -> Message:
        """LOCAL_POSITION_NED in the vehicle's own frame (origin = home)."""
        return mavlink.MAVLink_local_position_ned_message(
            time_boot_ms, s.north, s.east, s.down, s.v_north, s.v_east, s.v_down
        )

    def global_position(self, time_boot_ms: int, s: KinematicState) -> Message:
        """GLOBAL_POSITION_INT (lat/lon 1e-7 deg, altitudes mm, velocities cm/s)."""
        g = self.to_geodetic(s.north, s.east, s.down)
        heading = round(math.degrees(s.yaw) % 360.0 * 100) % 36000
        return mavlink.MAVLink_global_position_int_message(
            time_boot_ms,
            _e7(g.latitude),
            _e7(g.longitude),
            round(g.altitude * 1000),
            round((g.altitude - self.home_altitude()) * 1000),
            round(s.v_north * 100),
            round(s.v_east * 100),
            round(s.v_down * 100),
            heading,
        )

    @staticmethod
    def attitude(time_boot_ms: int, s: KinematicState) -> Message:
        """ATTITUDE: level flight at the current heading."""
        yaw = (s.yaw + math.pi) % (2.0 * math.pi) - math.pi
        return mavlink.MAVLink_attitude_message(time_boot_ms, 0.0, 0.0, yaw, 0.0, 0.0, 0.0)

    def gps_raw(self, time_usec: int, s: KinematicState) -> Message:
        """GPS_RAW_INT: 3-D fix, 12 satellites, at the true position, with PX4 SITL's accuracies.

        The simulated world's geoid is the WGS84 ellipsoid (as in PX4 SITL), so
        ``alt_ellipsoid`` equals ``alt``; ``yaw`` is 0 (no dual-antenna heading).
        """
        g = self.to_geodetic(s.north, s.east, s.down)
        vel = round(math.hypot(s.v_north, s.v_east) * 100)
        cog = round(math.degrees(math.atan2(s.v_east, s.v_north)) % 360.0 * 100) % 36000
        alt_mm = round(g.altitude * 1000)
        return mavlink.MAVLink_gps_raw_int_message(
            time_usec,
            mavlink.GPS_FIX_TYPE_3D_FIX,
            _e7(g.latitude),
            _e7(g.longitude),
            alt_mm,
            80,
            120,
            vel,
            cog,
            12,
            alt_mm,
            _GPS_H_ACC_MM,
            _GPS_V_ACC_MM,
            _GPS_VEL_ACC_MM_S,
            _GPS_HDG_ACC_DEGE5,
            0,
        )

    def altitude(self, time_usec: int, s: KinematicState) -> Message:
        """ALTITUDE (m): AMSL (also the monotonic one), local, above home, above the flat ground.

        The ground is the local frame's plane ``down = 0``, so the height above terrain is
        ``-down``; there is no range finder (``bottom_clearance`` -1).
        """
        amsl = self.to_geodetic(s.north, s.east, s.down).altitude
        return mavlink.MAVLink_altitude_message(
            time_usec,
            amsl,
            amsl,
            -s.down,
            amsl - self.home_altitude(),
            -s.down,
            _NO_RANGE_FINDER,
        )

    def vfr_hud(self, s: KinematicState, flying: bool) -> Message:
        """VFR_HUD: no wind (airspeed = ground speed), heading deg, hover throttle while flying."""
        speed = math.hypot(s.v_north, s.v_east)
        heading = round(math.degrees(s.yaw)) % 360
        return mavlink.MAVLink_vfr_hud_message(
            speed,
            speed,
            heading,
            _HOVER_THROTTLE if flying else 0,
            self.home.altitude - s.down,
            -s.v_down,
        )

    @staticmethod
    def protocol_version() -> Message:
        """PROTOCOL_VERSION: MAVLink 2 (200), accepts 1 to 2."""
        return ProtocolVersionMessage()

    def home_position(self, time_usec: int) -> Message:
        """HOME_POSITION: the current home, geodetic and in the local frame.

        Built again only when the home moves: ``time_usec`` is when it was set (as PX4's
        home timestamp), later calls return the same message.
        """
        if self._home_message is not None and self._home_message[0] == self.home_local:
            return self._home_message[1]
        n, e, d = self.home_local
        h = self.to_geodetic(n, e, d)
        msg = mavlink.MAVLink_home_position_message(
            _e7(h.latitude),
            _e7(h.longitude),
            round(h.altitude * 1000),
            n,
            e,
            d,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            time_usec,
        )
        self._home_message = (self.home_local, msg)
        return msg

    def gps_global_origin(self, time_usec: int) -> Message:
        """GPS_GLOBAL_ORIGIN: the local NED origin (= home at boot), set at ``time_usec`` of the first call.

        The origin never moves during a boot, so the message is built once (PX4 stamps it
        with the time the origin was set).
        """
        if self._origin_message is None:
            h = self.home
            self._origin_message = mavlink.MAVLink_gps_global_origin_message(
                _e7(h.latitude), _e7(h.longitude), round(h.altitude * 1000), time_usec
            )
        return self._origin_message

    def autopilot_version(self) -> Message:
        """AUTOPILOT_VERSION with the capabilities MAVSDK and MAVProxy look for."""
        return mavlink.MAVLink_autopilot_version_message(
            _CAPABILITIES,
            _FLIGHT_SW_VERSION,
            0,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0,
            0,
            0x4543464C00000000 + self.system_id,
            [0] * 18,
        )

    @staticmethod
    def system_time(time_unix_usec: int, time_boot_ms: int) -> Message:
        """SYSTEM_TIME: Unix time and boot time of the same instant."""
        return mavlink.MAVLink_system_time_message(time_unix_usec, time_boot_ms)

    @staticmethod
    def statustext(severity: int, text: str) -> Message:
        """STATUSTEXT (at most 50 characters, as one chunk)."""
        return mavlink.MAVLink_statustext_message(severity, text[:50].encode(), 0, 0)

    @staticmethod
    def named_value_float(time_boot_ms: int, name: str, value: float) -> Message:
        """NAMED_VALUE_FLOAT (the field sensor's reading)."""
        return mavlink.MAVLink_named_value_float_message(time_boot_ms, name.encode()[:10], value)


_INT = mavlink.MAV_PARAM_TYPE_INT32
_REAL = mavlink.MAV_PARAM_TYPE_REAL32


def _param_id(raw: str | bytes) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0]


class ParamTable:
    """The vehicle's parameters with PX4's bytewise encoding of integer values.

    Parameters
    ----------
    values : dict
        ``name -> (value, MAV_PARAM_TYPE)``, in index order; only INT32 and REAL32 are used.

    Attributes
    ----------
    values : Mapping
        Read-only ``name -> value`` view, always current (plain mapping lookups for the
        50 Hz physics step).
    """

    def __init__(self, values: dict[str, tuple[float, int]]) -> None:
        self._names = list(values)
        self._index = {name: i for i, name in enumerate(self._names)}
        self._values = {k: float(v) for k, (v, _) in values.items()}
        self._types = {k: t for k, (_, t) in values.items()}
        self.values: Mapping[str, float] = MappingProxyType(self._values)

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def __len__(self) -> int:
        return len(self._names)

    @staticmethod
    def encode(value: float, param_type: int) -> float:
        """The float carried in PARAM_VALUE: ints are their int32 bytes reinterpreted (PX4)."""
        if param_type == _INT:
            return struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return float(value)

    @staticmethod
    def decode(value: float, param_type: int) -> float:
        """Inverse of :meth:`encode` for a PARAM_SET value."""
        if param_type == _INT:
            return float(struct.unpack("<i", struct.pack("<f", value))[0])
        return float(value)

    def value_message(self, name: str) -> Message:
        """PARAM_VALUE of one parameter."""
        t = self._types[name]
        return mavlink.MAVLink_param_value_message(
            name.encode(),
            self.encode(self._values[name], t),
            t,
            len(self._names),
            self._index[name],
        )

    def all_messages(self) -> list[Message]:
        """PARAM_VALUE of every parameter, in index order (PARAM_REQUEST_LIST)."""
        return [self.value_message(n) for n in self._names]

    def lookup(self, raw_id: str | bytes, index: int) -> str | None:
        """Name of the parameter read by ``raw_id`` (when ``index`` is -1) or by ``index``."""
        if index >= 0:
            return self._names[index] if index < len(self._names) else None
        name = _param_id(raw_id)
        return name if name in self._values else None

    def set(self, raw_id: str | bytes, value: float, param_type: int) -> str | None:
        """Store a PARAM_SET value; return the name, or None for an unknown or non-finite value."""
        name = _param_id(raw_id)
        if name not in self._values:
            return None
        if self._types[name] == _INT:
            if param_type == _INT:
                decoded = self.decode(value, _INT)
            else:  # a plain float sent for an int parameter
                decoded = float(round(value)) if math.isfinite(value) else math.nan
        else:
            decoded = float(value)
        if not math.isfinite(decoded):
            return None
        self._values[name] = decoded
        return name


def default_params(system_id: int, limits: Limits) -> dict[str, tuple[float, int]]:
    """The vehicle's parameters (PX4 names and defaults, limits from the simulator), in index order."""
    return {
        "MIS_TAKEOFF_ALT": (limits.takeoff_altitude, _REAL),
        "COM_OF_LOSS_T": (1.0, _REAL),
        "COM_OBL_RC_ACT": (0, _INT),
        "COM_DL_LOSS_T": (10, _INT),
        "NAV_DLL_ACT": (0, _INT),
        "COM_DISARM_LAND": (2.0, _REAL),
        "COM_DISARM_PRFLT": (10.0, _REAL),
        "MAV_SYS_ID": (system_id, _INT),
        "MPC_XY_VEL_MAX": (limits.max_speed, _REAL),
        "MPC_Z_VEL_MAX_UP": (limits.max_climb, _REAL),
        "MPC_Z_VEL_MAX_DN": (limits.max_descent, _REAL),
        "MPC_ACC_HOR": (limits.max_accel, _REAL),
        "RTL_RETURN_ALT": (15.0, _REAL),
        "NAV_ACC_RAD": (10.0, _REAL),
        "NAV_MC_ALT_RAD": (0.8, _REAL),
    }
