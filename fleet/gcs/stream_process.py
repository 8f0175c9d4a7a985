"""The offboard setpoint stream in a child process, sending from the fleet link's own UDP sockets.

The mission's interpreter reads telemetry, runs commands, writes the log and waits on the EC
worker; at 200 vehicles or at speed-up 20 it is busy most of the time, and every pause longer
than half a setpoint period is a late setpoint for every vehicle. The stream itself is light (one
datagram per vehicle and period) and, in a process of its own that sleeps between ticks, the
kernel schedules it as soon as each tick is due, whatever the mission's interpreter is doing.

The child sends through duplicates of the link's sockets, so every vehicle sees the setpoints
come from the address it talks to. The child encodes with its own sequence numbers and, on a
signed link, signs with its own signing link id (the endpoint's id + 128, modulo 256), so each
vehicle sees two well-formed signed streams of the same system and component instead of one
stream with timestamps from two clocks. Streams, timing and the late test are
:class:`~ecfleet.fleet.gcs.streaming.SetpointStreams`, the same code as the in-process stream.

The child asks for timely wake-ups (:mod:`~ecfleet.fleet.gcs.scheduling`): real-time priority
when the system grants it and ``StreamSetup.realtime`` allows, else a short fair-scheduler
slice. A stream whose ticks take more than half the period for :data:`OVERRUN_TICKS` ticks in a
row leaves real-time priority.

The parent sends ``("set", generation, setpoint, local, endpoint, address)``, ``("track",
generation, end, local_track, endpoint, address)``, ``("stop", vehicle)`` and ``("close",)`` down
a pipe. The child answers on a ``SOCK_SEQPACKET`` socket pair: a first,
empty report when it is ready, then every :data:`REPORT_INTERVAL` a report of the failed sends
so far, its scheduling and one ``(vehicle, generation, time, gap, late)`` per setpoint sent.
The child never blocks on a report: while the parent's socket is full (its interpreter busy),
the sends wait for the next report.
The child ends when its pipe closes (the mission ended, or died); the parent sees the child's end
as the end of the socket pair. The parent sends a keep-alive every :data:`KEEPALIVE_INTERVAL`;
while it has been silent for longer than :data:`PARENT_SILENCE` (its event loop blocked, or hung)
the child sends nothing, so a hung mission loses its vehicles' OFFBOARD as it would in one
process, and the pauses are counted in the reports.
"""

from __future__ import annotations

import contextlib
import gc
import multiprocessing
import multiprocessing.connection
import multiprocessing.process
import multiprocessing.resource_tracker
import select
import socket
import struct
import time
from dataclasses import dataclass
from typing import Any

from ecfleet.fleet.gcs import scheduling
from ecfleet.fleet.gcs.streaming import LocalTrack, SetpointStreams, setpoint_message
from ecfleet.fleet.mavlink.codec import CodecStats, MavlinkCodec
from ecfleet.fleet.mavlink.signing import MessageSigning
from ecfleet.fleet.mavlink.transport import Address
from ecfleet.processes import end_child, ignore_shutdown_signals, start_child
from ecfleet.records import Setpoint

__all__ = [
    "REPORT_INTERVAL",
    "SendReport",
    "SetpointProcess",
    "StreamSetup",
    "stream_link_id",
]

# Real seconds between two reports of the child (each one pipe message, whatever the fleet size).
REPORT_INTERVAL = 0.02
# Real seconds the parent waits for the child to start (imports included) before giving up.
START_TIMEOUT = 60.0

# Sends per report datagram (22 bytes each).
REPORT_MAX = 2000
# Consecutive ticks longer than half a period after which the child leaves real-time priority
# (a stream too large for its period must not hold a CPU ahead of everything else).
OVERRUN_TICKS = 20
# Real seconds between two keep-alives of the parent, and how long the child streams on without
# hearing from it (at least PARENT_SILENCE_CLOCK clock seconds): a mission whose process hangs
# must not keep its vehicles in OFFBOARD, so the stream then pauses and the vehicles' own
# offboard-loss failsafe (PX4: COM_OF_LOSS_T, 1 s) takes over, as with one process.
KEEPALIVE_INTERVAL = 0.1
PARENT_SILENCE = 0.25
PARENT_SILENCE_CLOCK = 2.0
_HEAD = struct.Struct("<IBI")  # failed sends so far, scheduling, pauses so far
_RECORD = struct.Struct("<BIddB")  # vehicle, generation, clock time, gap, late
_MAX_REPORT_BYTES = _HEAD.size + REPORT_MAX * _RECORD.size

# One setpoint sent by the child: vehicle, generation of its target, clock time, gap to the
# previous send to that vehicle (NaN for a stream's first), late.
SendReport = tuple[int, int, float, float, bool]


def silence_of(setup: StreamSetup) -> float:
    """Real seconds of the parent's silence after which the child pauses the stream."""
    return max(PARENT_SILENCE, PARENT_SILENCE_CLOCK / setup.speedup)


def stream_link_id(endpoint_index: int) -> int:
    """The signing link id of the child's sends on endpoint ``endpoint_index`` (the endpoint's + 128)."""
    return (endpoint_index + 128) % 256


@dataclass(frozen=True)
class StreamSetup:
    """Everything the child needs besides the sockets (picklable).

    Attributes
    ----------
    rate_hz : float
        Setpoint rate, clock Hz.
    speedup : float
        Clock seconds per real second.
    origin : float
        ``time.monotonic()`` at clock time 0 (``CLOCK_MONOTONIC`` is one clock for all processes).
    boot : float
        Clock time of the fleet link's start (``time_boot_ms`` counts from it).
    system_id, component_id : int
        Our MAVLink ids.
    signing_key : bytes or None
        The link's signing key (None: unsigned).
    realtime : bool
        Ask for real-time priority (:mod:`~ecfleet.fleet.gcs.scheduling`); else, or if it is
        not granted, a short fair-scheduler slice.
    """

    rate_hz: float
    speedup: float
    origin: float
    boot: float
    system_id: int
    component_id: int
    signing_key: bytes | None
    realtime: bool = True


class _Child:
    """The child's state: streams, one encoder per (endpoint, address), the sends to report."""

    def __init__(self, setup: StreamSetup, sockets: list[socket.socket]) -> None:
        self.setup = setup
        self.sockets = sockets
        for sock in sockets:
            sock.setblocking(False)
        self.streams = SetpointStreams(setup.rate_hz)
        self.signing = (
            MessageSigning(setup.signing_key, time.time) if setup.signing_key is not None else None
        )
        self.stats = CodecStats()
        self.codecs: dict[tuple[int, Address], MavlinkCodec] = {}
        self.route: dict[
            int, tuple[int, int, Address]
        ] = {}  # vehicle -> generation, endpoint, address
        self.sends: list[SendReport] = []
        self.send_errors = 0
        self.scheduling = scheduling.request_timely(setup.realtime)
        self._overruns = 0
        self.heard = time.monotonic()  # the parent's last request, real seconds
        self.silence = silence_of(setup)
        self.paused = False
        self.pauses = 0

    def parent_silent(self, now: float) -> bool:
        """True (and counted once per silence) while the parent has not been heard for too long."""
        silent = now - self.heard > self.silence
        if silent and not self.paused:
            self.pauses += 1
        self.paused = silent
        return silent

    def now(self) -> float:
        return (time.monotonic() - self.setup.origin) * self.setup.speedup

    def handle(self, request: tuple[Any, ...]) -> bool:
        """Apply one request of the parent; False on ``close``."""
        self.heard = time.monotonic()
        if request[0] == "alive":
            pass
        elif request[0] == "set":
            _, generation, setpoint, local, endpoint, address = request
            self.route[setpoint.vehicle] = (generation, endpoint, address)
            self.streams.set_local(setpoint, local, self.now())
        elif request[0] == "track":
            _, generation, end, track, endpoint, address = request
            self.route[end.vehicle] = (generation, endpoint, address)
            self.streams.set_track(end, track, self.now())
        elif request[0] == "stop":
            self.streams.stop(request[1])
            self.route.pop(request[1], None)
        else:
            return False
        return True

    def _codec(self, endpoint: int, address: Address) -> MavlinkCodec:
        codec = self.codecs.get((endpoint, address))
        if codec is None:
            link = self.signing.link(stream_link_id(endpoint)) if self.signing else None
            s = self.setup
            codec = self.codecs[endpoint, address] = MavlinkCodec(
                s.system_id, s.component_id, link, self.stats
            )
        return codec

    def guard(self, work: float, period: float) -> None:
        """Leave real-time priority after :data:`OVERRUN_TICKS` ticks of ``work`` > half ``period``."""
        if self.scheduling != scheduling.REALTIME:
            return
        self._overruns = self._overruns + 1 if work > period / 2 else 0
        if self._overruns >= OVERRUN_TICKS:
            scheduling.leave_realtime()
            short = scheduling.request_short_slice()
            self.scheduling = scheduling.SHORT_SLICE if short else scheduling.DEFAULT

    def report(self, reports: socket.socket) -> None:
        """Send the sends noted so far to the parent; keep them if its socket is full."""
        packed = _pack(self.sends, self.send_errors, self.scheduling, self.pauses)
        for i, datagram in enumerate(packed):
            try:
                reports.send(datagram)
            except BlockingIOError:  # the parent is busy: what is left goes with the next report
                self.sends = self.sends[i * REPORT_MAX :]
                return
        self.sends = []

    def tick(self) -> None:
        """Send every stream's setpoint (:meth:`SetpointStreams.due`) and note each send."""
        now = self.now()
        ms = int((now - self.setup.boot) * 1000.0)
        for due in self.streams.due(now):
            vehicle = due.setpoint.vehicle
            generation, endpoint, address = self.route[vehicle]
            message = setpoint_message(ms, vehicle, due.local, velocity=due.velocity)
            frame = self._codec(endpoint, address).encode(message)
            try:
                self.sockets[endpoint].sendto(frame, address)
            except OSError:  # a full send buffer or an unreachable peer: UDP drops, we count
                self.send_errors += 1
                continue
            self.sends.append((vehicle, generation, now, due.gap, due.late))


def _pack(sends: list[SendReport], send_errors: int, sched: int, pauses: int) -> list[bytes]:
    """Report datagrams: failed sends, scheduling, pauses, then at most :data:`REPORT_MAX` sends."""
    head = _HEAD.pack(send_errors, sched, pauses)
    return [
        head + b"".join(_RECORD.pack(*r) for r in sends[i : i + REPORT_MAX])
        for i in range(0, max(len(sends), 1), REPORT_MAX)
    ]


def unpack_report(datagram: bytes) -> tuple[int, int, int, list[SendReport]]:
    """The failed sends and pauses so far, the scheduling and the sends of one report."""
    send_errors, sched, pauses = _HEAD.unpack_from(datagram)
    body = memoryview(datagram)[_HEAD.size :]
    return (
        send_errors,
        sched,
        pauses,
        [(v, g, t, gap, bool(late)) for v, g, t, gap, late in _RECORD.iter_unpack(body)],
    )


def _serve(
    conn: multiprocessing.connection.Connection,
    reports: socket.socket,
    setup: StreamSetup,
    sockets: list[socket.socket],
) -> None:
    """The child's loop: requests between ticks, a tick each period, a report each interval."""
    ignore_shutdown_signals()
    child = _Child(setup, sockets)
    # The modules imported so far are never garbage: keep the collector's full passes (tens of
    # milliseconds over pymavlink's objects) off them.
    gc.collect()
    gc.freeze()
    reports.setblocking(False)
    child.report(reports)  # the first report, empty: the child is ready
    period = 1.0 / (setup.rate_hz * setup.speedup)  # real seconds
    next_tick = next_report = time.monotonic()
    try:
        while True:
            wait = next_tick - time.monotonic()
            # select, not conn.poll: poll and epoll round timeouts up to whole milliseconds,
            # 40 % of a 2.5 ms period.
            if wait > 0 and select.select([conn], [], [], wait)[0]:
                if not child.handle(conn.recv()):
                    return
                continue
            started = time.monotonic()
            if not child.parent_silent(started):
                child.tick()
            now = time.monotonic()
            child.guard(now - started, period)
            # Never burst to catch up after a stall: the next tick is one period from the later.
            next_tick = max(next_tick + period, now)
            if now >= next_report and (child.sends or child.paused):
                child.report(reports)
                next_report = now + REPORT_INTERVAL
    except (EOFError, OSError):  # the parent closed the pipe or ended
        return
    finally:
        for sock in sockets:
            sock.close()


class SetpointProcess:
    """The parent's handle on the child that streams setpoints (see the module docstring).

    Parameters
    ----------
    setup : StreamSetup
        Rate, clock and identity of the stream.
    sockets : list of socket.socket
        One bound UDP socket per fleet endpoint, in endpoint order (duplicated into the child).
    """

    def __init__(self, setup: StreamSetup, sockets: list[socket.socket]) -> None:
        # spawn, not fork: the controller runs threads (the live view, asyncio's executor).
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe(duplex=False)[::-1]
        # Messages with boundaries, and an end the parent sees when the child ends.
        self._reports, child_reports = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self._reports.setblocking(False)
        self._process = ctx.Process(
            target=_serve,
            args=(child, child_reports, setup, sockets),
            name="setpoint-stream",
            daemon=True,
        )
        start_child(self._process)
        child.close()
        child_reports.close()
        self._generation = 0
        self.silence = silence_of(setup)  # real seconds
        self.ready = False
        self.send_errors = 0
        self.scheduling = scheduling.DEFAULT
        self.pauses = 0

    def fileno(self) -> int:
        """The report socket's descriptor: readable when a report (or the child's end) is there."""
        return self._reports.fileno()

    def set(
        self, setpoint: Setpoint, local: tuple[float, float, float], endpoint: int, address: Address
    ) -> int:
        """Stream ``setpoint`` (``local``: its vehicle's local NED, m) to ``address`` on ``endpoint``.

        Returns
        -------
        int
            The generation of this target, which the child's reports of its sends carry.
        """
        self._generation += 1
        self._request(("set", self._generation, setpoint, local, endpoint, address))
        return self._generation

    def set_track(self, end: Setpoint, track: LocalTrack, endpoint: int, address: Address) -> int:
        """Stream a local-NED ``track`` (see :func:`~ecfleet.fleet.gcs.streaming.local_track`) ending at ``end``.

        Returns
        -------
        int
            The generation of this track, which the child's reports of its sends carry.
        """
        self._generation += 1
        self._request(("track", self._generation, end, track, endpoint, address))
        return self._generation

    def stop(self, vehicle: int) -> None:
        """Stop streaming to ``vehicle``."""
        self._request(("stop", vehicle))

    def keepalive(self) -> None:
        """Tell the child the mission's process is running (every :data:`KEEPALIVE_INTERVAL`)."""
        self._request(("alive",))

    def _request(self, request: tuple[Any, ...]) -> None:
        # A child that ended has closed the pipe: :meth:`receive` tells the caller.
        with contextlib.suppress(OSError):
            self._conn.send(request)

    def receive(self) -> list[SendReport]:
        """The sends the child reported since the last call, in the order sent (never blocks).

        The first report makes :attr:`ready` True; each updates :attr:`send_errors` (failed
        sends so far) and :attr:`scheduling` (what the kernel granted the child, a code of
        :data:`~ecfleet.fleet.gcs.scheduling.SCHEDULING_NAMES`).

        Raises
        ------
        EOFError
            If the child has ended.
        """
        sends: list[SendReport] = []
        while True:
            try:
                datagram = self._reports.recv(_MAX_REPORT_BYTES)
            except BlockingIOError:
                return sends
            if not datagram:  # the child never sends an empty message: this is its end
                raise EOFError("the setpoint stream process ended")
            self.ready = True
            self.send_errors, self.scheduling, self.pauses, batch = unpack_report(datagram)
            sends += batch

    @property
    def pid(self) -> int | None:
        """The child's process id."""
        return self._process.pid

    @property
    def exitcode(self) -> int | None:
        """The child's exit code once it has ended, else None."""
        return self._process.exitcode

    def close(self, timeout: float = 5.0) -> None:
        """Tell the child to stop, wait up to ``timeout`` real seconds, then kill it."""
        with contextlib.suppress(OSError):
            self._conn.send(("close",))
        end_child(self._process, timeout)
        self._conn.close()
        self._reports.close()
