"""Telemetry-tagged readings: NAMED_VALUE_FLOAT values tagged with the interpolated position at their time.

Policy (hold, then interpolate)
-------------------------------
A reading carries ``time_boot_ms`` on the same vehicle clock as LOCAL_POSITION_NED.
Its position is the linear interpolation between the two position samples that
bracket that time. A reading newer than the newest position is *held* until the
next position arrives (one position period, 1/30 s on PX4's onboard link), then
interpolated. So, for a trajectory whose acceleration is bounded by ``a_max`` and
speed by ``v_max``, sampled every ``T`` seconds with millisecond timestamps, the
tagging error is at most ``a_max T^2 / 8 + v_max * 0.5 ms`` (linear-interpolation
remainder plus timestamp rounding): 0.6 mm + 5 mm for a_max = 4 m/s^2,
v_max = 10 m/s, T = 1/30 s; 5 mm + 5 mm at T = 0.1 s (the built-in simulator
sends one position per tick, 0.1 s of sim time at high speed-ups). A velocity
jump ``dv`` inside one period (touchdown) adds ``dv T / 4``. The vehicle origin
travels as 1e-7 deg / mm (GPS_GLOBAL_ORIGIN), a constant offset below 7 mm.

Only when no newer position arrives within ``hold_timeout`` (controller seconds,
a stalled stream) is a held reading tagged by extrapolating the newest sample
with its velocity (counted in :attr:`TaggerStats.extrapolated`; error then grows
as ``a_max dt^2 / 2``). A reading older than the stored history is tagged with
the oldest sample (counted in :attr:`TaggerStats.stale`). Readings that arrive
before the vehicle's local origin is known cannot be placed in the mission frame;
they are held for ``hold_timeout`` and then dropped (:attr:`TaggerStats.dropped`).

A reading stamped more than :data:`~ecfleet.fleet.gcs.timeline.JUMP_MS` from the stored
positions is off the vehicle's timeline (its clock jumped and the new timeline is not confirmed
yet, or the packet is forged): it waits up to :data:`~ecfleet.fleet.gcs.timeline.CANDIDATE_TTL`
for positions around it, else it is dropped (:attr:`TaggerStats.off_timeline`), never
extrapolated that far. A value that is not finite or lies outside the sensor's range (the
mission's ``[sensor] range``) is dropped at once (:attr:`TaggerStats.implausible`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ecfleet.fleet.gcs.state import VehicleState
from ecfleet.fleet.gcs.timeline import CANDIDATE_TTL, JUMP_MS
from ecfleet.fleet.mavlink.codec import Message
from ecfleet.fleet.mavlink.frames import LocalTransform
from ecfleet.records import Reading

__all__ = ["MAX_READING", "ReadingTagger", "TaggerStats"]

# Largest magnitude a field reading may have whatever the mission says; beyond it (or NaN, inf)
# the reading is refused. A mission's [sensor] range narrows it.
MAX_READING = 1.0e12


@dataclass
class TaggerStats:
    """Counters of one tagger: readings tagged, and the exceptional paths taken.

    ``implausible``: values not finite or outside the sensor range; ``off_timeline``: readings
    stamped off the vehicle's timeline (see the module docstring); both dropped.
    """

    tagged: int = 0
    held: int = 0
    extrapolated: int = 0
    stale: int = 0
    dropped: int = 0
    implausible: int = 0
    off_timeline: int = 0


@dataclass(slots=True)
class _Pending:
    time_boot_ms: int
    value: float
    name: str
    received: float


def _between(a: list[float], b: list[float], t: float) -> tuple[float, float, float]:
    """Position at ``t`` (ms) on the line between history rows ``a`` and ``b`` (``[t, x, y, z, ...]``)."""
    w = (t - a[0]) / (b[0] - a[0]) if b[0] > a[0] else 1.0
    return a[1] + w * (b[1] - a[1]), a[2] + w * (b[2] - a[2]), a[3] + w * (b[3] - a[3])


class ReadingTagger:
    """Turns one vehicle's NAMED_VALUE_FLOAT messages into mission-frame :class:`Reading` records.

    Parameters
    ----------
    state : VehicleState
        The vehicle's state; its position history and local transform are read.
    hold_timeout : float
        Controller seconds a reading may wait for a newer position before it is
        extrapolated (or, without a known origin, dropped).
    value_range : tuple of float
        ``(low, high)``: the values the sensor can report; any other is dropped and counted.
    """

    def __init__(
        self,
        state: VehicleState,
        hold_timeout: float = 0.25,
        value_range: tuple[float, float] = (-MAX_READING, MAX_READING),
    ) -> None:
        self.state = state
        self.hold_timeout = float(hold_timeout)
        self.low, self.high = (float(v) for v in value_range)
        self.stats = TaggerStats()
        self._pending: list[_Pending] = []

    @property
    def pending(self) -> int:
        """Readings waiting for a newer position."""
        return len(self._pending)

    def add(self, msg: Message, now: float) -> list[Reading]:
        """Accept one NAMED_VALUE_FLOAT received at ``now``; return the readings now taggable."""
        name = msg.name.rstrip("\x00") if isinstance(msg.name, str) else str(msg.name)
        if not self.low <= msg.value <= self.high:  # NaN fails both comparisons
            self.stats.implausible += 1  # one NaN or 1e11 must not reach the estimator
            return self.release(now)
        self._pending.append(_Pending(int(msg.time_boot_ms), float(msg.value), name, now))
        out = self.release(now)
        if self._pending and self._pending[-1].received == now:
            self.stats.held += 1
        return out

    def _older(self, samples: NDArray[np.float64], t: int) -> tuple[float, float, float]:
        """Local position at ``t`` (ms) before the two newest samples: interpolated, or the oldest."""
        n = len(samples)
        i = int(samples[:, 0].searchsorted(t, side="right"))
        if i == 0 or n == 1:  # older than the history (or one sample): its oldest sample
            x, y, z = samples[0, 1:4].tolist()
            self.stats.stale += t < samples[0, 0]
            return x, y, z
        return _between(samples[i - 1].tolist(), samples[min(i, n - 1)].tolist(), t)

    def release(self, now: float) -> list[Reading]:
        """Tag every pending reading that has a bracketing position or has waited too long.

        Call after each new position and periodically (the fleet's streaming loop does).
        """
        if not self._pending:
            return []
        history = self.state.history
        transform = self.state.transform
        hold = self.hold_timeout
        if transform is None or history.n == 0:
            keep = [p for p in self._pending if not p.received + hold < now]
            self.stats.dropped += len(self._pending) - len(keep)
            self._pending = keep
            return []
        oldest, newest = float(history.samples[0, 0]), float(history.samples[-1, 0])
        ready: list[_Pending] = []
        waiting: list[_Pending] = []
        for p in self._pending:  # tagged once a newer position is in, or once it waited too long
            if not oldest - JUMP_MS <= p.time_boot_ms <= newest + JUMP_MS:  # off the timeline
                if p.received + CANDIDATE_TTL < now:
                    self.stats.off_timeline += 1
                else:
                    waiting.append(p)
            elif p.received + hold < now or p.time_boot_ms <= newest:
                ready.append(p)
            else:
                waiting.append(p)
        self._pending = waiting
        return self._tag(ready, transform) if ready else []

    def _tag(self, ready: list[_Pending], transform: LocalTransform) -> list[Reading]:
        # A few readings per position sample: scalar arithmetic on the two bracketing rows
        # costs a fraction of the array calls (this runs in the reader, per reading). The
        # usual reading lies between the two newest samples: those are read once.
        samples = self.state.history.samples
        n = len(samples)
        last2 = samples[-2:].tolist()
        latest = last2[-1]
        vehicle = self.state.system_id
        out = []
        for p in ready:
            t = p.time_boot_ms
            if t > latest[0]:  # stalled position stream: extrapolate with the newest velocity
                dt = (t - latest[0]) * 1e-3
                x, y, z = (latest[k] + dt * latest[k + 3] for k in (1, 2, 3))
                self.stats.extrapolated += 1
            elif n >= 2 and last2[0][0] <= t:  # between the two newest samples
                x, y, z = _between(last2[0], last2[1], t)
            else:
                x, y, z = self._older(samples, t)
            north, east, down = transform.point_to_mission(x, y, z)
            out.append(Reading(vehicle, p.value, t, p.received, north, east, down, p.name))
        self.stats.tagged += len(ready)
        return out
