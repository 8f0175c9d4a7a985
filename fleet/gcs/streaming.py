"""Offboard setpoint streams: the last target per vehicle, converted to its local NED, re-sent every tick."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ecfleet.fleet.gcs.records import Setpoint
from ecfleet.fleet.mavlink.codec import Message, mavlink
from ecfleet.fleet.mavlink.frames import LocalTransform

__all__ = ["POSITION_YAW_MASK", "SetpointStreams", "setpoint_message"]

# SET_POSITION_TARGET_LOCAL_NED type_mask: use x, y, z and yaw; ignore velocity, acceleration,
# yaw rate (MAVSDK set_position_ned on the wire).
POSITION_YAW_MASK = 2552
# A setpoint sent later than this many periods after the previous one counts as late.
LATE_PERIODS = 1.5


def setpoint_message(
    time_boot_ms: int, vehicle: int, local: tuple[float, float, float], yaw: float = 0.0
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
    """
    x, y, z = local
    return mavlink.MAVLink_set_position_target_local_ned_message(
        time_boot_ms & 0xFFFFFFFF,
        vehicle,
        mavlink.MAV_COMP_ID_AUTOPILOT1,
        mavlink.MAV_FRAME_LOCAL_NED,
        POSITION_YAW_MASK,
        x,
        y,
        z,
        0.0,
        0.0,
        0.0,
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


@dataclass(frozen=True, slots=True)
class Due:
    """One setpoint to send now: the record, its local coordinates and whether it is late."""

    setpoint: Setpoint
    local: tuple[float, float, float]
    late: bool
    gap: float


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
            old.setpoint, old.local = setpoint, local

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
        """Every active stream's setpoint for this tick, marking the ones sent late."""
        out = []
        limit = LATE_PERIODS * self.period
        for s in self._streams.values():
            gap = math.nan if s.last_sent is None else now - s.last_sent
            out.append(Due(s.setpoint, s.local, s.last_sent is not None and gap > limit, gap))
            s.last_sent = now
        return out
