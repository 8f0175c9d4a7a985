"""The EC iteration in a child process, so estimation and planning never share the fleet link's interpreter.

In a worker thread the iteration would compete for the GIL with the event loop that streams
setpoints: every socket call of the loop hands the interpreter to the busy thread and waits
up to the switch interval to get it back, hundreds of times per tick at 200 vehicles. In a
child process it runs on its own, on the same :class:`~ecfleet.missions.ec.core.ECCore` code
with the same random stream, so a mission's iterations are the same either way.

The child owns the core (estimator, planner, reference motion, random stream) for the whole
mission: each iteration sends the positions and this iteration's measurements (and, for an
asynchronous planner, the velocities, the goals flown to and the time) and gets back the plan,
the record to log, the Voronoi cells, the posterior on the grid and the fleet's new reference
trajectories; :meth:`ECWorker.fetch` brings the final core back for the summary.
"""

from __future__ import annotations

import asyncio
import multiprocessing
import multiprocessing.connection
import threading
from types import TracebackType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ecfleet.errors import RunFailure
from ecfleet.missions.ec.core import ECCore, estimate_logged, partition_of
from ecfleet.missions.ec.motion import Trajectory
from ecfleet.missions.ec.planner import Plan
from ecfleet.processes import end_child, ignore_shutdown_signals, start_child
from ecfleet.records import IterationRecord

__all__ = ["ECWorker", "InFlight", "Leg", "Thought", "WorkerFailed", "think"]

# One iteration's results: plan, record, Voronoi cells, posterior (mean, variance) on the grid
# (None when this iteration's grid is not logged), reference trajectories (None: synchronous).
Posterior = tuple[NDArray[np.float64], NDArray[np.float64]]
Thought = tuple[Plan, IterationRecord, list[Any], Posterior | None, Trajectory | None]
# The fleet in flight, for an asynchronous planner: velocities (N, 2), goals (N, 2), time (s).
InFlight = tuple[NDArray[np.float64], NDArray[np.float64], float]
# A synchronous planner's leg to its targets: start time and the longest leg, s.
Leg = tuple[float, float]


class WorkerFailed(RunFailure):
    """The EC worker process died or raised; the message names what it was doing (exit 3)."""


def think(
    core: ECCore,
    rng: np.random.Generator,
    x: NDArray[np.float64],
    vehicles: list[int],
    points: NDArray[np.float64],
    values: NDArray[np.float64],
    flight: InFlight | None = None,
    leg: Leg | None = None,
) -> Thought:
    """One EC iteration, its Voronoi cells, the posterior on the grid and the new trajectories.

    Synchronous planners: :meth:`ECCore.iterate`, then with ``leg`` the flight to the targets
    (:meth:`ECCore.leg`, none once the mission is complete). With ``flight`` (asynchronous
    planners): :meth:`ECCore.fly`, which also replans the reference motion. The posterior (two copies of
    shape (G,), 640 KB at 1 km) is returned only for the iterations whose grid is logged
    (:func:`~ecfleet.missions.ec.core.estimate_logged`).
    """
    trajectory = None
    if flight is None:
        plan, record = core.iterate(x, vehicles, points, values, rng)
        if leg is not None and not plan.complete:
            trajectory = core.leg(x, plan.targets, *leg)
    else:
        v, goals, time = flight
        plan, record, trajectory = core.fly(x, v, goals, vehicles, points, values, rng, time)
    est = core.model.estimator
    posterior = None
    if estimate_logged(core.model, record):
        posterior = (
            np.array(est.mean_, dtype=np.float64),
            np.array(est.variance_, dtype=np.float64),
        )
    return plan, record, partition_of(core.model, record), posterior, trajectory


def _serve(conn: multiprocessing.connection.Connection) -> None:
    """The child: receive the core, then answer ``iterate`` and ``fetch`` requests until ``stop``."""
    ignore_shutdown_signals()  # the mission's safe stop fetches the core from here at the end
    try:
        core, rng = conn.recv()
        while True:
            request = conn.recv()
            try:
                if request[0] == "iterate":
                    reply: Any = ("ok", think(core, rng, *request[1:]))
                elif request[0] == "fetch":
                    reply = ("ok", (core, rng))
                else:  # "stop"
                    return
            except Exception as exc:  # sent back and raised in the mission, with its type and text
                reply = ("error", f"{type(exc).__name__}: {exc}")
            conn.send(reply)
    except (EOFError, OSError):  # the mission's process closed the pipe or ended: nobody to answer
        return


class ECWorker:
    """An :class:`ECCore` and its random stream in a child process (``async with``).

    Parameters
    ----------
    core : ECCore
        The state to start from (a fresh one, or a resumed mission's); copied to the child.
    rng : numpy.random.Generator
        The planner's stream, copied to the child.
    """

    def __init__(self, core: ECCore, rng: np.random.Generator) -> None:
        self._start = (core, rng)
        # spawn, not fork: the controller runs threads (the live view, asyncio's executor).
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._process = ctx.Process(target=_serve, args=(child,), name="ec-worker", daemon=True)
        self._child = child
        self._lock = threading.Lock()

    async def __aenter__(self) -> ECWorker:
        start_child(self._process)
        self._child.close()
        # Pickling the start state (the estimator is large on a 1 km grid) happens off the loop.
        try:
            await asyncio.to_thread(self._conn.send, self._start)
        except BaseException:
            # Ctrl-C while the child still imports (the send waits for it to read): no
            # __aexit__ follows a failed __aenter__, and the child ignores the SIGTERM the
            # interpreter's exit sends its daemons before joining them, so end it here. It holds
            # nothing yet; killed, it also ends the send still running in its thread.
            end_child(self._process, timeout=0.0)
            raise
        self._start = None  # type: ignore[assignment]
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await asyncio.to_thread(self._stop)

    def _stop(self) -> None:
        try:
            if self._process.is_alive():
                with self._lock:
                    self._conn.send(("stop",))
        except OSError:
            pass
        end_child(self._process, timeout=10)
        self._conn.close()

    def _call(self, request: tuple[Any, ...], what: str) -> Any:
        with self._lock:
            try:
                self._conn.send(request)
                status, value = self._conn.recv()
            except (EOFError, OSError) as exc:
                code = self._process.exitcode
                raise WorkerFailed(
                    f"the EC worker process ended while {what} (exit code {code}: {exc!r})"
                ) from None
        if status != "ok":
            raise WorkerFailed(f"the EC worker failed while {what}: {value}")
        return value

    async def iterate(
        self,
        x: NDArray[np.float64],
        vehicles: list[int],
        points: NDArray[np.float64],
        values: NDArray[np.float64],
        flight: InFlight | None = None,
        leg: Leg | None = None,
    ) -> Thought:
        """One iteration in the child (see :func:`think`); the loop keeps running meanwhile."""
        request = ("iterate", x, list(vehicles), points, values, flight, leg)
        thought: Thought = await asyncio.to_thread(self._call, request, "iterating")
        return thought

    async def fetch(self) -> tuple[ECCore, np.random.Generator]:
        """The child's core and random stream as they are now (for the summary)."""
        state: tuple[ECCore, np.random.Generator] = await asyncio.to_thread(
            self._call, ("fetch",), "handing its state back"
        )
        return state
