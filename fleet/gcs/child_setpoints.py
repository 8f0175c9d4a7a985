"""The setpoint stream sent from a child process (:mod:`~ecfleet.fleet.gcs.stream_process`) whenever it runs.

Until the child reports that it is ready, and if it ever ends or fails to start, the stream is
sent from the mission's process (:class:`~ecfleet.fleet.gcs.local_setpoints.LocalSetpoints`,
which therefore follows every target too); each change of hands is a fleet event.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable, Sequence

from ecfleet.fleet.gcs.config import FleetConfig, FleetObserver, FleetStats
from ecfleet.fleet.gcs.local_setpoints import LocalSetpoints
from ecfleet.fleet.gcs.scheduling import SCHEDULING_NAMES
from ecfleet.fleet.gcs.setpoint_driver import OFFBOARD_LOSS, count_send
from ecfleet.fleet.gcs.stream_process import (
    KEEPALIVE_INTERVAL,
    START_TIMEOUT,
    SetpointProcess,
    StreamSetup,
)
from ecfleet.fleet.gcs.waiters import Waiters
from ecfleet.fleet.mavlink.clock import ScaledClock, loop_time
from ecfleet.fleet.mavlink.frames import LocalTransform
from ecfleet.fleet.mavlink.transport import Address, DatagramLink, UdpLink
from ecfleet.fleet.mavlink.virtual_time import VirtualTimeLoop
from ecfleet.records import FleetEvent, Setpoint, Track

__all__ = ["ChildSetpoints"]

# ``route(vehicle)``: the index of the vehicle's endpoint and its address, None before discovery.
Route = Callable[[int], tuple[int, Address] | None]


class ChildSetpoints:
    """A :class:`~ecfleet.fleet.gcs.setpoint_driver.SetpointDriver` whose child process streams when it can.

    The child starts with :meth:`start` if the links are UDP and the event loop runs in real
    time (a child cannot follow a virtual clock); otherwise the stream stays in this process.

    Parameters
    ----------
    here : LocalSetpoints
        The stream from this process, which sends whenever the child does not.
    config : FleetConfig
        Rate, our ids, signing key, real-time priority of the child.
    clock : ScaledClock
        The controller clock.
    route : callable
        See :data:`Route`.
    waiters : Waiters
        Waits for the child's first report.
    stats : FleetStats
        Counts the setpoints the child reports sent.
    observer : FleetObserver
        Receives those setpoints and the child's events (guarded, see :class:`GuardedObserver`).

    Attributes
    ----------
    process : SetpointProcess or None
        The child while it streams or starts, else None.
    """

    def __init__(
        self,
        here: LocalSetpoints,
        config: FleetConfig,
        clock: ScaledClock,
        route: Route,
        waiters: Waiters,
        stats: FleetStats,
        observer: FleetObserver,
    ) -> None:
        self._here = here
        self.config = config
        self.clock = clock
        self._route = route
        self._waiters = waiters
        self._stats = stats
        self._observer = observer
        self.process: SetpointProcess | None = None
        # Per vehicle, the targets the child may still report sends of, by generation.
        self._generations: dict[int, dict[int, Setpoint | Track]] = {}
        self._sent = 0
        self._next_keepalive = -math.inf

    @property
    def period(self) -> float:
        return self._here.period

    @property
    def sent_elsewhere(self) -> int:
        return self._sent

    def start(self, boot: float, links: Sequence[DatagramLink]) -> None:
        self._here.start(boot, links)
        possible = (
            isinstance(self.clock, ScaledClock)
            and not isinstance(asyncio.get_running_loop(), VirtualTimeLoop)
            and all(isinstance(link, UdpLink) for link in links)
        )
        if not possible:
            return
        setup = StreamSetup(
            rate_hz=self.config.setpoint_rate_hz,
            speedup=self.clock.speedup,
            origin=self.clock.loop_time_at(0.0),
            boot=boot,
            system_id=self.config.system_id,
            component_id=self.config.component_id,
            signing_key=self.config.signing_key,
            realtime=self.config.realtime_stream,
        )
        sockets = [link.udp_socket for link in links if isinstance(link, UdpLink)]
        try:
            self.process = SetpointProcess(setup, sockets)
        except OSError as exc:  # no process or descriptor left: the stream stays here
            self._stream_here(f"could not start the setpoint stream process ({exc})")
            return
        asyncio.get_running_loop().add_reader(self.process.fileno(), self._on_reports)

    def set_target(self, setpoint: Setpoint, transform: LocalTransform, now: float) -> None:
        local = self._here.stream_target(setpoint, transform, now)
        # The vehicle's address is known (its origin came from it): the child streams to it.
        if self.process is not None and (route := self._route(setpoint.vehicle)) is not None:
            generation = self.process.set(setpoint, local, *route)
            self._generations.setdefault(setpoint.vehicle, {})[generation] = setpoint

    def set_track(self, track: Track, transform: LocalTransform, now: float) -> Track:
        track, local = self._here.stream_track(track, transform, now)
        if self.process is not None and (route := self._route(track.vehicle)) is not None:
            generation = self.process.set_track(track.end, local, *route)
            self._generations.setdefault(track.vehicle, {})[generation] = track
        return track

    def stop(self, vehicle: int) -> None:
        self._here.stop(vehicle)
        if self.process is not None:
            self.process.stop(vehicle)

    def started(self, vehicle: int) -> float | None:
        return self._here.started(vehicle)

    def tick(self, now: float) -> None:
        if self.process is not None and self.process.ready:
            return  # the child streams
        self._here.tick(now)

    def keep_alive(self) -> None:
        process = self.process
        if process is not None:
            real = loop_time()
            if real >= self._next_keepalive:
                process.keepalive()
                self._next_keepalive = real + KEEPALIVE_INTERVAL

    async def ready(self) -> None:
        """Wait until the child sends (or it is not used, or it failed to start).

        A child that has not started within :data:`START_TIMEOUT` real seconds is ended and
        the stream stays in this process, with a warning.
        """
        process = self.process
        if process is None or process.ready:
            return
        if not await self._waiters.wait_until(
            lambda: self.process is None or self.process.ready,
            START_TIMEOUT * self.clock.speedup,
        ):
            self._detach()
            await asyncio.to_thread(process.close, 0.0)
            self._stream_here(
                f"the setpoint stream process did not start within {START_TIMEOUT:g} s"
            )

    def stall_effect(self, gap: float) -> str:
        process = self.process
        if process is None or not process.ready:
            return OFFBOARD_LOSS
        patience = process.silence * self.clock.speedup
        if gap <= patience:
            return "the stream process kept sending setpoints"
        return (
            f"the stream process paused after {patience:g} s: vehicles fall back "
            "from OFFBOARD after 1 s without setpoints"
        )

    async def close(self) -> None:
        process = self._detach()
        if process is not None:
            await asyncio.to_thread(process.close)

    def _detach(self) -> SetpointProcess | None:
        """Stop reading the child's reports and forget it: the stream is sent from here again."""
        process, self.process = self.process, None
        if process is not None:
            asyncio.get_running_loop().remove_reader(process.fileno())
        return process

    def _stream_here(self, why: str) -> None:
        """The ``stream_process_ended`` warning: ``why``, and that this process streams now."""
        text = f"{why}; setpoints are sent from the mission's process from now on"
        self._observer.on_event(
            FleetEvent(self.clock.now(), "warning", "stream_process_ended", text)
        )

    def _on_reports(self) -> None:
        """Count and hand to the observer the setpoints the child reports sent."""
        process = self.process
        if process is None:
            return
        was_ready, was_scheduled, was_paused = process.ready, process.scheduling, process.pauses
        try:
            sends = process.receive()
        except (EOFError, OSError):
            self._detach()
            self._stream_here(f"the setpoint stream process ended (exit code {process.exitcode})")
            return
        if process.ready and not was_ready:
            self._event(
                "info",
                "stream_process",
                f"setpoints are sent by the stream process (pid {process.pid}, "
                f"{SCHEDULING_NAMES[process.scheduling]})",
            )
        if process.pauses != was_paused:
            self._event(
                "warning",
                "stream_paused",
                f"the stream process paused: this process was silent for more than "
                f"{process.silence:g} s (its event loop was blocked), so the vehicles' own "
                "offboard-loss failsafe could act",
            )
        if process.ready and was_ready and process.scheduling != was_scheduled:
            self._event(
                "warning",
                "stream_process",
                "the stream process left real-time priority (its ticks took more than half the "
                f"setpoint period): {SCHEDULING_NAMES[process.scheduling]} from now on",
            )
        for vehicle, generation, now, gap, late in sends:
            count_send(self._stats, gap, late)
            self._sent += 1
            self._observer.on_setpoint(now, self._reported(vehicle, generation, now), late)

    def _event(self, level: str, kind: str, text: str) -> None:
        self._observer.on_event(FleetEvent(self.clock.now(), level, kind, text))

    def _reported(self, vehicle: int, generation: int, now: float) -> Setpoint:
        """The setpoint ``generation`` sent at ``now``; older targets of ``vehicle`` are forgotten."""
        targets = self._generations[vehicle]
        if len(targets) > 1:
            for old in [g for g in targets if g < generation]:
                del targets[old]
        target = targets[generation]
        return target if isinstance(target, Setpoint) else target.sample(now)
