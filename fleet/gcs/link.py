"""The controller-side fleet link: UDP endpoints, per-vehicle state, commands and setpoint streams."""

from __future__ import annotations

import asyncio
import gc
import math
from collections.abc import Callable, Iterable, Sequence
from types import TracebackType

from ecfleet.errors import ParameterError
from ecfleet.fleet.gcs.child_setpoints import ChildSetpoints
from ecfleet.fleet.gcs.config import (
    FleetConfig,
    FleetObserver,
    FleetStats,
    NullObserver,
    VehicleEndpoint,
)
from ecfleet.fleet.gcs.endpoints import FleetEndpoints
from ecfleet.fleet.gcs.fence import FenceUploader, fence_items
from ecfleet.fleet.gcs.health import LinkHealth
from ecfleet.fleet.gcs.local_setpoints import LocalSetpoints
from ecfleet.fleet.gcs.observing import GuardedObserver
from ecfleet.fleet.gcs.session import FleetCommands
from ecfleet.fleet.gcs.setpoint_driver import SetpointDriver
from ecfleet.fleet.gcs.state import VehicleState
from ecfleet.fleet.gcs.ticks import TickLoop
from ecfleet.fleet.gcs.vehicles import Vehicles
from ecfleet.fleet.gcs.waiters import Waiters
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.codec import Message
from ecfleet.fleet.mavlink.frames import MissionFrame
from ecfleet.fleet.mavlink.transport import LinkFactory, UdpLink
from ecfleet.records import Reading, Setpoint, Telemetry, Track

__all__ = ["Fleet", "FleetConfig", "FleetObserver", "FleetStats", "NullObserver", "VehicleEndpoint"]


class Fleet:
    """Talks MAVLink to every vehicle of a fleet and presents them in one mission frame.

    Use as ``async with Fleet(config, clock) as fleet: ...``. Entering binds one
    link (UDP by default, see ``bind``) per distinct endpoint address and starts, in one task group, a
    reader per socket and the streaming loop (setpoints at
    ``config.setpoint_rate_hz``, our GCS heartbeat at 1 Hz, link-loss checks).
    All waits are bounded on the clock; failures raise
    :class:`~ecfleet.fleet.mavlink.errors.LinkTimeout` or
    :class:`~ecfleet.fleet.mavlink.errors.CommandRejected`.

    The link is a composition of parts, each in its own module: the endpoints
    (:class:`FleetEndpoints`), the vehicles' state (:class:`Vehicles`), the waits on it
    (:class:`Waiters`), the streaming tick (:class:`TickLoop`), the setpoint stream (a
    :class:`SetpointDriver`, :attr:`setpoints`), the counters and warnings (:class:`LinkHealth`,
    :attr:`health`) and the command verbs (:class:`FleetCommands`, :attr:`commands`, also
    callable on the fleet itself).

    Parameters
    ----------
    config : FleetConfig
        Endpoints, mission origin, timeouts.
    clock : ScaledClock
        Controller clock shared with whatever sets the pace (simulator speed-up).
    observer : FleetObserver, optional
        Receives telemetry, setpoints, commands, events and readings.
    bind : LinkFactory, optional
        Opens every link the fleet listens on (default :meth:`UdpLink.bind`; e.g.
        :meth:`~ecfleet.fleet.mavlink.memnet.MemoryNetwork.bind` in tests).
    stream_process : bool, optional
        Send the setpoint stream from a child process
        (:mod:`~ecfleet.fleet.gcs.stream_process`) through the links' own sockets. None
        (default): whenever it can, that is on UDP links under a real-time event loop; False:
        always from this process. Until the child is running, and if it ever ends, the stream
        is sent from this process.
    """

    def __init__(
        self,
        config: FleetConfig,
        clock: ScaledClock,
        observer: FleetObserver | None = None,
        *,
        bind: LinkFactory | None = None,
        stream_process: bool | None = None,
    ) -> None:
        if not isinstance(config, FleetConfig):
            raise ParameterError("config", "Fleet", "a FleetConfig", config)
        self.config = config
        self.clock = clock
        self.observer: FleetObserver = observer if observer is not None else NullObserver()
        self.frame = MissionFrame(config.origin)
        self.vehicle_ids: list[int] = [v.system_id for v in config.vehicles]
        stats = FleetStats()
        self._observe = GuardedObserver(self.observer, stats)
        self._waiters = Waiters(clock)
        self._links = FleetEndpoints(
            config, clock, bind if bind is not None else UdpLink.bind, self._observe.on_event
        )
        self._vehicles = Vehicles(
            self.vehicle_ids,
            self.frame,
            clock,
            config.reading_range,
            config.loss_timeout(clock.speedup),
            self._observe,
            self._waiters,
        )
        self._vehicles.listen(self._links)
        self.health = LinkHealth(
            stats, self._observe.on_event, self._links, self._vehicles, config.reading_range
        )
        here = LocalSetpoints(
            clock, config.setpoint_rate_hz, self._links.send, stats, self._observe
        )
        self.setpoints: SetpointDriver = (
            here
            if stream_process is False
            else ChildSetpoints(
                here, config, clock, self._links.route, self._waiters, stats, self._observe
            )
        )
        self.commands = FleetCommands(self, self._links, self.setpoints, self._observe.on_command)
        self.fences = FenceUploader(clock, self._links.send, self._links.subscribe)
        self._ticks = TickLoop(clock, config.setpoint_rate_hz, self._tick)
        self._tasks: asyncio.TaskGroup | None = None
        self._t0 = 0.0

    # ------------------------------------------------------------- lifecycle
    async def __aenter__(self) -> Fleet:
        await self._links.open(on_turn=self._ticks.tick_if_due)
        self._t0 = self.clock.now()
        self._ticks.hurry_threads()
        # Everything allocated so far (modules, the mission model) is never garbage: keep the
        # cyclic collector off it, so its full passes do not stall the streaming loop.
        gc.collect()
        gc.freeze()
        self.setpoints.start(self._t0, self._links.links)
        self._tasks = asyncio.TaskGroup()
        await self._tasks.__aenter__()
        for endpoint in self._links.endpoints:
            self._tasks.create_task(endpoint.run())
        self._ticks.start(self._tasks)
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._ticks.cancel()
        await self.setpoints.close()
        self._links.close()  # readers return on ConnectionError
        self._waiters.cancel()
        if self._tasks is not None:
            tasks, self._tasks = self._tasks, None
            try:
                await tasks.__aexit__(exc_type, exc, tb)
            finally:
                self._ticks.restore_threads()

    def _tick(self, now: float, gap: float) -> None:
        """One streaming tick (see :class:`TickLoop`): setpoints, heartbeats, link checks, waiters."""
        self.health.check_tick(gap, now, self.setpoints.stall_effect)
        self.setpoints.tick(now)
        if self._ticks.heartbeat_due(now):
            self.health.stats.heartbeats_sent += self._links.heartbeat()
            self.commands.ask_again(now)
        self._vehicles.housekeeping(now, self.health.listening_since)
        self.health.update(now, now - self._t0, self.setpoints.sent_elsewhere)
        self.setpoints.keep_alive()
        self._waiters.wake_if_changed()

    # ------------------------------------------------------------- queries
    @property
    def stats(self) -> FleetStats:
        """The link's counters, summed up at each streaming tick."""
        return self.health.stats

    def telemetry(self, vehicle: int) -> Telemetry | None:
        """Latest snapshot of ``vehicle`` in the mission frame, or None before position and origin are known.

        A vehicle with a position newer than its snapshot is built together with every other
        such vehicle (and those snapshots are emitted, as at a streaming tick): a mission polling
        200 vehicles then pays for one batch, not 200 single conversions.
        """
        return self._vehicles.telemetry(vehicle)

    def is_lost(self, vehicle: int) -> bool:
        """True while ``vehicle`` has sent no heartbeat for :meth:`FleetConfig.loss_timeout`."""
        return self._vehicles.state(vehicle).lost

    @property
    def lost(self) -> set[int]:
        """System ids of the vehicles currently lost."""
        return self._vehicles.lost

    def state(self, vehicle: int) -> VehicleState:
        """The raw per-vehicle state (mode, armed, landed state, home, origin, history)."""
        return self._vehicles.state(vehicle)

    def subscribe(
        self,
        vehicle: int,
        msg_type: str | None,
        handler: Callable[[Message, float], None],
    ) -> None:
        """Tap raw messages: ``handler(msg, now)`` for each ``msg_type`` (None: all) from ``vehicle``.

        Handlers run in the reader task after the link's own processing and must not block.
        """
        self._vehicles.state(vehicle)
        self._links.subscribe(vehicle, msg_type, handler)

    def drain_readings(self) -> list[Reading]:
        """All telemetry-tagged readings since the previous call, in arrival order."""
        return self._vehicles.drain_readings()

    def signing_hint(self) -> str:
        """Why a link may hear nothing or be ignored (:meth:`LinkHealth.signing_hint`)."""
        return self.health.signing_hint()

    async def wait_until(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Wait until ``predicate()`` holds; False if ``timeout`` clock seconds pass first.

        The predicate is re-checked at the streaming tick after any message updated vehicle
        state (one setpoint period, 50 ms at 20 Hz) and at least every 0.25 s, so it can read
        :meth:`telemetry` or :meth:`state`.
        """
        return await self._waiters.wait_until(predicate, timeout)

    # ------------------------------------------------------------- streaming
    def set_target(self, setpoint: Setpoint) -> None:
        """Stream ``setpoint`` to its vehicle (non-blocking) until changed or hold/land/rtl.

        Raises
        ------
        ProtocolViolation
            If the vehicle's local origin is not known yet (see :meth:`wait_connected`).
        """
        state = self._vehicles.state(setpoint.vehicle)
        for name in ("north", "east", "down"):
            if not math.isfinite(getattr(setpoint, name)):
                raise ParameterError(name, "Setpoint", "a finite float", getattr(setpoint, name))
        self.setpoints.set_target(setpoint, state.known_transform(), self.clock.now())

    def set_track(self, track: Track) -> Track:
        """Stream ``track`` to its vehicle (non-blocking): each tick sends its sample, then its end.

        Positions and velocities are checked finite and converted to the vehicle's local NED
        once, here. Returns the track with the id the records of its samples carry.

        Raises
        ------
        ProtocolViolation
            If the vehicle's local origin is not known yet (see :meth:`wait_connected`).
        """
        state = self._vehicles.state(track.vehicle)
        if not all(math.isfinite(x) for p in track.points for x in p) or not all(
            math.isfinite(t) for t in track.times
        ):
            raise ParameterError("points", "Track", "finite floats", "a non-finite value")
        return self.setpoints.set_track(track, state.known_transform(), self.clock.now())

    # ------------------------------------------------------------- commands
    async def wait_connected(self, timeout: float, vehicles: Iterable[int] | None = None) -> None:
        """Pre-flight wait for heartbeat, position, home and origin (:meth:`FleetCommands.wait_connected`)."""
        await self.commands.wait_connected(timeout, vehicles)

    async def configure_telemetry(self, vehicle: int) -> list[str]:
        """Ask ``vehicle`` for the telemetry the link reads (:meth:`FleetCommands.configure_telemetry`)."""
        return await self.commands.configure_telemetry(vehicle)

    async def arm(self, vehicle: int) -> None:
        """Arm ``vehicle`` (:meth:`FleetCommands.arm`)."""
        await self.commands.arm(vehicle)

    async def disarm(self, vehicle: int, force: bool = False) -> None:
        """Disarm ``vehicle`` (:meth:`FleetCommands.disarm`)."""
        await self.commands.disarm(vehicle, force)

    async def takeoff(self, vehicle: int, altitude: float) -> None:
        """Take off to ``altitude`` metres above home (:meth:`FleetCommands.takeoff`)."""
        await self.commands.takeoff(vehicle, altitude)

    async def start_offboard(self, setpoint: Setpoint) -> None:
        """Stream ``setpoint``, then switch to OFFBOARD (:meth:`FleetCommands.start_offboard`)."""
        await self.commands.start_offboard(setpoint)

    async def hold(self, vehicle: int) -> None:
        """Switch ``vehicle`` to HOLD and stop its stream (:meth:`FleetCommands.hold`)."""
        await self.commands.hold(vehicle)

    async def land(self, vehicle: int) -> None:
        """Land ``vehicle`` and stop its stream (:meth:`FleetCommands.land`)."""
        await self.commands.land(vehicle)

    async def rtl(self, vehicle: int) -> None:
        """Return ``vehicle`` to launch and stop its stream (:meth:`FleetCommands.rtl`)."""
        await self.commands.rtl(vehicle)

    async def upload_fence(
        self,
        vehicle: int,
        vertices: Sequence[tuple[float, float]],
        exclusions: Sequence[Sequence[tuple[float, float]]] = (),
    ) -> int:
        """Upload an inclusion polygon and exclusion polygons as ``vehicle``'s geofence.

        ``vertices`` (and each exclusion polygon's) are ``(latitude, longitude)`` degrees
        (:func:`~ecfleet.fleet.gcs.fence.fence_items`, :class:`FenceUploader`; raises
        :class:`~ecfleet.fleet.mavlink.errors.LinkTimeout` when the vehicle does not answer).
        Returns the MAV_MISSION_RESULT.
        """
        return await self.fences.upload(vehicle, fence_items(vehicle, vertices, exclusions))
