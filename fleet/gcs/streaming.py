"""Offboard setpoint streams: per vehicle a fixed target or a timed track, in its local NED, sent every tick."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ecfleet.fleet.mavlink.codec import Message, mavlink
from ecfleet.fleet.mavlink.frames import LocalTransform
from ecfleet.records import Setpoint, Track, interpolate

__all__ = [
    "POSITION_VELOCITY_YAW_MASK",
    "POSITION_YAW_MASK",
    "LocalTrack",
    "SetpointStreams",
    "local_track",
    "setpoint_message",
]

# SET_POSITION_TARGET_LOCAL_NED type_mask: use x, y, z and yaw; ignore velocity, acceleration,
# yaw rate (MAVSDK set_position_ned on the wire).
POSITION_YAW_MASK = 2552
# ... and the velocity too, as feed-forward (MAVSDK set_position_velocity_ned on the wire).
POSITION_VELOCITY_YAW_MASK = 2496

# A track in a vehicle's local NED: sample times (clock s) and (x, y, z, vx, vy, vz) per time.
LocalTrack = tuple[tuple[float, ...], tuple[tuple[float, float, float, float, float, float], ...]]
# A setpoint sent later than this many periods after the previous one counts as late.
LATE_PERIODS = 1.5


def local_track(track: Track, transform: LocalTransform) -> LocalTrack:
    """``track`` in its vehicle's local NED frame (positions through the origin, velocities rotated)."""
    mission = np.asarray(track.points, dtype=np.float64).reshape(-1, 6)
    position = transform.to_local(mission[:, :3])
    velocity = mission[:, 3:] @ transform.rotation  # the inverse of velocity_to_mission
    points = np.column_stack([position, velocity]).tolist()
    return track.times, tuple(tuple(p) for p in points)


def setpoint_message(
    time_boot_ms: int,
    vehicle: int,
    local: tuple[float, float, float],
    yaw: float = 0.0,
    velocity: tuple[float, float, float] | None = None,
) -> Message:
    """SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED for ``vehicle``'s autopilot.

    Parameters
    ----------
    time_boot_ms : int
        Our milliseconds since start (wraps at 2^32).
    vehicle : int
        Target system id.
    local : tuple of float
        Target ``(x, y, z)`` in the vehicle's local NED frame, metres.
    yaw : float
        Heading, radians from north.
    velocity : tuple of float, optional
        Velocity feed-forward ``(vx, vy, vz)`` in the same frame, m/s (a moving target);
        None sends the position alone.
    """
    x, y, z = local
    vx, vy, vz = velocity if velocity is not None else (0.0, 0.0, 0.0)
    return mavlink.MAVLink_set_position_target_local_ned_message(
        time_boot_ms & 0xFFFFFFFF,
        vehicle,
        mavlink.MAV_COMP_ID_AUTOPILOT1,
        mavlink.MAV_FRAME_LOCAL_NED,
        POSITION_YAW_MASK if velocity is None else POSITION_VELOCITY_YAW_MASK,
        x,
        y,
        z,
        vx,
        vy,
        vz,
        0.0,
        0.0,
        0.0,
        yaw,
        0.0,
    )


@dataclass
class _Stream:
    setpoint: Setpoint
    local: tuple[float, float, float]
    started: float
    last_sent: float | None = None
    track: LocalTrack | None = None  # set: the setpoint moves along it (setpoint is its end)
    source: Track | None = None  # the mission-frame track, where the stream keeps it


@dataclass(frozen=True, slots=True)
class Due:
    """One setpoint to send now: the record, its local coordinates and whether it is late.

    ``velocity`` is the local velocity feed-forward of a track's sample (None: a fixed target).
    ``track`` is the id of that track (0 for a fixed target); the sample's mission-frame
    record is :meth:`Track.sample` of it, which the stream does not need to compute.
    """

    setpoint: Setpoint
    local: tuple[float, float, float]
    late: bool
    gap: float
    velocity: tuple[float, float, float] | None = None
    source: Track | None = None
    at: float = 0.0

    def record(self) -> Setpoint:
        """The mission-frame setpoint sent: the track's sample, or the fixed target."""
        return self.setpoint if self.source is None else self.source.sample(self.at)


class SetpointStreams:
    """Per-vehicle active setpoint streams and their timing (sans-I/O).

    Parameters
    ----------
    rate_hz : float
        Stream rate, clock Hz.
    """

    def __init__(self, rate_hz: float) -> None:
        self.period = 1.0 / rate_hz
        self._streams: dict[int, _Stream] = {}

    def set(
        self, setpoint: Setpoint, transform: LocalTransform, now: float
    ) -> tuple[float, float, float]:
        """Start or retarget ``setpoint.vehicle``'s stream (the conversion happens once, here).

        Returns
        -------
        tuple of float
            The target in the vehicle's local NED frame, metres.
        """
        x, y, z = transform.to_local((setpoint.north, setpoint.east, setpoint.down)).tolist()
        self.set_local(setpoint, (x, y, z), now)
        return x, y, z

    def set_local(self, setpoint: Setpoint, local: tuple[float, float, float], now: float) -> None:
        """Start or retarget a stream whose target is already in the vehicle's local NED (m)."""
        old = self._streams.get(setpoint.vehicle)
        if old is None:
            self._streams[setpoint.vehicle] = _Stream(setpoint, local, now)
        else:
            old.setpoint, old.local, old.track, old.source = setpoint, local, None, None

    def set_track(
        self, end: Setpoint, track: LocalTrack, now: float, source: Track | None = None
    ) -> None:
        """Stream a track (local NED, see :func:`local_track`) to ``end.vehicle``; ``end`` is where it ends.

        ``source`` is the mission-frame track, kept for the records of what was sent.
        """
        times, points = track
        self.set_local(end, points[-1][:3], now)
        stream = self._streams[end.vehicle]
        stream.track, stream.source = track, source

    def stop(self, vehicle: int) -> None:
        """Stop streaming to ``vehicle``."""
        self._streams.pop(vehicle, None)

    def active(self, vehicle: int) -> bool:
        """True while ``vehicle`` is being streamed to."""
        return vehicle in self._streams

    def started(self, vehicle: int) -> float | None:
        """Clock time the current stream to ``vehicle`` started, or None."""
        s = self._streams.get(vehicle)
        return None if s is None else s.started

    def target(self, vehicle: int) -> Setpoint | None:
        """The setpoint being streamed to ``vehicle``, or None."""
        s = self._streams.get(vehicle)
        return None if s is None else s.setpoint

    def due(self, now: float) -> list[Due]:
        """Every active stream's setpoint for this tick, marking the ones sent late.

        A track is sampled at the middle of the period its setpoint is held for, so the
        vehicle chases where the reference is during the period, not where it was.
        """
        out = []
        limit = LATE_PERIODS * self.period
        at = now + 0.5 * self.period
        for s in self._streams.values():
            gap = math.nan if s.last_sent is None else now - s.last_sent
            late = s.last_sent is not None and gap > limit
            if s.track is None:
                out.append(Due(s.setpoint, s.local, late, gap))
            else:
                x, y, z, vx, vy, vz = interpolate(*s.track, at)
                out.append(Due(s.setpoint, (x, y, z), late, gap, (vx, vy, vz), s.source, at))
            s.last_sent = now
        return out
