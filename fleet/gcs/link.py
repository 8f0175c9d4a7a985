"""The controller-side fleet link: UDP endpoints, per-vehicle state, commands and setpoint streams."""

from __future__ import annotations

import asyncio
import gc
import logging
import math
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from types import TracebackType

from ecfleet.errors import ParameterError
from ecfleet.fleet.gcs.commands import CommandSender
from ecfleet.fleet.gcs.config import (
    FleetConfig,
    FleetObserver,
    FleetStats,
    NullObserver,
    VehicleEndpoint,
)
from ecfleet.fleet.gcs.drops import (
    DropReport,
    implausible_counts,
    implausible_text,
    signing_text,
)
from ecfleet.fleet.gcs.peers import DROP_REASONS
from ecfleet.fleet.gcs.readings import ReadingTagger
from ecfleet.fleet.gcs.router import Endpoint, Router
from ecfleet.fleet.gcs.scheduling import SCHEDULING_NAMES
from ecfleet.fleet.gcs.session import FleetCommands
from ecfleet.fleet.gcs.state import STATE_MESSAGES, VehicleState
from ecfleet.fleet.gcs.stream_process import (
    KEEPALIVE_INTERVAL,
    START_TIMEOUT,
    SetpointProcess,
    StreamSetup,
)
from ecfleet.fleet.gcs.streaming import SetpointStreams, local_track, setpoint_message
from ecfleet.fleet.gcs.telemetry import TelemetryBuilder
from ecfleet.fleet.mavlink.clock import ScaledClock, loop_time
from ecfleet.fleet.mavlink.codec import Message, mavlink
from ecfleet.fleet.mavlink.errors import HostUnavailable, ProtocolViolation
from ecfleet.fleet.mavlink.frames import MissionFrame
from ecfleet.fleet.mavlink.signing import MessageSigning
from ecfleet.fleet.mavlink.transport import LinkFactory, UdpLink
from ecfleet.fleet.mavlink.virtual_time import VirtualTimeLoop
from ecfleet.records import FleetEvent, Reading, Setpoint, Telemetry, Track

__all__ = ["Fleet", "FleetConfig", "FleetObserver", "FleetStats", "NullObserver", "VehicleEndpoint"]

log = logging.getLogger(__name__)

# A streaming tick later than this (clock s) after the previous one is a stall: half of PX4's
# 1 s offboard-loss timeout. Stall events are rate-limited.
STALL_GAP = 0.5
STALL_EVENT_INTERVAL = 5.0
# Whenever the loop blocks in a socket call, another thread of the process (the live view's
# publisher, an executor thread waiting on the EC worker, a caller's own) may take the GIL and
# keep it for the interpreter's switch interval (5 ms by default, longer than a setpoint period
# at speed-up 20): while the fleet runs, the interval is a tenth of a setpoint period in real
# seconds, at most 1 ms.
MAX_SWITCH_INTERVAL = 1e-3


class Fleet(FleetCommands):
    """Talks MAVLink to every vehicle of a fleet and presents them in one mission frame.

    Use as ``async with Fleet(config, clock) as fleet: ...``. Entering binds one
    link (UDP by default, see ``bind``) per distinct endpoint address and starts, in one task group, a
    reader per socket and the streaming loop (setpoints at
    ``config.setpoint_rate_hz``, our GCS heartbeat at 1 Hz, link-loss checks).
    All waits are bounded on the clock; failures raise
    :class:`~ecfleet.fleet.mavlink.errors.LinkTimeout` or
    :class:`~ecfleet.fleet.mavlink.errors.CommandRejected`.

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
        self.stats = FleetStats()
        self._bind: LinkFactory = bind if bind is not None else UdpLink.bind
        self._loss_timeout = config.loss_timeout(clock.speedup)
        self._states = {v: VehicleState(v, self.frame) for v in self.vehicle_ids}
        self._taggers = {
            v: ReadingTagger(s, value_range=config.reading_range) for v, s in self._states.items()
        }
        self._telemetry = TelemetryBuilder(self.frame)
        self._streams = SetpointStreams(config.setpoint_rate_hz)
        self._router = Router()
        self._endpoints: list[Endpoint] = []
        self._endpoint_of: dict[int, Endpoint] = {}
        self._endpoint_index: dict[int, int] = {}
        self._commands = CommandSender(
            clock,
            self._send,
            config.system_id,
            config.component_id,
            config.command_timeout,
            config.command_retries,
            on_record=lambda r: self._emit(self.observer.on_command, r),
        )
        self._readings: list[Reading] = []
        # Insertion-ordered (a dict, not a set), so waiters wake in the same order on every run.
        self._waiters: dict[asyncio.Future[None], None] = {}
        # Vehicle state changed since the waiters last woke: they wake once per streaming tick,
        # not per message (200 vehicles' telemetry times 200 waiting vehicles is 10^6 wake-ups/s).
        self._state_changed = False
        self._tasks: asyncio.TaskGroup | None = None
        self._loop_task: asyncio.Task[None] | None = None
        self._t0 = 0.0
        self._last_stall_event = -math.inf
        self._period = 1.0 / config.setpoint_rate_hz
        self._next_tick = math.inf  # the streaming loop starts the ticks
        self._last_tick = self._next_heartbeat = 0.0
        # Signing timestamps are UTC wall-clock time, whatever the clock's speed-up.
        self._signing = (
            MessageSigning(config.signing_key, time.time) if config.signing_key else None
        )
        self._signing_report = DropReport("signing_drops", signing_text)
        self._implausible_report = DropReport(
            "implausible_packets", implausible_text(config.reading_range)
        )
        self._listening_since = -math.inf
        self._switch_interval = sys.getswitchinterval()
        self._want_process = stream_process
        self._process: SetpointProcess | None = None
        # Per vehicle, the targets the child may still report sends of, by generation.
        self._generations: dict[int, dict[int, Setpoint | Track]] = {}
        self._tracks = 0  # tracks set so far (their ids)
        self._process_sent = 0
        self._next_keepalive = -math.inf
        self._subscribe()

    # ------------------------------------------------------------- lifecycle
    def _subscribe(self) -> None:
        for v, state in self._states.items():
            for msg_type in STATE_MESSAGES:
                self._router.subscribe(v, msg_type, self._state_handler(state))
            self._router.subscribe(v, "NAMED_VALUE_FLOAT", self._reading_handler(self._taggers[v]))
            self._router.subscribe(v, "COMMAND_ACK", self._commands.handle_ack)

    async def __aenter__(self) -> Fleet:
        addresses: dict[tuple[str, int], list[int]] = {}
        for v in self.config.vehicles:
            addresses.setdefault((v.host, v.port), []).append(v.system_id)
        try:
            for index, ((host, port), ids) in enumerate(addresses.items()):
                try:
                    link = await self._bind(host, port)
                except HostUnavailable as exc:
                    raise HostUnavailable(exc.host, exc.problem, "vehicles.host") from None
                endpoint = Endpoint(
                    link,
                    self._router,
                    self.clock,
                    self.config.system_id,
                    self.config.component_id,
                    ids,
                    on_event=lambda event: self._emit(self.observer.on_event, event),
                    signing=self._signing.link(index % 256) if self._signing else None,
                    on_turn=self._tick_if_due,
                )
                self._endpoints.append(endpoint)
                self._endpoint_of.update(dict.fromkeys(ids, endpoint))
                self._endpoint_index.update(dict.fromkeys(ids, index))
        except BaseException:
            self._close_links()
            raise
        self._t0 = self.clock.now()
        self._switch_interval = sys.getswitchinterval()
        period = self.clock.real_seconds(1.0 / self.config.setpoint_rate_hz)
        sys.setswitchinterval(min(self._switch_interval, MAX_SWITCH_INTERVAL, period / 10))
        # Everything allocated so far (modules, the mission model) is never garbage: keep the
        # cyclic collector off it, so its full passes do not stall the streaming loop.
        gc.collect()
        gc.freeze()
        self._start_stream_process()
        self._tasks = asyncio.TaskGroup()
        await self._tasks.__aenter__()
        for endpoint in self._endpoints:
            self._tasks.create_task(endpoint.run())
        self._loop_task = self._tasks.create_task(self._stream_loop())
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._loop_task is not None:
            self._loop_task.cancel()
        await self._end_stream_process()
        self._close_links()  # readers return on ConnectionError
        for fut in self._waiters:
            if not fut.done():
                fut.cancel()
        if self._tasks is not None:
            tasks, self._tasks = self._tasks, None
            try:
                await tasks.__aexit__(exc_type, exc, tb)
            finally:
                sys.setswitchinterval(self._switch_interval)

    def _close_links(self) -> None:
        for endpoint in self._endpoints:
            endpoint.link.close()

    def _start_stream_process(self) -> None:
        """Start the setpoint stream's child process if asked and possible (see ``stream_process``)."""
        links = [e.link for e in self._endpoints]
        possible = (
            isinstance(self.clock, ScaledClock)
            and not isinstance(asyncio.get_running_loop(), VirtualTimeLoop)
            and all(isinstance(link, UdpLink) for link in links)
        )
        if self._want_process is False or not possible:
            return
        assert isinstance(self.clock, ScaledClock)
        setup = StreamSetup(
            rate_hz=self.config.setpoint_rate_hz,
            speedup=self.clock.speedup,
            origin=self.clock.loop_time_at(0.0),
            boot=self._t0,
            system_id=self.config.system_id,
            component_id=self.config.component_id,
            signing_key=self.config.signing_key,
            realtime=self.config.realtime_stream,
        )
        sockets = [link.udp_socket for link in links if isinstance(link, UdpLink)]
        try:
            self._process = SetpointProcess(setup, sockets)
        except OSError as exc:  # no process or descriptor left: the stream stays here
            self._stream_here(f"could not start the setpoint stream process ({exc})")
            return
        asyncio.get_running_loop().add_reader(self._process.fileno(), self._on_stream_reports)

    def _detach_stream_process(self) -> SetpointProcess | None:
        """Stop reading the child's reports and forget it: the stream is sent from here again."""
        process, self._process = self._process, None
        if process is not None:
            asyncio.get_running_loop().remove_reader(process.fileno())
        return process

    def _stream_here(self, why: str) -> None:
        """The ``stream_process_ended`` warning: ``why``, and that this process streams now."""
        text = f"{why}; setpoints are sent from the mission's process from now on"
        self._emit(
            self.observer.on_event,
            FleetEvent(self.clock.now(), "warning", "stream_process_ended", text),
        )

    async def _end_stream_process(self) -> None:
        process = self._detach_stream_process()
        if process is not None:
            await asyncio.to_thread(process.close)

    def _on_stream_reports(self) -> None:
        """Count and hand to the observer the setpoints the child reports sent."""
        process = self._process
        if process is None:
            return
        was_ready, was_scheduled, was_paused = process.ready, process.scheduling, process.pauses
        try:
            sends = process.receive()
        except (EOFError, OSError):
            self._detach_stream_process()
            self._stream_here(f"the setpoint stream process ended (exit code {process.exitcode})")
            return
        if process.ready and not was_ready:
            text = (
                f"setpoints are sent by the stream process (pid {process.pid}, "
                f"{SCHEDULING_NAMES[process.scheduling]})"
            )
            self._emit(
                self.observer.on_event,
                FleetEvent(self.clock.now(), "info", "stream_process", text),
            )
        if process.pauses != was_paused:
            text = (
                f"the stream process paused: this process was silent for more than "
                f"{process.silence:g} s (its event loop was blocked), so the vehicles' own "
                "offboard-loss failsafe could act"
            )
            self._emit(
                self.observer.on_event,
                FleetEvent(self.clock.now(), "warning", "stream_paused", text),
            )
        if process.ready and was_ready and process.scheduling != was_scheduled:
            text = (
                "the stream process left real-time priority (its ticks took more than half the "
                f"setpoint period): {SCHEDULING_NAMES[process.scheduling]} from now on"
            )
            self._emit(
                self.observer.on_event,
                FleetEvent(self.clock.now(), "warning", "stream_process", text),
            )
        s = self.stats
        for vehicle, generation, now, gap, late in sends:
            s.setpoints_sent += 1
            self._process_sent += 1
            if late:
                s.late_setpoints += 1
            if gap == gap:  # not NaN: the stream's first send has no gap
                s.max_send_gap = max(s.max_send_gap, gap)
            self._emit(
                self.observer.on_setpoint, now, self._reported(vehicle, generation, now), late
            )

    def _reported(self, vehicle: int, generation: int, now: float) -> Setpoint:
        """The setpoint ``generation`` sent at ``now``; older targets of ``vehicle`` are forgotten."""
        targets = self._generations[vehicle]
        if len(targets) > 1:
            for old in [g for g in targets if g < generation]:
                del targets[old]
        target = targets[generation]
        return target if isinstance(target, Setpoint) else target.sample(now)

    # ------------------------------------------------------------- inbound
    def _state_handler(self, state: VehicleState) -> Callable[[Message, float], None]:
        tagger = self._taggers[state.system_id]

        def handle(msg: Message, now: float) -> None:
            for event in state.feed(msg, now):
                self._emit(self.observer.on_event, event)
            if msg.get_type() == "LOCAL_POSITION_NED":
                self._telemetry.mark(state.system_id)
                self._deliver(tagger.release(now))
            self._state_changed = True

        return handle

    def _reading_handler(self, tagger: ReadingTagger) -> Callable[[Message, float], None]:
        def handle(msg: Message, now: float) -> None:
            self._deliver(tagger.add(msg, now))

        return handle

    def _deliver(self, readings: list[Reading]) -> None:
        for r in readings:
            self._readings.append(r)
            self._emit(self.observer.on_reading, r)

    def _emit(self, method: Callable[..., None], *args: object) -> None:
        try:
            method(*args)
        except (
            Exception
        ):  # observer code must not break the link: log it with its traceback, count it
            self.stats.observer_errors += 1
            log.exception("fleet observer %s failed", getattr(method, "__name__", method))

    def _notify(self) -> None:
        for fut in self._waiters:
            if not fut.done():
                fut.set_result(None)

    # ------------------------------------------------------------- outbound
    def _send(self, vehicle: int, msg: Message) -> bool:
        return self._endpoint_of[vehicle].send(vehicle, msg)

    def _time_boot_ms(self) -> int:
        return int((self.clock.now() - self._t0) * 1000.0)

    async def _stream_loop(self) -> None:
        """Tick at the setpoint rate; the endpoints also tick it between datagrams (:meth:`_tick_if_due`).

        Under load the event loop's queue holds a turn of every endpoint (200 at 200 vehicles)
        ahead of this task's wake-up; a tick taken by whichever code runs when it is due keeps
        the stream on time whatever that queue holds.
        """
        self._next_tick = self._last_tick = self._next_heartbeat = self.clock.now()
        while True:
            self._tick_if_due()
            await self.clock.sleep_until(self._next_tick)

    def _tick_if_due(self) -> None:
        """One streaming tick if its time has come: setpoints, heartbeats, link checks, waiters."""
        now = self.clock.now()
        if now < self._next_tick:
            return
        if self._check_stall(now - self._last_tick, now):
            self._listening_since = now
        self._last_tick = now
        self._send_setpoints(now)
        if now >= self._next_heartbeat:
            self._send_heartbeats()
            self._next_heartbeat = now + 1.0
        self._housekeeping(now)
        process = self._process
        if process is not None:
            real = loop_time()
            if real >= self._next_keepalive:
                process.keepalive()
                self._next_keepalive = real + KEEPALIVE_INTERVAL
        if self._state_changed:
            self._state_changed = False
            self._notify()
        # Never burst to catch up after a stall: the next tick is one period from the later of both.
        self._next_tick = max(self._next_tick + self._period, self.clock.now())

    def _check_stall(self, gap: float, now: float) -> bool:
        """Count a tick that came ``gap`` s after the previous one; True if the loop was stalled.

        After a stall the datagrams that arrived meanwhile are still queued unread, so
        heartbeat silence is counted again from the end of the stall (ours is not the vehicle's).
        """
        self.stats.max_loop_gap = max(self.stats.max_loop_gap, gap)
        if gap <= STALL_GAP:
            return False
        self.stats.loop_stalls += 1
        if now - self._last_stall_event >= STALL_EVENT_INTERVAL:
            self._last_stall_event = now
            process = self._process
            if process is not None and process.ready:
                patience = process.silence * self.clock.speedup
                effect = (
                    "the stream process kept sending setpoints"
                    if gap <= patience
                    else f"the stream process paused after {patience:g} s: vehicles fall back "
                    "from OFFBOARD after 1 s without setpoints"
                )
            else:
                effect = "vehicles fall back from OFFBOARD after 1 s without setpoints"
            text = f"fleet link loop stalled for {gap:.2f} s (the event loop was blocked; {effect})"
            self._emit(self.observer.on_event, FleetEvent(now, "warning", "link_stall", text))
        return True

    def _send_setpoints(self, now: float) -> None:
        if self._process is not None and self._process.ready:
            return  # the child streams
        ms = self._time_boot_ms()
        for due in self._streams.due(now):
            vehicle = due.setpoint.vehicle
            self._send(vehicle, setpoint_message(ms, vehicle, due.local, velocity=due.velocity))
            self.stats.setpoints_sent += 1
            if due.late:
                self.stats.late_setpoints += 1
            if not math.isnan(due.gap):
                self.stats.max_send_gap = max(self.stats.max_send_gap, due.gap)
            self._emit(self.observer.on_setpoint, now, due.record(), due.late)

    def _send_heartbeats(self) -> None:
        msg = mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
        )
        for endpoint in self._endpoints:
            self.stats.heartbeats_sent += endpoint.broadcast(msg)

    def _housekeeping(self, now: float) -> None:
        for v, state in self._states.items():
            event = state.check_link(now, self._loss_timeout, self._listening_since)
            if event is not None:
                self._emit(self.observer.on_event, event)
                self._notify()
            self._deliver(self._taggers[v].release(now))
        self._flush_telemetry(now)
        s = self.stats
        s.elapsed = now - self._t0
        s.messages_in = sum(e.messages_in for e in self._endpoints)
        s.messages_out = self._process_sent + sum(e.messages_out for e in self._endpoints)
        s.bad_frames = sum(e.bad_frames for e in self._endpoints)
        s.ignored = sum(e.ignored for e in self._endpoints)
        s.dropped = {
            reason: sum(e.peers.drops[reason] for e in self._endpoints) for reason in DROP_REASONS
        }
        s.messages_in_by_vehicle = {v: st.messages_in for v, st in self._states.items()}
        implausible = implausible_counts(self._states, self._taggers)
        s.dropped |= implausible
        reports = [self._implausible_report.check(implausible, now)]
        if self._signing is not None:
            s.dropped |= self._signing.stats.drops
            reports.append(self._signing_report.check(self._signing.stats.drops, now))
        for event in reports:
            if event is not None:
                self._emit(self.observer.on_event, event)

    # ------------------------------------------------------------- queries
    def _state(self, vehicle: int) -> VehicleState:
        try:
            return self._states[vehicle]
        except KeyError:
            raise ParameterError(
                "vehicle", "Fleet", f"one of {self.vehicle_ids}", vehicle
            ) from None

    def _flush_telemetry(self, now: float) -> None:
        """Build (in one vectorised call) and emit the snapshots of every vehicle with a new position."""
        for snapshot in self._telemetry.flush(self._states, now):
            self._emit(self.observer.on_telemetry, snapshot)

    def telemetry(self, vehicle: int) -> Telemetry | None:
        """Latest snapshot of ``vehicle`` in the mission frame, or None before position and origin are known.

        A vehicle with a position newer than its snapshot is built together with every other
        such vehicle (and those snapshots are emitted, as at a streaming tick): a mission polling
        200 vehicles then pays for one batch, not 200 single conversions.
        """
        state = self._state(vehicle)
        now = self.clock.now()
        if self._telemetry.marked(vehicle):
            self._flush_telemetry(now)
        return self._telemetry.snapshot(state, now)

    def is_lost(self, vehicle: int) -> bool:
        """True while ``vehicle`` has sent no heartbeat for :meth:`FleetConfig.loss_timeout`."""
        return self._state(vehicle).lost

    @property
    def lost(self) -> set[int]:
        """System ids of the vehicles currently lost."""
        return {v for v, s in self._states.items() if s.lost}

    def state(self, vehicle: int) -> VehicleState:
        """The raw per-vehicle state (mode, armed, landed state, home, origin, history)."""
        return self._state(vehicle)

    def subscribe(
        self,
        vehicle: int,
        msg_type: str | None,
        handler: Callable[[Message, float], None],
    ) -> None:
        """Tap raw messages: ``handler(msg, now)`` for each ``msg_type`` (None: all) from ``vehicle``.

        Handlers run in the reader task after the link's own processing and must not block.
        """
        self._state(vehicle)
        self._router.subscribe(vehicle, msg_type, handler)

    def drain_readings(self) -> list[Reading]:
        """All telemetry-tagged readings since the previous call, in arrival order."""
        out, self._readings = self._readings, []
        return out

    # ------------------------------------------------------------- waiting
    async def wait_until(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Wait until ``predicate()`` holds; False if ``timeout`` clock seconds pass first.

        The predicate is re-checked at the streaming tick after any message updated vehicle
        state (one setpoint period, 50 ms at 20 Hz) and at least every 0.25 s, so it can read
        :meth:`telemetry` or :meth:`state`.
        """
        deadline = self.clock.now() + timeout
        loop = asyncio.get_running_loop()
        while not predicate():
            remaining = deadline - self.clock.now()
            if remaining <= 0:
                return False
            fut: asyncio.Future[None] = loop.create_future()
            self._waiters[fut] = None
            try:
                await asyncio.wait({fut}, timeout=self.clock.real_seconds(min(remaining, 0.25)))
            finally:
                self._waiters.pop(fut, None)
        return True

    # ------------------------------------------------------------- streaming
    def set_target(self, setpoint: Setpoint) -> None:
        """Stream ``setpoint`` to its vehicle (non-blocking) until changed or hold/land/rtl.

        Raises
        ------
        ProtocolViolation
            If the vehicle's local origin is not known yet (see :meth:`wait_connected`).
        """
        state = self._state(setpoint.vehicle)
        for name in ("north", "east", "down"):
            if not math.isfinite(getattr(setpoint, name)):
                raise ParameterError(name, "Setpoint", "a finite float", getattr(setpoint, name))
        transform = state.transform
        if transform is None:
            raise ProtocolViolation(
                f"vehicle {setpoint.vehicle}: local origin unknown; call wait_connected first"
            )
        local = self._streams.set(setpoint, transform, self.clock.now())
        process = self._process
        if process is not None:
            endpoint = self._endpoint_of[setpoint.vehicle]
            address = endpoint.peers.address_of.get(setpoint.vehicle)
            if address is not None:  # known: the origin came from it
                index = self._endpoint_index[setpoint.vehicle]
                generation = process.set(setpoint, local, index, address)
                self._generations.setdefault(setpoint.vehicle, {})[generation] = setpoint

    def set_track(self, track: Track) -> Track:
        """Stream ``track`` to its vehicle (non-blocking): each tick sends its sample, then its end.

        Positions and velocities are checked finite and converted to the vehicle's local NED
        once, here. Returns the track with the id the records of its samples carry.

        Raises
        ------
        ProtocolViolation
            If the vehicle's local origin is not known yet (see :meth:`wait_connected`).
        """
        state = self._state(track.vehicle)
        if not all(math.isfinite(x) for p in track.points for x in p) or not all(
            math.isfinite(t) for t in track.times
        ):
            raise ParameterError("points", "Track", "finite floats", "a non-finite value")
        transform = state.transform
        if transform is None:
            raise ProtocolViolation(
                f"vehicle {track.vehicle}: local origin unknown; call wait_connected first"
            )
        self._tracks += 1
        track = replace(track, ident=self._tracks)
        local = local_track(track, transform)
        end = track.end
        self._streams.set_track(end, local, self.clock.now(), track)
        process = self._process
        if process is not None:
            endpoint = self._endpoint_of[track.vehicle]
            address = endpoint.peers.address_of.get(track.vehicle)
            if address is not None:
                index = self._endpoint_index[track.vehicle]
                generation = process.set_track(end, local, index, address)
                self._generations.setdefault(track.vehicle, {})[generation] = track
        return track

    async def _stream_ready(self) -> None:
        """Wait until the stream's child process sends (or it is not used, or it failed to start).

        A child that has not started within :data:`START_TIMEOUT` real seconds is ended and
        the stream stays in this process, with a warning.
        """
        process = self._process
        if process is None or process.ready:
            return
        if not await self.wait_until(
            lambda: self._process is None or self._process.ready,
            START_TIMEOUT * self.clock.speedup,
        ):
            self._detach_stream_process()
            await asyncio.to_thread(process.close, 0.0)
            self._stream_here(
                f"the setpoint stream process did not start within {START_TIMEOUT:g} s"
            )

    def _stop_stream(self, vehicle: int) -> None:
        """Stop streaming setpoints to ``vehicle`` (here and in the child)."""
        self._streams.stop(vehicle)
        if self._process is not None:
            self._process.stop(vehicle)
