"""A mission flown against the simulator in one process: in-memory links, virtual time, link faults."""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ecfleet.fleet.mavlink import virtual_time
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.memnet import MemoryNetwork
from ecfleet.fleet.mavlink.transport import NO_FAULTS, Faults, FaultyLink
from ecfleet.fleet.sim.simulator import FleetSimulator, VehicleTruth
from ecfleet.logs.reader import MissionLogReader
from ecfleet.logs.topics import COMMANDS, EVENTS
from ecfleet.missions.ec.core import ReferenceFn
from ecfleet.missions.files.config import MissionSpec
from ecfleet.missions.run.progress import Progress
from ecfleet.missions.run.runner import run_mission
from ecfleet.missions.run.sim_setup import sim_config

__all__ = ["MemoryFlight", "fly_in_memory"]

# Sim seconds between simulator steps (physics runs at 50 Hz in between).
TICK = 0.1

# Runs beside the mission with the simulator (e.g. restarts a vehicle); cancelled when it ends.
Scenario = Callable[[FleetSimulator], Coroutine[Any, Any, None]]


@dataclass
class MemoryFlight:
    """What one in-memory mission left behind.

    Attributes
    ----------
    summary : dict
        The mission summary (as ``ecfleet mission run --json`` prints it).
    error : BaseException or None
        What stopped the mission, if anything did.
    truth : dict[int, VehicleTruth]
        Every vehicle's true final state.
    sent, received : dict[str, int]
        The simulator's fault counters summed over its links (``seen``, ``dropped``,
        ``duplicated``): what the vehicles sent, and what was sent to them.
    retries : int
        Command retransmissions (attempt > 1) in the log.
    events : list of str
        Names of the logged events, in order.
    """

    summary: dict[str, Any]
    error: BaseException | None
    truth: dict[int, VehicleTruth]
    sent: dict[str, int]
    received: dict[str, int]
    retries: int
    events: list[str]


async def _inline(fn: Callable[[], Any]) -> Any:
    return fn()


def _totals(links: list[FaultyLink], direction: str) -> dict[str, int]:
    out = {"seen": 0, "dropped": 0, "duplicated": 0}
    for link in links:
        stats = getattr(link, direction)
        for key in out:
            out[key] += getattr(stats, key)
    return out


def fly_in_memory(
    spec: MissionSpec,
    out_dir: Path,
    seed: int,
    faults: Faults = NO_FAULTS,
    scenario: Scenario | None = None,
    reference: ReferenceFn | None = None,
    network: MemoryNetwork | None = None,
) -> MemoryFlight:
    """Fly ``spec`` against its simulator over an in-memory network on virtual time.

    Deterministic for its arguments, and a few real seconds however long it flies.

    Parameters
    ----------
    spec : MissionSpec
        The mission; its simulator is built as ``ecfleet sim --config`` builds it.
    out_dir : Path
        Where ``mission.mcap`` goes (created if needed).
    seed : int
        Seeds the mission (``seed``), the sensor noise (``seed + 1``) and the faults
        (``seed + 2``).
    faults : Faults
        Applied to every vehicle link, each direction (``ecfleet sim --loss``).
    scenario : callable, optional
        ``await scenario(sim)`` runs beside the mission.
    reference : callable, optional
        Best-known coverage for the cost ratio (None: no ratio).
    network : MemoryNetwork, optional
        The network to fly on (e.g. one a scenario forges packets on); default a new one.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    cfg = replace(sim_config(spec), faults=faults, fault_seed=seed + 2)
    net = network if network is not None else MemoryNetwork()

    async def main() -> MemoryFlight:
        clock = ScaledClock(1.0)  # virtual: real-time floors (loss, replies) are loop seconds
        outcome: dict[str, Any] = {}
        error: BaseException | None = None
        sim = FleetSimulator(
            cfg, clock=clock, rng=np.random.default_rng(seed + 1), tick_interval=TICK, bind=net.bind
        )
        async with sim, asyncio.TaskGroup() as tg:
            await sim.wait_ready()
            side = tg.create_task(scenario(sim)) if scenario is not None else None
            try:
                await run_mission(
                    spec,
                    out_dir=out_dir,
                    clock=clock,
                    rng=np.random.default_rng(seed),
                    progress=Progress(quiet=True),
                    bind=net.bind,
                    offload=_inline,
                    reference=reference,
                    outcome=outcome,
                )
            except Exception as exc:  # part of the outcome: the caller inspects it
                error = exc
            if side is not None:
                side.cancel()
            truth = {v: sim.truth(v) for v in sim.vehicle_ids}
            faulty = sim.faulty_links
        if "summary" not in outcome:  # it failed before it could account for anything
            raise error if error is not None else RuntimeError("the mission left no summary")
        summary = outcome["summary"]
        retries, events = _read_log(Path(summary["log_path"]))
        return MemoryFlight(
            summary,
            error,
            truth,
            _totals(faulty, "sent"),
            _totals(faulty, "received"),
            retries,
            events,
        )

    return virtual_time.run(main())


def _read_log(path: Path) -> tuple[int, list[str]]:
    with MissionLogReader(path) as reader:
        retries = sum(
            1
            for m in reader.messages(COMMANDS)
            if m.data.get("result") is None and m.data.get("attempt", 1) > 1
        )
        events = [str(m.data.get("name")) for m in reader.messages(EVENTS)]
    return retries, events
