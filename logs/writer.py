"""Crash-safe MCAP mission log: a bounded queue feeding one writer thread that flushes every second.

This module decides when records are written; what each becomes in the file is
:mod:`~ecfleet.logs.encoder`.
"""

from __future__ import annotations

import json
import math
import os
import queue
import threading
import time
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO

import numpy as np
from mcap.writer import CompressionType, Writer

from ecfleet.checks import check_int, check_positive
from ecfleet.errors import ParameterError
from ecfleet.logs import live as lv
from ecfleet.logs import metadata as md
from ecfleet.logs.encoder import RecordEncoder
from ecfleet.logs.scenes import config_area
from ecfleet.records import (
    Battery,
    CommandRecord,
    FleetEvent,
    IterationRecord,
    Reading,
    Setpoint,
    Telemetry,
)

PART_SUFFIX = ".part"
_STOP = object()
BATCH_WAIT = 0.02  # s the writer thread sleeps when the queue is empty


def _sanitise(value: Any) -> Any:
    """Replace non-finite floats by None, recursively (JSON has no NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _sanitise(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_sanitise(v) for v in value]
    return value


# Record kinds that take a pump turn of their own (see MissionLog._drain).
_LARGE = frozenset({"estimate", "partition"})
# Record kinds that may be dropped when the queue is full: they repeat many times a second.
_SHEDDABLE = frozenset({"telemetry", "setpoint", "battery"})


class MissionLog:
    """Write one mission to ``NAME.mcap`` without ever blocking the caller.

    Parameters
    ----------
    path : str or Path
        Final file name. While open the data goes to ``NAME.mcap.part``, renamed on close.
    config : dict
        The fully expanded mission configuration (JSON-able). Written at open as metadata
        ``config`` (canonical JSON text with its SHA-256, as MCAP metadata has no CRC) and
        attachment ``mission.json``, so even a crashed log is self-describing. Its area
        (``domain.vertices``, ``domain.holes``) is also written once at open as ``/ec/area``
        and, with an ``origin``, ``/ec/area/geojson`` (the outline and the no-fly zones in
        Foxglove's 3D and Map panels).
    start_time_ns : int
        Unix time in ns of controller time 0: ``log_time = start_time_ns + round(t * 1e9)``.
    flush_interval : float
        Wall-clock seconds between ``Writer.flush()`` calls of the writer thread; a SIGKILL
        loses at most the messages of the last interval.
    fsync : bool
        Also ``os.fsync`` the file after each flush (``[log] fsync``): a power loss then loses
        no more than a SIGKILL does, at the cost measured by ``bench/log_throughput.py``.
        The count is reported as ``fsyncs`` in the ``writer`` metadata.
    queue_size : int
        Messages that may wait for the writer; beyond it telemetry, setpoint and battery
        records are dropped and counted in :attr:`dropped` (everything else is always kept).
    threaded : bool
        True (default): a writer thread encodes and writes. False: the owner calls
        :meth:`pump` from its own loop (the mission runner does, so the fleet link's event
        loop shares the interpreter with no busy thread); :meth:`close` writes the rest.

    Notes
    -----
    Use as a context manager. Leaving the block by an exception still finishes and renames
    the file (the data is the product) and records the event ``log closed after error``.
    """

    def __init__(
        self,
        path: str | Path,
        config: dict,
        start_time_ns: int,
        flush_interval: float = 1.0,
        queue_size: int = 100_000,
        fsync: bool = False,
        threaded: bool = True,
    ) -> None:
        owner = "MissionLog"
        if not isinstance(config, dict):
            raise ParameterError("config", owner, "a dict", config)
        self._config_json = json.dumps(_sanitise(config), sort_keys=True, allow_nan=False)
        self._area = config_area(config)
        self._start = check_int(start_time_ns, "start_time_ns", owner, minimum=0)
        self._flush_interval = check_positive(flush_interval, "flush_interval", owner)
        self._queue_size = check_int(queue_size, "queue_size", owner)
        self._path = Path(path)
        self._part = self._path.with_name(self._path.name + PART_SUFFIX)
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._dropped = 0
        self._drop_lock = threading.Lock()
        self._failed = 0
        self._first_failure = ""
        self._threaded = bool(threaded)
        self._thread: threading.Thread | None = None
        self._open = False
        self._dirty = False
        self._next_flush = 0.0
        self._reported_drops = 0
        self._held: tuple[Any, ...] | None = None  # a large record kept for the next pump turn
        self._writer: Writer | None = None
        self._encoder: RecordEncoder | None = None
        self._fsync, self._fsyncs = bool(fsync), 0
        self._file: BinaryIO | None = None

    # ----------------------------------------------------------------- lifecycle
    @property
    def path(self) -> Path:
        """The final path (``NAME.mcap``)."""
        return self._path

    @property
    def dropped(self) -> int:
        """Messages dropped because the queue was full."""
        return self._dropped

    @property
    def failed(self) -> int:
        """Messages the writer thread could not encode (reported in the ``writer`` metadata)."""
        return self._failed

    @property
    def fsyncs(self) -> int:
        """``os.fsync`` calls made after flushes so far (0 unless ``fsync``)."""
        return self._fsyncs

    def __enter__(self) -> MissionLog:
        if self._open:
            raise RuntimeError("MissionLog is already open")
        self._part.parent.mkdir(parents=True, exist_ok=True)
        self._file = self._part.open("wb")  # ours, so that it can be fsync'ed
        writer = Writer(self._file, chunk_size=512 * 1024, compression=CompressionType.ZSTD)
        writer.start(profile="", library=f"ecfleet {md.LOG_FORMAT}/{md.LOG_FORMAT_VERSION}")
        writer.add_metadata(md.LOG, md.log_record(self._start))
        writer.add_metadata(md.CONFIG, md.config_record(self._config_json))
        writer.add_attachment(
            self._start, self._start, "mission.json", "application/json", self._config_json.encode()
        )
        writer.flush()
        self._writer = writer
        # The live Foxglove view this mission feeds, if any, gets every message as written.
        self._encoder = RecordEncoder(writer, self._start, lv.active())
        self._next_flush = time.monotonic() + self._flush_interval
        self._open = True
        if self._area is not None:  # the survey area, for Foxglove's 3D and Map panels
            self._put(("area", 0.0, self._area))
        if self._threaded:
            self._thread = threading.Thread(target=self._run, name=f"mcap-writer {self._path.name}")
            self._thread.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close(clean=exc_type is None, reason=f"{exc_type.__name__}: {exc}" if exc_type else "")

    def close(self, clean: bool = True, reason: str = "") -> None:
        """Drain the queue, finish the MCAP file and rename it to :attr:`path`.

        Parameters
        ----------
        clean : bool
            False records the event ``log closed after error`` (with ``reason``) first.
        """
        if not self._open:
            return
        if not clean:
            text = "log closed after error" + (f": {reason}" if reason else "")
            self._queue.put(("closing", text))
        self._queue.put(_STOP)
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        else:
            self._drain(math.inf)
        self._open = False
        writer, self._writer = self._writer, None
        assert writer is not None
        stats = {
            "dropped": str(self._dropped),
            "failed": str(self._failed),
            "clean": str(clean).lower(),
        }
        if self._first_failure:
            stats["first_failure"] = self._first_failure
        if self._fsync:
            stats["fsyncs"] = str(self._fsyncs)
        assert self._encoder is not None
        if self._encoder.live is not None:
            stats["live_dropped"] = str(self._encoder.live.dropped)
        writer.add_metadata("writer", stats)
        writer.finish()
        self._sync()
        assert self._file is not None
        self._file.close()
        os.replace(self._part, self._path)

    # ----------------------------------------------------------------- producer side
    def _put(self, item: tuple[Any, ...]) -> None:
        if not self._open:
            raise RuntimeError("MissionLog is not open; use it as a context manager")
        # Full: only the high-rate streams are dropped (and counted); the EC records, events,
        # commands, readings and measurements always go in.
        if item[0] in _SHEDDABLE and self._queue.qsize() >= self._queue_size:
            with self._drop_lock:
                self._dropped += 1
            return
        self._queue.put(item)

    def reading(self, reading: Reading) -> None:
        """Log one sensor reading (``/readings``)."""
        self._put(("reading", reading))

    def telemetry(self, t: Telemetry) -> None:
        """Log a telemetry snapshot (``/vehicle/<id>/telemetry`` and ``/vehicle/<id>/fix``)."""
        self._put(("telemetry", t))

    def battery(self, b: Battery) -> None:
        """Log a battery record (``/vehicle/<id>/battery``)."""
        self._put(("battery", b))

    def setpoint(self, time: float, setpoint: Setpoint, late: bool) -> None:
        """Log a setpoint sent at controller time ``time`` (``/setpoints``)."""
        self._put(("setpoint", time, setpoint, late))

    def command(self, record: CommandRecord) -> None:
        """Log a command or its acknowledgement (``/commands``)."""
        self._put(("command", record))

    def event(self, event: FleetEvent) -> None:
        """Log a fleet event (``/events``, foxglove.Log)."""
        self._put(("event", event))

    def measurement(self, time: float, k: int, vehicle: int, point: Any, value: float) -> None:
        """Log one measurement fed to the estimator at EC iteration ``k`` (``/ec/measurements``).

        Parameters
        ----------
        point : array of shape (2,)
            [north, east] in metres.
        """
        self._put(("measurement", time, k, vehicle, np.array(point, dtype=np.float64), value))

    def iteration(self, time: float, record: IterationRecord) -> None:
        """Log one EC iteration (``/ec/iteration``) at controller time ``time``, s."""
        self._put(("iteration", time, record))

    def estimate(self, time: float, k: int, grid: Any, mean: Any, variance: Any) -> None:
        """Log the posterior on ``grid`` at iteration ``k`` (``/ec/estimate``, foxglove.Grid).

        Parameters
        ----------
        grid : QuadratureGrid
            Needs ``shape``, ``origin`` [min north, min east], ``step`` and ``to_lattice``.
        mean, variance : arrays of shape (G,)
        """
        self._put(
            (
                "estimate",
                time,
                k,
                grid,
                np.array(mean, dtype=np.float64),
                np.array(variance, dtype=np.float64),
            )
        )

    def partition(self, time: float, k: int, vehicles: list[int], cells: list[Any]) -> None:
        """Log the Voronoi cells (shapely Polygons, [north, east]) at iteration ``k`` (``/ec/partition``)."""
        self._put(("partition", time, k, list(vehicles), list(cells)))

    def autopilots(self, autopilots: dict[int, str]) -> None:
        """Record each vehicle's autopilot (``"px4"``, ``"ardupilot"``) as metadata ``autopilots``."""
        self._put(("autopilots", {str(v): str(name) for v, name in sorted(autopilots.items())}))

    def summary(self, summary: dict) -> None:
        """Record the final metrics as metadata ``summary`` (written in order with the messages)."""
        self._put(("summary", json.dumps(_sanitise(summary), sort_keys=True, allow_nan=False)))

    # ----------------------------------------------------------------- writer thread
    def _drain(self, until: float) -> bool:
        """Encode queued items until the queue is empty or ``until`` (monotonic s); flush on cadence.

        Returns True once the stop item was taken (nothing follows it). With a finite
        ``until`` (a pump turn) a large record (the posterior grid, the partition: tens of ms
        at 1 km / 200 vehicles) met after other records waits for the next turn, so one turn
        never takes its budget plus such a record.
        """
        get = self._queue.get_nowait
        handled = 0
        while True:
            item, self._held = self._held, None
            if item is None:
                try:
                    item = get()
                except queue.Empty:
                    item = None
            large = item is not _STOP and item is not None and item[0] in _LARGE
            if large and handled and until < math.inf:
                self._held = item
                return False
            handled += 1
            if item is _STOP:
                return True
            if item is not None:
                try:
                    self._encoder.handle(item)  # type: ignore[union-attr]
                except (
                    Exception
                ) as exc:  # one bad record must not stop the log; counted and reported
                    self._failed += 1
                    if not self._first_failure:
                        self._first_failure = f"{item[0]}: {type(exc).__name__}: {exc}"
                self._dirty = True
            now = time.monotonic()
            if now >= self._next_flush:
                self._flush(now)
            if item is None or now >= until:
                return False

    def _flush(self, now: float) -> None:
        assert self._writer is not None
        if self._dropped != self._reported_drops:
            self._reported_drops = self._drop_notice(self._reported_drops)
        if self._dirty:
            self._writer.flush()
            self._sync()
            self._dirty = False
        # Fixed cadence (not now + interval) so scheduling delays do not accumulate.
        interval = self._flush_interval
        self._next_flush = max(self._next_flush + interval, now + 0.5 * interval)

    def _run(self) -> None:
        while not self._drain(math.inf):
            # Sleep instead of waiting on the queue: a producer's put then wakes no thread
            # (no GIL hand-over per record on the event loop); a record waits <= BATCH_WAIT.
            time.sleep(min(BATCH_WAIT, max(0.0, self._next_flush - time.monotonic())))

    def pump(self, budget: float) -> bool:
        """Encode queued items in the calling thread for at most ``budget`` seconds (``threaded=False``).

        The caller's event loop calls it between its own work, so that no second thread
        competes for the interpreter (every socket call of the loop would hand it the GIL
        and wait up to the switch interval to get it back). Flushes on the same cadence
        as the writer thread.

        Returns
        -------
        bool
            True if the queue was emptied.
        """
        if self._writer is None or self._threaded:
            raise RuntimeError("MissionLog.pump needs an open log made with threaded=False")
        self._drain(time.monotonic() + budget)
        return self._held is None and self._queue.empty()

    def _sync(self) -> None:
        """With ``fsync``: force the bytes flushed so far onto the disk."""
        if self._fsync and self._file is not None:
            os.fsync(self._file.fileno())
            self._fsyncs += 1

    def _drop_notice(self, reported: int) -> int:
        dropped = self._dropped
        text = f"log queue full: {dropped - reported} messages dropped ({dropped} in total)"
        assert self._encoder is not None
        self._encoder.handle(
            (
                "event",
                FleetEvent(
                    time=self._encoder.latest_time,
                    level="warning",
                    kind="log_dropped",
                    message=text,
                ),
            )
        )
        return dropped
