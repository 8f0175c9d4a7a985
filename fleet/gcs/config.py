"""Fleet link configuration, observer seam and counters."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

from ecfleet.checks import check_int, check_positive
from ecfleet.errors import ParameterError
from ecfleet.fleet.gcs.rates import DEFAULT_POSITION_RATE_HZ
from ecfleet.fleet.gcs.readings import MAX_READING
from ecfleet.fleet.gcs.state import IMPLAUSIBLE_KINDS
from ecfleet.fleet.mavlink.frames import Geodetic
from ecfleet.records import CommandRecord, FleetEvent, Reading, Setpoint, Telemetry

__all__ = [
    "IMPLAUSIBLE_DROPS",
    "MIN_LOSS_REAL",
    "FleetConfig",
    "FleetObserver",
    "FleetStats",
    "NullObserver",
    "VehicleEndpoint",
]

# Real seconds of silence a vehicle needs, whatever the speed-up, before it counts as lost: the
# event loop of a busy host can stall this long (the command protocol's floor is MIN_REPLY_REAL).
MIN_LOSS_REAL = 1.5

#: The keys of :attr:`FleetStats.dropped` that count packets dropped as implausible:
#: ``implausible_position``, ``_geodetic`` and ``_time`` (see
#: :data:`~ecfleet.fleet.gcs.state.IMPLAUSIBLE_KINDS`) and ``implausible_reading`` (a value not
#: finite or outside :attr:`FleetConfig.reading_range`, or stamped off the vehicle's timeline).
IMPLAUSIBLE_DROPS = tuple(f"implausible_{kind}" for kind in (*IMPLAUSIBLE_KINDS, "reading"))


@dataclass(frozen=True)
class VehicleEndpoint:
    """Where one vehicle talks to us: we bind ``host:port`` (udpin) and reply to the peer heard.

    Attributes
    ----------
    system_id : int
        The vehicle's MAVLink system id (1..254).
    host : str
        Local address to bind, e.g. ``"127.0.0.1"``.
    port : int
        Local UDP port to bind (PX4 SITL offboard link: 14540 + instance).
    """

    system_id: int
    host: str
    port: int

    def __post_init__(self) -> None:
        check_int(self.system_id, "system_id", "VehicleEndpoint", minimum=1)
        if self.system_id > 254:
            raise ParameterError(
                "system_id", "VehicleEndpoint", "an int in [1, 254]", self.system_id
            )
        if (
            isinstance(self.port, bool)
            or not isinstance(self.port, int)
            or not 1 <= self.port <= 65535
        ):
            raise ParameterError("port", "VehicleEndpoint", "an int in [1, 65535]", self.port)
        if not isinstance(self.host, str) or not self.host:
            raise ParameterError("host", "VehicleEndpoint", "a non-empty str", self.host)


@dataclass(frozen=True)
class FleetConfig:
    """Everything the fleet link needs; built by the mission runner from the mission file.

    Attributes
    ----------
    vehicles : tuple of VehicleEndpoint
        One per vehicle; several vehicles may share one port.
    origin : Geodetic
        Mission frame origin.
    heartbeat_timeout : float
        Clock seconds without a message from a vehicle (heartbeats, at 1 Hz, and its telemetry
        streams, at up to 50 Hz, all from the address it was discovered at) before it counts
        as lost. It also lasts at least :data:`MIN_LOSS_REAL` real seconds
        (``MIN_LOSS_REAL * speedup`` clock seconds): at speed-up 20 the default 3 s is 150 ms
        of real time, which a loaded machine can stall for without any vehicle going silent.
        See :meth:`loss_timeout`. Judged on heartbeats alone, a healthy vehicle behind a
        link losing 40 % of its packets would miss three in a row every 16th window.
    setpoint_rate_hz : float
        Offboard setpoint stream rate (>= 10 Hz clock time).
    command_timeout : float
        Clock seconds per command attempt.
    command_retries : int
        Retransmissions after the first attempt: a command is given up after
        ``command_timeout * (command_retries + 1)`` clock seconds without an ACK (10 s by
        default; at 40 % loss each way an attempt fails with probability 0.64, all twenty
        with 1.3e-4). The same bound, or the loss timeout if longer, applies to the
        heartbeat that confirms a command's effect. See :meth:`command_deadline`.
    system_id, component_id : int
        Our ground-station ids (MAVSDK's 245/190 by default).
    position_rate_hz : float
        LOCAL_POSITION_NED rate asked of every vehicle before launch (vehicle Hz, 1..50; see
        :mod:`ecfleet.fleet.gcs.rates`).
    realtime_stream : bool
        Let the setpoint stream's child process (:mod:`~ecfleet.fleet.gcs.stream_process`) ask
        for real-time priority, which the system grants to root, ``CAP_SYS_NICE`` or within
        ``ulimit -r`` (:mod:`~ecfleet.fleet.gcs.scheduling`); else, or when not granted, it asks
        for a short fair-scheduler slice.
    signing_key : bytes or None
        32-byte MAVLink 2 signing key (see :func:`~ecfleet.fleet.mavlink.signing.load_signing_key`):
        everything sent is signed, and unsigned or wrongly signed packets are dropped and counted
        in :attr:`FleetStats.dropped`. None (default): no signing.
    reading_range : tuple of float
        ``(low, high)``, the values the vehicles' sensors can report (the mission's ``[sensor]
        range``); readings outside it are dropped and counted (``implausible_reading``).
        Default: +-:data:`~ecfleet.fleet.gcs.readings.MAX_READING`.
    """

    vehicles: tuple[VehicleEndpoint, ...]
    origin: Geodetic
    heartbeat_timeout: float = 3.0
    setpoint_rate_hz: float = 20.0
    command_timeout: float = 0.5
    command_retries: int = 19
    system_id: int = 245
    component_id: int = 190
    position_rate_hz: float = DEFAULT_POSITION_RATE_HZ
    realtime_stream: bool = True
    signing_key: bytes | None = field(default=None, repr=False)
    reading_range: tuple[float, float] = (-MAX_READING, MAX_READING)

    def loss_timeout(self, speedup: float) -> float:
        """Clock seconds of silence before a vehicle counts as lost, on a clock at ``speedup``."""
        return max(self.heartbeat_timeout, MIN_LOSS_REAL * speedup)

    def command_deadline(self, speedup: float) -> float:
        """Clock seconds a command, and then the heartbeat confirming it, are waited for."""
        return max(self.command_timeout * (self.command_retries + 1), self.loss_timeout(speedup))

    def __post_init__(self) -> None:
        owner = "FleetConfig"
        vehicles = tuple(self.vehicles)
        object.__setattr__(self, "vehicles", vehicles)
        if not vehicles or not all(isinstance(v, VehicleEndpoint) for v in vehicles):
            raise ParameterError(
                "vehicles", owner, "a non-empty tuple of VehicleEndpoint", self.vehicles
            )
        ids = [v.system_id for v in vehicles]
        if len(set(ids)) != len(ids):
            raise ParameterError("vehicles", owner, "endpoints with distinct system ids", ids)
        if not isinstance(self.origin, Geodetic):
            raise ParameterError("origin", owner, "a Geodetic", self.origin)
        check_positive(self.heartbeat_timeout, "heartbeat_timeout", owner)
        check_positive(self.command_timeout, "command_timeout", owner)
        rate = check_positive(self.setpoint_rate_hz, "setpoint_rate_hz", owner)
        if rate < 10.0:
            raise ParameterError("setpoint_rate_hz", owner, "a float >= 10", self.setpoint_rate_hz)
        check_int(self.command_retries, "command_retries", owner, minimum=0)
        position = check_positive(self.position_rate_hz, "position_rate_hz", owner)
        if not 1.0 <= position <= 50.0:
            raise ParameterError(
                "position_rate_hz", owner, "a float in [1, 50] Hz", self.position_rate_hz
            )
        for name in ("system_id", "component_id"):
            value = check_int(getattr(self, name), name, owner, minimum=1)
            if value > 255:
                raise ParameterError(name, owner, "an int in [1, 255]", value)
        if not isinstance(self.realtime_stream, bool):
            raise ParameterError("realtime_stream", owner, "a bool", self.realtime_stream)
        key = self.signing_key
        if key is not None and (not isinstance(key, bytes) or len(key) != 32):
            raise ParameterError("signing_key", owner, "None or 32 bytes", type(key).__name__)
        low, high = self.reading_range
        if not (math.isfinite(low) and math.isfinite(high) and low < high):
            raise ParameterError(
                "reading_range", owner, "finite (low, high) with low < high", self.reading_range
            )


class FleetObserver(Protocol):
    """Receives everything the fleet link sees; subclass :class:`NullObserver` and override what you need.

    Methods run synchronously in the link's tasks and must not block.
    """

    def on_telemetry(self, t: Telemetry) -> None: ...
    def on_setpoint(self, time: float, setpoint: Setpoint, late: bool) -> None: ...
    def on_command(self, record: CommandRecord) -> None: ...
    def on_event(self, event: FleetEvent) -> None: ...
    def on_reading(self, reading: Reading) -> None: ...


class NullObserver:
    """An observer that ignores everything (base class for partial observers)."""

    def on_telemetry(self, t: Telemetry) -> None:
        """Latest snapshot of one vehicle (emitted at most once per streaming tick)."""

    def on_setpoint(self, time: float, setpoint: Setpoint, late: bool) -> None:
        """A setpoint sent at ``time``; ``late`` if more than 1.5 periods after the previous one."""

    def on_command(self, record: CommandRecord) -> None:
        """A command transmission (``result is None``) or an ACK."""

    def on_event(self, event: FleetEvent) -> None:
        """Mode changes, vehicle lost / recovered, STATUSTEXT, ..."""

    def on_reading(self, reading: Reading) -> None:
        """A telemetry-tagged sensor reading."""


@dataclass
class FleetStats:
    """Counters of the fleet link.

    Attributes
    ----------
    setpoints_sent : int
        SET_POSITION_TARGET_LOCAL_NED messages sent.
    late_setpoints : int
        Of those, sent more than 1.5 periods (clock time) after the previous one to that vehicle.
    heartbeats_sent : int
        GCS heartbeats sent (one per discovered vehicle address).
    messages_in, messages_out, bad_frames : int
        Totals over all endpoints.
    ignored : int
        Frames skipped undecoded: types nothing here reads (see :meth:`Router.wants
        <ecfleet.fleet.gcs.router.Router.wants>`).
    elapsed : float
        Clock seconds since the link started (updated every streaming tick).
    messages_in_by_vehicle : dict[int, int]
        Messages received per system id.
    max_send_gap : float
        Largest gap between two consecutive setpoints to one vehicle, clock seconds.
    observer_errors : int
        Observer callbacks that raised (logged with their traceback).
    max_loop_gap : float
        Largest gap between two streaming ticks, clock seconds (the period when all is well).
    loop_stalls : int
        Ticks that came more than 0.5 s after the previous one (each also a ``link_stall`` event,
        rate-limited): something blocked the event loop.
    dropped : dict[str, int]
        Decoded messages refused before routing, per reason (see
        :data:`ecfleet.fleet.gcs.peers.DROP_REASONS`: ``foreign_source``, ``unknown_system``,
        ``undiscovered``; on a signed link also
        :data:`ecfleet.fleet.mavlink.signing.SIGNING_DROP_REASONS`: ``unsigned``,
        ``bad_signature``, ``replayed``, ``stale_stream``), and the packets dropped as
        implausible (:data:`IMPLAUSIBLE_DROPS`).
    """

    setpoints_sent: int = 0
    late_setpoints: int = 0
    heartbeats_sent: int = 0
    messages_in: int = 0
    messages_out: int = 0
    bad_frames: int = 0
    ignored: int = 0
    elapsed: float = 0.0
    messages_in_by_vehicle: dict[int, int] = field(default_factory=dict)
    max_send_gap: float = 0.0
    observer_errors: int = 0
    max_loop_gap: float = 0.0
    loop_stalls: int = 0
    dropped: dict[str, int] = field(default_factory=dict)

    @property
    def late_fraction(self) -> float:
        """``late_setpoints / setpoints_sent`` (0 when nothing was sent)."""
        return self.late_setpoints / self.setpoints_sent if self.setpoints_sent else 0.0
