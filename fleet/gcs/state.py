"""Sans-I/O per-vehicle state: heartbeat, mode, armed, landed, home, origin and a position history."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ecfleet.fleet.gcs.autopilot import PX4, Autopilot, autopilot_of
from ecfleet.fleet.gcs.timeline import CONFIRM_SAMPLES, BootTimeline, Jump
from ecfleet.fleet.mavlink.codec import Message, mavlink
from ecfleet.fleet.mavlink.errors import ProtocolViolation
from ecfleet.fleet.mavlink.frames import Geodetic, LocalTransform, MissionFrame
from ecfleet.records import FleetEvent

__all__ = ["IMPLAUSIBLE_KINDS", "LANDED_STATES", "PositionHistory", "VehicleState"]

LANDED_STATES = {
    mavlink.MAV_LANDED_STATE_UNDEFINED: "UNDEFINED",
    mavlink.MAV_LANDED_STATE_ON_GROUND: "ON_GROUND",
    mavlink.MAV_LANDED_STATE_IN_AIR: "IN_AIR",
    mavlink.MAV_LANDED_STATE_TAKEOFF: "TAKEOFF",
    mavlink.MAV_LANDED_STATE_LANDING: "LANDING",
}

# Physical bounds on a LOCAL_POSITION_NED sample: metres from the vehicle's origin, m/s.
MAX_LOCAL_DISTANCE = 1.0e6
MAX_SPEED = 1.0e3


def plausible(values: tuple[float, ...], bound: float) -> bool:
    """True if every value is finite and at most ``bound`` in magnitude."""
    # A loop, not all(genexpr): this runs for every position and reading (3x cheaper).
    for v in values:  # noqa: SIM110
        if not -bound <= v <= bound:  # NaN fails every comparison; inf fails the bound
            return False
    return True


#: What :attr:`VehicleState.implausible` counts: ``position`` (LOCAL_POSITION_NED not finite or
#: beyond physical bounds), ``geodetic`` (an origin, home or global position off the globe),
#: ``time`` (a jump of time_boot_ms that later samples never confirmed).
IMPLAUSIBLE_KINDS = ("position", "geodetic", "time")
# Clock seconds between two vehicle_rebooted (or time_jump) events of one vehicle.
JUMP_EVENT_INTERVAL = 10.0


def geodetic(latitude: float, longitude: float, altitude: float) -> Geodetic | None:
    """The position, or None when it is off the globe or not finite (a packet to drop)."""
    if -90.0 <= latitude <= 90.0 and -180.0 <= longitude <= 180.0 and math.isfinite(altitude):
        return Geodetic(latitude, longitude, altitude)
    return None


class PositionHistory:
    """Time-sorted buffer of the latest LOCAL_POSITION_NED samples of one vehicle.

    Rows are ``[time_boot_ms, x, y, z, vx, vy, vz]`` in the vehicle's local NED
    frame (metres, m/s). Samples arriving out of order are inserted at their
    place; exact duplicates of a time are dropped. Which times belong here at all
    (a reboot, a pause) is decided before, by :class:`~ecfleet.fleet.gcs.timeline.BootTimeline`.

    Parameters
    ----------
    capacity : int
        Samples kept (at 30 Hz, 64 samples are about 2 s).
    """

    def __init__(self, capacity: int = 64) -> None:
        self._data = np.empty((capacity, 7))
        self.n = 0
        self.out_of_order = 0

    @property
    def capacity(self) -> int:
        """Maximum number of samples kept."""
        return self._data.shape[0]

    @property
    def samples(self) -> NDArray[np.float64]:
        """The stored samples, oldest first, shape (n, 7) (a view; do not modify)."""
        return self._data[: self.n]

    @property
    def latest(self) -> NDArray[np.float64] | None:
        """The newest sample, shape (7,), or None."""
        return self._data[self.n - 1] if self.n else None

    def clear(self) -> None:
        """Forget every sample (the vehicle's clock jumped: a new boot or a pause)."""
        self.n = 0

    def add(
        self,
        time_boot_ms: int,
        position: tuple[float, float, float],
        velocity: tuple[float, float, float],
    ) -> bool:
        """Insert one sample; return True if it became the newest."""
        row = (float(time_boot_ms), *position, *velocity)
        if self.n == 0 or time_boot_ms > self._data[self.n - 1, 0]:
            if self.n == self.capacity:
                self._data[:-1] = self._data[1:]
                self.n -= 1
            self._data[self.n] = row
            self.n += 1
            return True
        times = self._data[: self.n, 0]
        i = int(np.searchsorted(times, time_boot_ms))
        if i < self.n and times[i] == time_boot_ms:
            return False
        self.out_of_order += 1
        if i == 0 and self.n == self.capacity:
            return False  # older than everything we keep
        if self.n == self.capacity:  # drop the oldest sample to make room below ``i``
            self._data[: i - 1] = self._data[1:i].copy()
            self._data[i - 1] = row
            return False
        self._data[i + 1 : self.n + 1] = self._data[i : self.n].copy()
        self._data[i] = row
        self.n += 1
        return False

    def interpolate(self, time_boot_ms: NDArray[np.float64]) -> NDArray[np.float64]:
        """Local positions at the given times by linear interpolation, shape (m, 3).

        Times outside the stored span are clamped to the first / last sample; the
        caller decides whether that is acceptable (see :mod:`ecfleet.fleet.gcs.readings`).
        """
        s = self.samples
        t = np.clip(np.asarray(time_boot_ms, dtype=np.float64).reshape(-1), s[0, 0], s[-1, 0])
        if self.n == 1:
            return np.repeat(s[:1, 1:4], t.size, axis=0)
        # One search for all three axes (the tagger calls this for every reading).
        i = np.clip(np.searchsorted(s[:, 0], t, side="right"), 1, self.n - 1)
        t0, t1 = s[i - 1, 0], s[i, 0]
        w = ((t - t0) / (t1 - t0))[:, None]
        return s[i - 1, 1:4] + w * (s[i, 1:4] - s[i - 1, 1:4])


@dataclass
class Home:
    """HOME_POSITION: geodetic home and its coordinates in the vehicle's local frame (metres)."""

    geodetic: Geodetic
    local: tuple[float, float, float]


class VehicleState:
    """What the controller knows about one vehicle, updated message by message.

    Parameters
    ----------
    system_id : int
        The vehicle's MAVLink system id.
    frame : MissionFrame
        The shared mission frame, to convert local positions once the origin is known.
    history : int
        Position samples kept for tagging readings.
    """

    def __init__(self, system_id: int, frame: MissionFrame, history: int = 64) -> None:
        self.system_id = system_id
        self.frame = frame
        self.history = PositionHistory(history)
        self.last_heartbeat: float | None = None
        self.last_heard: float | None = None
        self.boots = 0
        self.rebooted_at: float | None = None
        self.timeline = BootTimeline()
        self._jump_reported = -math.inf
        self._jumps_unreported = 0
        self.custom_mode: int | None = None
        self.autopilot: Autopilot = PX4  # until the first heartbeat says which
        self.autopilot_known = False
        self.mode = "UNKNOWN"
        self.armed = False
        self.landed_state = "UNDEFINED"
        self.home: Home | None = None
        self.gps_origin: Geodetic | None = None
        self.global_position: Geodetic | None = None
        self.position_time: float | None = None
        # Packets dropped as implausible, per kind of IMPLAUSIBLE_KINDS ("time": see the property).
        self._implausible = dict.fromkeys(IMPLAUSIBLE_KINDS[:2], 0)
        self.lost = False
        self.recovered_at: float | None = None  # when the link last came back after a loss
        self.landed_time: float | None = None  # when EXTENDED_SYS_STATE last arrived
        self.messages_in = 0
        self.first_message: float | None = None
        self._transform: LocalTransform | None = None

    # ----------------------------------------------------------------- queries
    @property
    def origin(self) -> Geodetic | None:
        """Geodetic origin of the local NED frame: GPS_GLOBAL_ORIGIN, else derived from HOME_POSITION."""
        if self.gps_origin is not None:
            return self.gps_origin
        if self.home is not None:
            x, y, z = self.home.local
            h = self.home.geodetic
            # Home sits at local (x, y, z), so the origin is home displaced by -(x, y, z).
            return MissionFrame(h).to_geodetic(-x, -y, -z)
        return None

    @property
    def transform(self) -> LocalTransform | None:
        """Local-to-mission rigid map, once the origin is known."""
        if self._transform is None:
            origin = self.origin
            if origin is not None:
                self._transform = self.frame.transform(origin)
        return self._transform

    def known_transform(self) -> LocalTransform:
        """:attr:`transform`, which a setpoint needs: raises ProtocolViolation while the origin is unknown."""
        transform = self.transform
        if transform is None:
            raise ProtocolViolation(
                f"vehicle {self.system_id}: local origin unknown; call wait_connected first"
            )
        return transform

    @property
    def implausible(self) -> dict[str, int]:
        """Packets dropped as implausible, per kind of :data:`IMPLAUSIBLE_KINDS`."""
        return self._implausible | {"time": self.timeline.refused}

    @property
    def position_valid(self) -> bool:
        """True once at least one LOCAL_POSITION_NED arrived."""
        return self.history.n > 0

    def fresh_since(self, since: float) -> bool:
        """True once a heartbeat, a position and (if it ever sent one) a landed state came after ``since``."""
        return (
            not self.lost
            and self.last_heartbeat is not None
            and self.last_heartbeat > since
            and self.position_time is not None
            and self.position_time > since
            and (self.landed_time is None or self.landed_time > since)
        )

    def missing(self) -> list[str]:
        """What a pre-flight check still lacks: 'heartbeat', 'position', 'home', 'origin'."""
        out = []
        if self.last_heartbeat is None or self.lost:
            out.append("heartbeat")
        if not self.position_valid:
            out.append("position")
        if self.home is None:
            out.append("home")
        if self.origin is None:
            out.append("origin")
        return out

    # ----------------------------------------------------------------- updates
    def feed(self, msg: Message, now: float) -> list[FleetEvent]:
        """Update from one message of this vehicle; return the events it causes.

        Handles HEARTBEAT (autopilot component only), LOCAL_POSITION_NED,
        HOME_POSITION, GPS_GLOBAL_ORIGIN, EXTENDED_SYS_STATE, GLOBAL_POSITION_INT
        and STATUSTEXT; other types only count as traffic.
        """
        self.messages_in += 1
        if self.first_message is None:
            self.first_message = now
        events: list[FleetEvent] = []
        # Only the autopilot proves the vehicle alive (not a camera or companion on its address).
        if msg.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1:
            self.last_heard = now
            if self.lost:
                self.lost = False
                self.recovered_at = now
                events.append(
                    FleetEvent(now, "info", "vehicle_recovered", "link back", self.system_id)
                )
        handler = _HANDLERS.get(msg.get_type())
        if handler is not None:
            events += handler(self, msg, now)
        return events

    def _on_heartbeat(self, msg: Message, now: float) -> list[FleetEvent]:
        if (
            msg.get_srcComponent() != mavlink.MAV_COMP_ID_AUTOPILOT1
            or msg.type == mavlink.MAV_TYPE_GCS
        ):
            return []
        events: list[FleetEvent] = []
        self.last_heartbeat = now
        self.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        autopilot = autopilot_of(msg.autopilot)
        if autopilot is not self.autopilot or not self.autopilot_known:
            self.autopilot, self.autopilot_known = autopilot, True
            self.custom_mode = None  # the same number means another mode now
        if msg.custom_mode != self.custom_mode:
            old = self.mode
            self.custom_mode = msg.custom_mode
            self.mode = autopilot.mode_name(msg.custom_mode)
            events.append(
                FleetEvent(
                    now,
                    "info",
                    "mode",
                    f"mode {old} -> {self.mode}",
                    self.system_id,
                )
            )
        return events

    def check_link(
        self, now: float, timeout: float, listening_since: float = -math.inf
    ) -> FleetEvent | None:
        """Mark the vehicle lost once nothing arrived from it for ``timeout`` seconds.

        Any message counts (the endpoint admits only the vehicle's own address): under
        heavy loss a run of heartbeats can be missing while the 30 Hz telemetry still
        proves the link. Silence is counted from the later of the last message and
        ``listening_since`` (when the controller resumed after a stall of its own, during
        which datagrams queued up unread). Only a vehicle that heartbeated once can be lost.
        """
        if self.lost or self.last_heartbeat is None or self.last_heard is None:
            return None
        silent = now - max(self.last_heard, listening_since)
        if silent <= timeout:
            return None
        self.lost = True
        return FleetEvent(
            now,
            "warning",
            "vehicle_lost",
            f"nothing heard for {now - self.last_heard:.1f} s",
            self.system_id,
        )

    def _on_local_position(self, msg: Message, now: float) -> list[FleetEvent]:
        """Add a plausible sample on the vehicle's timeline; a confirmed jump back is a new boot."""
        position, velocity = (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz)
        if not plausible(position, MAX_LOCAL_DISTANCE) or not plausible(velocity, MAX_SPEED):
            self._implausible["position"] += 1  # a broken estimator or sensor: never let it in
            return []
        history = self.history
        known = None if history.n == 0 else (float(history.samples[-1, 0]), history.n)
        # The current timeline's usual sample interval, s (from the oldest and newest kept).
        interval = 0.0
        if history.n > 1:
            interval = float(history.samples[-1, 0] - history.samples[0, 0]) / (
                1000.0 * (history.n - 1)
            )
        sample = (msg.time_boot_ms, position, velocity)
        fits, jump = self.timeline.offer(sample, known, interval, now)
        if fits:
            if self.history.add(msg.time_boot_ms, position, velocity):
                self.position_time = now
            return []
        if jump is None:
            return []
        self.history.clear()
        for t, p, v in jump.samples:
            self.history.add(t, p, v)
        self.position_time = now
        if jump.replaced_unconfirmed:  # the first samples heard were not the vehicle's clock
            return []
        if jump.backward:
            self.boots += 1  # the mission decides what to do
            self.rebooted_at = now
        return self._jump_event(jump, now)

    def _jump_event(self, jump: Jump, now: float) -> list[FleetEvent]:
        """The ``vehicle_rebooted`` or ``time_jump`` event of a jump, at most every 10 s."""
        if now - self._jump_reported < JUMP_EVENT_INTERVAL:
            self._jumps_unreported += 1
            return []
        more = self._jumps_unreported
        self._jump_reported, self._jumps_unreported = now, 0
        also = f" ({more} more clock jumps since the last report)" if more else ""
        times = f"from {jump.from_ms / 1000:.1f} s to {jump.to_ms / 1000:.1f} s"
        confirmed = f"confirmed by {CONFIRM_SAMPLES} samples"
        if jump.backward:
            text = f"time_boot_ms went back {times} ({confirmed}): the autopilot restarted{also}"
            return [FleetEvent(now, "warning", "vehicle_rebooted", text, self.system_id)]
        text = (
            f"time_boot_ms jumped ahead {times} ({confirmed}): the vehicle or its link was "
            f"paused{also}"
        )
        return [FleetEvent(now, "info", "time_jump", text, self.system_id)]

    def _on_home(self, msg: Message, now: float) -> list[FleetEvent]:
        where = geodetic(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
        local = (float(msg.x), float(msg.y), float(msg.z))
        if where is None or not plausible(local, MAX_LOCAL_DISTANCE):
            self._implausible["geodetic"] += 1
            return []
        home = Home(where, local)
        changed = self.home is not None and home != self.home
        self.home = home
        if self.gps_origin is None:
            self._transform = None
        if changed:
            return [FleetEvent(now, "info", "home", "home changed", self.system_id)]
        return []

    def _on_origin(self, msg: Message, now: float) -> list[FleetEvent]:
        origin = geodetic(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
        if origin is None:
            self._implausible["geodetic"] += 1
        elif origin != self.gps_origin:
            self.gps_origin = origin
            self._transform = None
        return []

    def _on_extended_state(self, msg: Message, now: float) -> list[FleetEvent]:
        self.landed_state = LANDED_STATES.get(msg.landed_state, "UNDEFINED")
        self.landed_time = now
        return []

    def _on_global_position(self, msg: Message, now: float) -> list[FleetEvent]:
        fix = geodetic(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
        if fix is None:
            self._implausible["geodetic"] += 1
        else:
            self.global_position = fix
        return []

    def _on_statustext(self, msg: Message, now: float) -> list[FleetEvent]:
        level = "warning" if msg.severity <= mavlink.MAV_SEVERITY_WARNING else "info"
        text = msg.text.rstrip("\x00") if isinstance(msg.text, str) else str(msg.text)
        return [FleetEvent(now, level, "statustext", text, self.system_id)]


_HANDLERS = {
    "HEARTBEAT": VehicleState._on_heartbeat,
    "LOCAL_POSITION_NED": VehicleState._on_local_position,
    "HOME_POSITION": VehicleState._on_home,
    "GPS_GLOBAL_ORIGIN": VehicleState._on_origin,
    "EXTENDED_SYS_STATE": VehicleState._on_extended_state,
    "GLOBAL_POSITION_INT": VehicleState._on_global_position,
    "STATUSTEXT": VehicleState._on_statustext,
}

#: Message types :meth:`VehicleState.feed` acts on.
STATE_MESSAGES = tuple(_HANDLERS)
