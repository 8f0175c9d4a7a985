"""The setpoint stream sent from the mission's own process, at each streaming tick."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

from ecfleet.fleet.gcs.commands import SendFn
from ecfleet.fleet.gcs.config import FleetObserver, FleetStats
from ecfleet.fleet.gcs.setpoint_driver import OFFBOARD_LOSS, count_send
from ecfleet.fleet.gcs.streaming import LocalTrack, SetpointStreams, local_track, setpoint_message
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.frames import LocalTransform
from ecfleet.fleet.mavlink.transport import DatagramLink
from ecfleet.records import Setpoint, Track

__all__ = ["LocalSetpoints"]


class LocalSetpoints:
    """A :class:`~ecfleet.fleet.gcs.setpoint_driver.SetpointDriver` that sends through the fleet's endpoints.

    Parameters
    ----------
    clock : ScaledClock
        The controller clock (``time_boot_ms`` of the setpoints).
    rate_hz : float
        Setpoint rate, clock Hz.
    send : callable
        ``send(vehicle, msg) -> bool`` on the vehicle's endpoint.
    stats : FleetStats
        Counts the setpoints sent.
    observer : FleetObserver
        Receives each setpoint sent (guarded, see :class:`GuardedObserver`).
    """

    def __init__(
        self,
        clock: ScaledClock,
        rate_hz: float,
        send: SendFn,
        stats: FleetStats,
        observer: FleetObserver,
    ) -> None:
        self.clock = clock
        self.streams = SetpointStreams(rate_hz)
        self._send = send
        self._stats = stats
        self._observer = observer
        self._boot = 0.0
        self._tracks = 0  # tracks set so far (their ids)

    @property
    def period(self) -> float:
        return self.streams.period

    @property
    def sent_elsewhere(self) -> int:
        return 0

    def start(self, boot: float, links: Sequence[DatagramLink]) -> None:
        self._boot = boot

    def stream_target(
        self, setpoint: Setpoint, transform: LocalTransform, now: float
    ) -> tuple[float, float, float]:
        """:meth:`set_target`, returning the target in the vehicle's local NED frame (m)."""
        return self.streams.set(setpoint, transform, now)

    def stream_track(
        self, track: Track, transform: LocalTransform, now: float
    ) -> tuple[Track, LocalTrack]:
        """:meth:`set_track`, returning the numbered track and the same in local NED."""
        self._tracks += 1
        track = replace(track, ident=self._tracks)
        local = local_track(track, transform)
        self.streams.set_track(track.end, local, now, track)
        return track, local

    def set_target(self, setpoint: Setpoint, transform: LocalTransform, now: float) -> None:
        self.stream_target(setpoint, transform, now)

    def set_track(self, track: Track, transform: LocalTransform, now: float) -> Track:
        return self.stream_track(track, transform, now)[0]

    def stop(self, vehicle: int) -> None:
        self.streams.stop(vehicle)

    def started(self, vehicle: int) -> float | None:
        return self.streams.started(vehicle)

    def tick(self, now: float) -> None:
        ms = int((self.clock.now() - self._boot) * 1000.0)
        for due in self.streams.due(now):
            vehicle = due.setpoint.vehicle
            self._send(vehicle, setpoint_message(ms, vehicle, due.local, velocity=due.velocity))
            count_send(self._stats, due.gap, due.late)
            self._observer.on_setpoint(now, due.record(), due.late)

    def keep_alive(self) -> None:
        pass

    async def ready(self) -> None:
        pass

    def stall_effect(self, gap: float) -> str:
        return OFFBOARD_LOSS

    async def close(self) -> None:
        pass
