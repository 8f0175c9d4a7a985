"""In-memory flights: mission runner, fleet link and simulator over one network, on virtual time.

The simulator and the mission share a :class:`~ecfleet.fleet.mavlink.memnet.MemoryNetwork`
and a :class:`~ecfleet.fleet.mavlink.clock.ScaledClock` at speed-up 1 under a
:class:`~ecfleet.fleet.mavlink.virtual_time.VirtualTimeLoop`: a whole mission runs as fast as
the CPU allows and the same way for the same seed. Estimation and planning run inline.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Callable, Coroutine
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from ecfleet.fleet.mavlink import virtual_time
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.memnet import MemoryNetwork
from ecfleet.fleet.sim.config import SimConfig
from ecfleet.fleet.sim.simulator import FleetSimulator
from ecfleet.fleet.sim.vehicle import VehicleTruth
from ecfleet.missions.files.config import MissionSpec
from ecfleet.missions.run import sim_setup
from ecfleet.missions.run.progress import Progress
from ecfleet.missions.run.runner import run_mission

T = TypeVar("T")

TICK = 0.1  # s between simulator steps (physics runs at 50 Hz in between)

# A side task beside the mission: it gets the simulator and the network (to kill, block, inject).
Side = Callable[[FleetSimulator, MemoryNetwork], Coroutine[Any, Any, object]]


def short_mission() -> dict[str, Any]:
    """Overrides of the paper example for a short two-vehicle mission (a fresh dict each call).

    A fixed prior and a threshold that switches at once: Phase I ends after its first
    iteration.

    Returns
    -------
    dict
        Mission-file tables, for :func:`~ecfleet.missions.files.config.load_mission`.
    """
    return {
        "vehicles": {"count": 2},
        "estimator": {
            "kernel_variance": 1.0,
            "kernel_width": 200.0,
            "noise_variance": 0.25,
            "prior_mean": 0.0,
        },
        "planner": {"threshold": 0.9999999999, "max_iterations": 400},
    }


async def inline(fn: Callable[[], T]) -> T:
    """Run ``fn`` on the event loop's thread: the mission's offload for deterministic runs."""
    return fn()


@dataclass
class Airfield:
    """A simulator flying on an in-memory network, and what a mission needs to fly against it.

    Attributes
    ----------
    clock : ScaledClock
        The simulator's and the mission's clock (virtual, speed-up 1).
    net : MemoryNetwork
    sim : FleetSimulator
    seed : int
        The mission's default seed.
    truth : dict of int to VehicleTruth
        Every vehicle's true state as the airfield closed (empty before).
    """

    clock: ScaledClock
    net: MemoryNetwork
    sim: FleetSimulator
    seed: int
    truth: dict[int, VehicleTruth] = field(default_factory=dict)

    def mission(
        self,
        spec: MissionSpec,
        out: Path,
        *,
        rng: np.random.Generator | None = None,
        progress: Progress | None = None,
        **kwargs: Any,
    ) -> Coroutine[Any, Any, dict[str, Any]]:
        """:func:`~ecfleet.missions.run.runner.run_mission` of ``spec`` against this airfield.

        Parameters
        ----------
        spec : MissionSpec
        out : Path
            The mission's output folder; it must exist.
        rng : numpy.random.Generator, optional
            Default: seeded with :attr:`seed`.
        progress : Progress, optional
            Default: quiet.
        **kwargs
            Further ``run_mission`` arguments (``reference``, ``outcome``, ``resume``, ...).

        Returns
        -------
        coroutine
            Of the mission's summary.
        """
        return run_mission(
            spec,
            out_dir=out,
            clock=self.clock,
            rng=rng if rng is not None else np.random.default_rng(self.seed),
            progress=progress if progress is not None else Progress(quiet=True),
            bind=self.net.bind,
            offload=inline,
            **kwargs,
        )

    def _record_truth(self) -> None:
        self.truth = {v: self.sim.truth(v) for v in self.sim.vehicle_ids}


@contextlib.asynccontextmanager
async def airfield(
    cfg: SimConfig,
    seed: int,
    *,
    net: MemoryNetwork | None = None,
    tick: float | None = TICK,
    sim_seed: int | None = None,
    sim_delay: float = 0.0,
) -> AsyncIterator[Airfield]:
    """Run the simulator of ``cfg`` on an in-memory network for the body of the ``async with``.

    Must run under :func:`ecfleet.fleet.mavlink.virtual_time.run`.

    Parameters
    ----------
    cfg : SimConfig
    seed : int
        The mission's seed; the simulator's noise is drawn from ``sim_seed``.
    net : MemoryNetwork, optional
        Default: a new one.
    tick : float or None
        Simulator tick in seconds; None for the simulator's default at speed-up 1.
    sim_seed : int, optional
        Default: ``seed + 1``.
    sim_delay : float
        Seconds before the simulator starts. With 0 the body starts once every vehicle is
        ready; otherwise at once, and the vehicles appear ``sim_delay`` seconds later.

    Yields
    ------
    Airfield
    """
    clock = ScaledClock(1.0)  # virtual: real-time floors (loss, replies) are loop seconds
    clock.now()
    net = net if net is not None else MemoryNetwork()
    rng = np.random.default_rng(seed + 1 if sim_seed is None else sim_seed)
    sim = FleetSimulator(cfg, clock=clock, rng=rng, tick_interval=tick, bind=net.bind)
    here = Airfield(clock, net, sim, seed)
    if not sim_delay:
        async with sim:
            await sim.wait_ready()
            try:
                yield here
            finally:
                here._record_truth()
        return
    closing = asyncio.Event()

    async def later() -> None:
        await asyncio.sleep(sim_delay)
        async with sim:
            await closing.wait()
            here._record_truth()

    task = asyncio.create_task(later())
    try:
        yield here
    finally:
        closing.set()
        await task


@dataclass
class Flight:
    """What one in-memory mission left behind.

    Attributes
    ----------
    summary : dict
        The mission's summary (also after an error).
    error : BaseException or None
        What ``run_mission`` raised, if anything.
    truth : dict of int to VehicleTruth
        Every vehicle's true state when the mission ended.
    sim : FleetSimulator
        The simulator, closed (its counters remain).
    net : MemoryNetwork
    """

    summary: dict[str, Any]
    error: BaseException | None
    truth: dict[int, VehicleTruth]
    sim: FleetSimulator
    net: MemoryNetwork


def fly(
    spec: MissionSpec,
    out: Path,
    seed: int,
    *,
    cfg: SimConfig | None = None,
    side: Side | None = None,
    net: MemoryNetwork | None = None,
    tick: float | None = TICK,
    sim_seed: int | None = None,
    sim_delay: float = 0.0,
    **mission: Any,
) -> Flight:
    """Fly ``spec`` against a simulator in memory, on virtual time, and report how it went.

    Parameters
    ----------
    spec : MissionSpec
    out : Path
        The mission's output folder (created if missing).
    seed : int
        The mission's seed.
    cfg : SimConfig, optional
        The simulator; default the one ``ecfleet sim --config`` builds for ``spec``.
    side : callable, optional
        Runs beside the mission from its start, cancelled when it ends; an exception it
        raises fails the flight.
    net, tick, sim_seed, sim_delay
        As for :func:`airfield`.
    **mission
        Further ``run_mission`` arguments (``reference``, ``connect_timeout``, ...).

    Returns
    -------
    Flight
    """
    out.mkdir(parents=True, exist_ok=True)
    cfg = cfg if cfg is not None else sim_setup.sim_config(spec)

    async def main() -> Flight:
        outcome: dict[str, Any] = {}
        error: BaseException | None = None
        async with airfield(
            cfg, seed, net=net, tick=tick, sim_seed=sim_seed, sim_delay=sim_delay
        ) as here:
            beside = asyncio.create_task(side(here.sim, here.net)) if side is not None else None
            try:
                await here.mission(spec, out, outcome=outcome, **mission)
            except Exception as exc:  # the caller inspects it
                error = exc
            if beside is not None:
                beside.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await beside
        return Flight(outcome["summary"], error, here.truth, here.sim, here.net)

    return virtual_time.run(main())
