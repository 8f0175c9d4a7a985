"""`ecfleet mission resume`: continue a mission from its log after the controller died.

The log holds what the dead controller decided: the mission config, every measurement
fed to the estimator (``/ec/measurements``), every iteration (``/ec/iteration``: the
partition's vehicles, their positions, the targets sent) and, in the config's ``run``
block, the state of the planner's random stream at the mission's start. A continuation is
honest because it is a replay, not a guess: the estimator and planner are rebuilt from
the config and driven through the logged iterations again, in order, with the logged
positions and measurements and the logged initial random stream. That re-derives the
iteration count k, the phase (and the Phase II switch, the frozen density, the global
start's draws) and the random stream's position exactly; every replayed iteration must
reproduce the logged phase, measurement count and targets, or the log is refused (it was
written by another planner or estimator). Measurements logged for an iteration whose record
never made it into the log enter the estimator before the first new iteration.

The new log starts with the replayed iterations, re-logged with their original log times
(negative controller times: the new log's time 0 is the resumption) through the same
:class:`~ecfleet.missions.ec.core.IterationLogger`, so it is a complete EC record
(measurements, iterations, posterior grids, partitions, milestone events); the old log
stays the record of the flight itself (telemetry, setpoints, commands) before the crash.
The gap while no controller ran is estimated as the wall time since the old log was last
written, at the resumed speed-up.
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ecfleet.logs import topics as tp
from ecfleet.logs.errors import LogFileError
from ecfleet.logs.metadata import LOG, is_mission_log
from ecfleet.logs.reader import LogMessage, MissionLogReader
from ecfleet.logs.recover import recover
from ecfleet.missions.ec.core import ECCore, IterationLogger
from ecfleet.missions.files.build import build_model
from ecfleet.missions.files.config import MissionSpec
from ecfleet.missions.review.logged import logged_spec
from ecfleet.records import FleetEvent

# The replayed targets must equal the logged ones (the same arithmetic on the same inputs);
# the logged floats round-trip exactly through JSON, so anything above round-off is a mismatch.
TARGET_TOLERANCE_M = 1e-6
PLANNER_RNG_KEY = "planner_rng"


class LogRecorder:
    """A log sink that keeps what the replay logs, to re-log it into the new mission log.

    Implements :class:`~ecfleet.missions.ec.core.LogSink`; times are controller seconds of
    the old log.
    """

    def __init__(self) -> None:
        self.calls: list[tuple[str, float, tuple[Any, ...]]] = []

    def event(self, event: FleetEvent) -> None:
        """Keep a milestone event."""
        self.calls.append(("event", event.time, (event,)))

    def measurement(
        self, time: float, k: int, vehicle: int, point: NDArray[np.float64], value: float
    ) -> None:
        """Keep a measurement."""
        self.calls.append(("measurement", time, (k, vehicle, np.array(point), value)))

    def iteration(self, time: float, record: Any) -> None:
        """Keep an iteration record."""
        self.calls.append(("iteration", time, (record,)))

    def estimate(
        self, time: float, k: int, grid: Any, mean: NDArray[np.float64], var: NDArray[np.float64]
    ) -> None:
        """Keep a posterior grid (copied: the estimator moves on)."""
        self.calls.append(("estimate", time, (k, grid, np.array(mean), np.array(var))))

    def partition(self, time: float, k: int, vehicles: list[int], cells: list[Any]) -> None:
        """Keep a Voronoi partition."""
        self.calls.append(("partition", time, (k, list(vehicles), list(cells))))

    def replay_into(self, log: Any, shift: float) -> None:
        """Call the same methods of ``log`` with every time moved by ``shift`` seconds."""
        for name, t, args in self.calls:
            if name == "event":
                log.event(dataclasses.replace(args[0], time=args[0].time + shift))
            else:
                getattr(log, name)(t + shift, *args)


@dataclasses.dataclass
class Continuation:
    """A mission continued from its log; :func:`~ecfleet.missions.run.runner.run_mission` flies it.

    Attributes
    ----------
    source : Path
        The log resumed from.
    spec : MissionSpec
        The logged mission.
    core : ECCore
        Estimator and planner after the logged iterations (``core.model.planner.k`` of them).
    logger : IterationLogger
        The logger that replayed them (it knows the logged phase); re-pointed at the new log
        by :meth:`relog`.
    rng : numpy.random.Generator
        The planner's stream where the logged iterations left it.
    rng_state : dict
        The planner's stream at the mission's start (logged again in the new config, so a
        resumed log can itself be resumed).
    start_time_ns : int
        Unix ns of the new log's controller time 0: the old log's time 0 plus ``offset``.
    offset : float
        Controller seconds from the old log's time 0 to the resumption.
    targets : dict[int, tuple[float, float]]
        The last targets sent, [north, east] m, per vehicle of the last partition.
    complete : bool
        The logged mission already converged (nothing to continue).
    orphans : int
        Measurements logged for an iteration whose record is not in the log.
    """

    source: Path
    spec: MissionSpec
    core: ECCore
    logger: IterationLogger
    rng: np.random.Generator
    rng_state: dict[str, Any]
    start_time_ns: int
    offset: float
    targets: dict[int, tuple[float, float]]
    complete: bool
    orphans: int
    recorder: LogRecorder = dataclasses.field(repr=False, default_factory=LogRecorder)

    @property
    def k(self) -> int:
        """Iterations already flown."""
        return self.core.model.planner.k

    @property
    def measurements(self) -> int:
        """Measurements already in the estimator."""
        return int(self.core.model.estimator.n_measurements_)

    def relog(self, log: Any) -> None:
        """Write the replayed iterations into ``log`` at their original log times, then a ``resume`` event."""
        self.recorder.replay_into(log, -self.offset)
        self.logger.log = log
        log.event(
            FleetEvent(
                0.0,
                "info",
                "resume",
                f"resumed from {self.source} after iteration {self.k}: {self.measurements} "
                "measurements re-logged with their original times (before time 0)",
            )
        )


def load_continuation(path: str | Path, speedup: float) -> Continuation:
    """Read ``path`` (a finished ``.mcap`` or a crashed ``.mcap.part``) and replay it.

    Parameters
    ----------
    path : str or Path
    speedup : float
        Clock rate of the resumed mission (scales the estimated gap since the crash).

    Raises
    ------
    LogFileError
        Missing, foreign or damaged log; a log without the planner stream; a log that does
        not replay (one line naming the iteration).
    ConfigError
        The logged config is not a valid mission.
    """
    source = Path(path)
    if source.name.endswith(".part"):
        with tempfile.TemporaryDirectory(prefix="ecfleet-resume-") as tmp:
            salvaged = recover(source, Path(tmp) / "recovered.mcap").out
            with MissionLogReader(salvaged) as reader:
                return _continue(source, reader, speedup)
    with MissionLogReader(source) as reader:
        return _continue(source, reader, speedup)


def _continue(source: Path, reader: MissionLogReader, speedup: float) -> Continuation:
    if not is_mission_log(reader.metadata().get(LOG)):
        raise LogFileError(source, "not an ecfleet mission log (no 'log' metadata of ecfleet)")
    spec = logged_spec(reader)
    config = reader.config()
    if spec is None or config is None:
        raise LogFileError(source, "no 'config' metadata: cannot rebuild the mission")
    state = (config.get("run") or {}).get(PLANNER_RNG_KEY)
    if not isinstance(state, dict):
        raise LogFileError(
            source,
            "the log does not record the planner's random stream (config run.planner_rng); "
            "only missions logged with it can be resumed",
        )
    rng = np.random.Generator(np.random.PCG64())
    try:
        rng.bit_generator.state = state
    except (TypeError, ValueError, KeyError) as exc:
        raise LogFileError(source, f"config run.planner_rng is not a PCG64 state ({exc})") from None
    iterations = _iterations(source, reader)
    by_k = _measurements(reader)
    core = ECCore(build_model(spec))
    recorder = LogRecorder()
    logger = IterationLogger(recorder, core.model)
    replayer = _Replay(source, reader.seconds, core, logger, rng)
    for it in iterations:
        replayer.iteration(it, by_k.pop(int(it.data["k"]), []))
    orphans = [m for k in sorted(by_k) for m in by_k[k]]
    replayer.orphans(orphans)
    end_s = reader.seconds(int(reader.statistics.message_end_time))
    gap = max(0.0, time.time() - source.stat().st_mtime) * speedup
    offset = max(end_s, 0.0) + gap
    last = iterations[-1].data if iterations else None
    return Continuation(
        source=source,
        spec=spec,
        core=core,
        logger=logger,
        rng=rng,
        rng_state=state,
        start_time_ns=reader.start_time_ns + round(offset * 1e9),
        offset=offset,
        targets={int(p["vehicle"]): (float(p["north"]), float(p["east"])) for p in last["targets"]}
        if last is not None
        else {},
        complete=bool(core.last is not None and core.last.complete),
        orphans=len(orphans),
        recorder=recorder,
    )


def _iterations(source: Path, reader: MissionLogReader) -> list[LogMessage]:
    """The logged iterations, which must be k = 1, 2, ... without a gap."""
    out = list(reader.messages(tp.ITERATION)) if tp.ITERATION in reader.topics else []
    for i, m in enumerate(out, start=1):
        if int(m.data["k"]) != i:
            raise LogFileError(
                source,
                f"/ec/iteration message {m.sequence} has k = {m.data['k']}, expected {i}: "
                "iterations are missing, the mission cannot be replayed",
            )
    return out


def _measurements(reader: MissionLogReader) -> dict[int, list[LogMessage]]:
    by_k: dict[int, list[LogMessage]] = {}
    if tp.MEASUREMENTS in reader.topics:
        for m in reader.messages(tp.MEASUREMENTS):
            by_k.setdefault(int(m.data["k"]), []).append(m)
    return by_k


def _xy(points: list[dict[str, Any]]) -> NDArray[np.float64]:
    return np.array([(p["north"], p["east"]) for p in points], dtype=np.float64).reshape(-1, 2)


class _Replay:
    """Drives the rebuilt core through the logged iterations and checks each against the log."""

    def __init__(
        self,
        source: Path,
        seconds: Callable[[int], float],
        core: ECCore,
        logger: IterationLogger,
        rng: np.random.Generator,
    ) -> None:
        self.source, self.seconds, self.core = source, seconds, core
        self.logger, self.rng = logger, rng
        self.previous: tuple[list[int], NDArray[np.float64]] | None = None

    def iteration(self, it: LogMessage, batch: list[LogMessage]) -> None:
        """Replay one logged iteration with its measurements ``batch``."""
        d = it.data
        vehicles = [int(v) for v in d["vehicles"]]
        x = _xy(d["positions"])
        points = _xy([m.data for m in batch])
        values = np.array([m.data["value"] for m in batch], dtype=np.float64)
        if "flight_time" in d:  # an asynchronous planner, planned in flight
            v = np.array(
                [(p["v_north"], p["v_east"]) for p in d["velocities"]], dtype=np.float64
            ).reshape(-1, 2)
            plan, record, _ = self.core.fly(
                x, v, _xy(d["goals"]), vehicles, points, values, self.rng, d["flight_time"]
            )
        else:
            plan, record = self.core.iterate(x, vehicles, points, values, self.rng)
        self._check(it, plan.phase, record.measurements, plan.targets)
        measurements = [
            (int(m.data["vehicle"]), np.array((m.data["north"], m.data["east"])), m.data["value"])
            for m in batch
        ]
        self.logger.record(
            self.seconds(it.log_time), record, measurements, reassigned=plan.reassigned
        )
        if self.previous is not None:
            before, prev_x = self.previous
            keep = [i for i, v in enumerate(before) if v in vehicles]
            now = [vehicles.index(before[i]) for i in keep]
            self.core.travelled(prev_x[keep], x[now])
        self.previous = (vehicles, x)

    def _check(
        self, it: LogMessage, phase: int, measurements: int, targets: NDArray[np.float64]
    ) -> None:
        d = it.data
        logged = _xy(d["targets"])
        problem = None
        if phase != int(d["phase"]):
            problem = f"phase {phase}, the log has {d['phase']}"
        elif measurements != int(d["measurements"]):
            problem = f"{measurements} measurements, the log has {d['measurements']}"
        elif logged.shape != targets.shape:
            problem = f"{targets.shape[0]} targets, the log has {logged.shape[0]}"
        elif (err := float(np.max(np.abs(logged - targets), initial=0.0))) > TARGET_TOLERANCE_M:
            problem = f"targets {err:.3g} m away from the logged ones"
        if problem is not None:
            raise LogFileError(
                self.source,
                f"iteration {d['k']} does not replay ({problem}): the log was written by "
                "another planner or estimator and cannot be continued",
            )

    def orphans(self, batch: list[LogMessage]) -> None:
        """Measurements whose iteration record was lost: into the estimator, re-logged as they were."""
        if not batch:
            return
        estimator = self.core.model.estimator
        estimator.update(
            _xy([m.data for m in batch]),
            np.array([m.data["value"] for m in batch], dtype=np.float64),
        )
        for m in batch:
            self.logger.log.measurement(
                self.seconds(m.log_time),
                int(m.data["k"]),
                int(m.data["vehicle"]),
                np.array((m.data["north"], m.data["east"])),
                float(m.data["value"]),
            )
