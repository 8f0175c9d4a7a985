"""The mission runner, the real fleet link and the real simulator in one process, over in-memory links.

Everything runs on a virtual-time event loop, so a run is deterministic for its seed and takes
a few real seconds however long it flies.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ecfleet.fleet.mavlink.codec import MavlinkCodec, mavlink
from ecfleet.fleet.mavlink.memnet import MemoryNetwork
from ecfleet.fleet.sim.config import SimConfig
from ecfleet.fleet.sim.simulator import FleetSimulator
from ecfleet.logs.reader import MissionLogReader
from ecfleet.missions.cli.exits import exit_code
from ecfleet.missions.examples import example_path
from ecfleet.missions.files.config import MissionSpec, load_mission
from ecfleet.missions.run import sim_setup
from ecfleet.missions.run.outcome import MissionAborted
from ecfleet.missions.run.resume import load_continuation
from ecfleet.missions.run.simulate import run_simulation
from ecfleet.records import IterationRecord

from support.harness import fly


def mission(tmp_path: Path, count: int, **tables: dict[str, Any]) -> MissionSpec:
    """The shipped paper example with ``count`` vehicles and the given table overrides."""
    overrides: dict[str, Any] = {"vehicles": {"count": count}}
    for name, table in tables.items():
        overrides[name] = overrides.get(name, {}) | table
    return load_mission(example_path("paper.toml"), overrides)


def sim_config(spec: MissionSpec, starts: np.ndarray, noise_std: float) -> SimConfig:
    """The simulator of ``spec`` (as ``ecfleet sim --config`` builds it), spawned at ``starts``."""
    cfg = sim_setup.sim_config(spec)
    vehicles = tuple(
        dataclasses.replace(v, start_north=float(n), start_east=float(e))
        for v, (n, e) in zip(cfg.vehicles, starts, strict=True)
    )
    return dataclasses.replace(cfg, vehicles=vehicles, noise_std=noise_std)


def starts_of(spec: MissionSpec, rng: np.random.Generator) -> np.ndarray:
    """Distinct spawn points inside the example's 100 m square, at least 8 m apart."""
    pts: list[np.ndarray] = []
    while len(pts) < spec.vehicles.count:
        p = rng.uniform(10.0, 90.0, size=2)
        if all(np.linalg.norm(p - q) >= 8.0 for q in pts):
            pts.append(p)
    return np.array(pts)


class Records:
    """A log sink for :func:`run_simulation` that keeps the iteration records."""

    def __init__(self) -> None:
        self.iterations: list[IterationRecord] = []

    def iteration(self, time: float, record: IterationRecord) -> None:
        self.iterations.append(record)

    def event(self, *args: Any) -> None: ...
    def measurement(self, *args: Any) -> None: ...
    def estimate(self, *args: Any) -> None: ...
    def partition(self, *args: Any) -> None: ...


def logged_iterations(summary: dict[str, Any]) -> list[dict[str, Any]]:
    with MissionLogReader(Path(summary["log_path"])) as reader:
        return [m.data for m in reader.messages("/ec/iteration")]


# The default asynchronous planner, and a synchronous one that reads on arrival.
SHARED = {
    "info": ({"max_iterations": 3}, {"arrival_tolerance": 0.05}),
    "maxvar": (
        {"max_iterations": 3, "name": "maxvar"},
        {"arrival_tolerance": 0.05, "sampling": "arrival"},
    ),
}


@pytest.mark.parametrize("planner", list(SHARED))
def test_simulate_and_mission_run_share_the_first_iterations(
    tmp_path: Path, seed: int, planner: str
) -> None:
    rng = np.random.default_rng(seed)
    planner_table, mission_table = SHARED[planner]
    spec = mission(tmp_path, 4, planner=planner_table, mission=mission_table)
    assert spec.planner.name == planner
    starts = starts_of(spec, rng)
    spec = dataclasses.replace(
        spec, vehicles=dataclasses.replace(spec.vehicles, starts=tuple(map(tuple, starts)))
    )
    assert spec.truth is not None
    ideal_spec = dataclasses.replace(spec, truth=dataclasses.replace(spec.truth, noise_std=0.0))
    ideal = Records()
    run_simulation(ideal_spec, np.random.default_rng(seed), log=ideal, reference=None)
    flight = fly(spec, tmp_path / "out", seed, cfg=sim_config(spec, starts, noise_std=0.0))
    summary, error = flight.summary, flight.error
    assert error is None and not summary["completed"]  # stopped at max_iterations = 3
    # The runner's decisions are the EC core's on the runner's inputs: the log replays
    # (every replayed target within 1e-6 m of the logged one, or the log is refused).
    assert load_continuation(summary["log_path"], 1.0).k == 3
    flown = logged_iterations(summary)
    assert [it["k"] for it in flown] == [r.k for r in ideal.iterations] == [1, 2, 3]
    # Both start from one reading per vehicle at the start formation.
    assert flown[0]["measurements"] == ideal.iterations[0].measurements == 4
    t0 = flown[0].get("flight_time")
    parted = False
    for it, ref in zip(flown, ideal.iterations, strict=True):
        assert it["phase"] == ref.phase and it["vehicles"] == list(ref.vehicles)
        assert it["a"] == pytest.approx(ref.a, abs=0.02)
        if planner == "info":  # planned in flight, a plan_period apart from the first round
            assert ref.flight_time is not None and t0 is not None
            assert it["flight_time"] - t0 == pytest.approx(ref.flight_time, abs=1e-3)
        else:
            assert "flight_time" not in it
        if parted:
            continue
        # The inputs: the vehicles fly within a few centimetres of the ideal agents (at rest
        # within arrival_tolerance, or on the same reference tracks) and, asynchronously, to
        # the same goals at nearly the same velocities.
        pos = np.array([(p["north"], p["east"]) for p in it["positions"]])
        assert np.abs(pos - ref.positions).max() < 0.2
        if planner == "info":
            assert ref.goals is not None and ref.velocities is not None
            goals = np.array([(p["north"], p["east"]) for p in it["goals"]])
            assert np.abs(goals - ref.goals).max() < 0.2
            vel = np.array([(p["v_north"], p["v_east"]) for p in it["velocities"]])
            assert np.abs(vel - ref.velocities).max() < 0.5
        # The decisions: the same targets, as the planner draws the same random numbers,
        # unless those centimetres tip a discontinuous choice (two goals that score alike,
        # the maximum of a flat variance): from there on the runs part ways.
        tgt = np.array([(p["north"], p["east"]) for p in it["targets"]])
        parted = bool(np.abs(tgt - ref.targets).max() >= 1.0)


def logged_measurements(summary: dict[str, Any]) -> list[tuple[Any, ...]]:
    with MissionLogReader(Path(summary["log_path"])) as reader:
        return [
            (m.data["k"], m.data["vehicle"], m.data["north"], m.data["east"], m.data["value"])
            for m in reader.messages("/ec/measurements")
        ]


@pytest.mark.parametrize("planner", ["info", "maxvar"])
def test_same_seed_same_mission(tmp_path: Path, seed: int, planner: str) -> None:
    if planner == "info":  # the default: planned in flight, every reading on the way
        spec = mission(tmp_path, 3, planner={"max_iterations": 4})
    else:  # synchronous, the paper's one reading per vehicle on arrival
        spec = mission(
            tmp_path,
            3,
            planner={"max_iterations": 2, "name": planner},
            mission={"sampling": "arrival"},
        )
    assert spec.planner.name == planner
    starts = starts_of(spec, np.random.default_rng(seed))
    runs = [
        fly(spec, tmp_path / f"run{i}", seed, cfg=sim_config(spec, starts, 0.5)).summary
        for i in range(2)
    ]
    a, b = (logged_iterations(s) for s in runs)
    keys = ("k", "positions", "targets", "a", "measurements", "velocities", "goals", "flight_time")
    assert [[x.get(key) for key in keys] for x in a] == [[x.get(key) for key in keys] for x in b]
    assert len(a) == spec.planner.max_iterations
    readings = [logged_measurements(s) for s in runs]
    assert readings[0] == readings[1]
    assert runs[0]["measurements"] == runs[1]["measurements"] == len(readings[0])
    assert a[-1]["measurements"] == len(readings[0])
    if planner == "maxvar":
        assert len(readings[0]) == 6  # 3 vehicles x 2 iterations
    else:  # one per vehicle at the start, then what the sensors read in flight
        assert [m[0] for m in readings[0]].count(1) == 3 and len(readings[0]) > 6
        assert all("flight_time" in x for x in a)


def test_vehicle_silenced_past_the_loss_timeout_is_readopted_and_every_vehicle_lands(
    tmp_path: Path, seed: int
) -> None:
    # A higher threshold than the example's: Phase II (and the end) comes in a few dozen iterations.
    spec = mission(tmp_path, 4, planner={"name": "maxvar", "threshold": 0.6, "max_iterations": 80})
    starts = starts_of(spec, np.random.default_rng(seed))
    cfg = sim_config(spec, starts, 0.5)
    silenced: dict[str, float] = {}

    async def silence_vehicle_4(sim: FleetSimulator, net: MemoryNetwork) -> None:
        address = sim.local_address(4)
        # Wait until it flies in offboard, then cut its link for 6 s (loss timeout: 3 s). Early
        # and short enough that it is back well before the shortest mission ends (one seed's
        # ended 3 s after a silence that began 15 s into offboard, with vehicle 4 still out).
        while not (sim.truth(4).armed and sim.vehicle(4).mode == "OFFBOARD"):
            await sim.clock.sleep(0.5)
        await sim.clock.sleep(5.0)
        net.block(address)
        silenced["at"] = sim.clock.now()
        await sim.clock.sleep(6.0)
        net.unblock(address)

    flight = fly(spec, tmp_path / "out", seed, cfg=cfg, side=silence_vehicle_4)
    summary, error, truth = flight.summary, flight.error, flight.truth
    assert "at" in silenced
    assert error is None, error
    assert summary["completed"]
    assert summary["vehicles_lost"] == [] and summary["vehicles_not_down"] == []
    for v, t in truth.items():
        assert t.landed and not t.armed, (v, t)
    assert all(st["state"] == "landed" for st in summary["vehicles"].values())
    with MissionLogReader(Path(summary["log_path"])) as reader:
        events = [(m.data.get("name"), m.data.get("message")) for m in reader.messages("/events")]
        last = list(reader.messages("/ec/iteration"))[-1].data
    names = [name for name, _ in events]
    # Dropped while silent; heard again in the air (in HOLD after the offboard-loss failsafe,
    # 1 s without setpoints), put back into OFFBOARD and into the partition: never sent home.
    assert "vehicle_dropped" in names and "vehicle_back" in names
    assert "vehicle_home" not in names
    back = next(text for name, text in events if name == "vehicle_back")
    assert "in the air, armed, mode HOLD" in back
    assert 4 in [p["vehicle"] for p in last["positions"]]


def test_abort_below_min_vehicles_names_the_cause_and_lands_the_rest(
    tmp_path: Path, seed: int
) -> None:
    spec = mission(tmp_path, 3, planner={"name": "maxvar"}, mission={"min_vehicles": 3})
    cfg = sim_config(spec, starts_of(spec, np.random.default_rng(seed)), 0.5)

    async def kill_vehicle_2(sim: FleetSimulator, net: MemoryNetwork) -> None:
        while sim.vehicle(2).mode != "OFFBOARD":
            await sim.clock.sleep(0.5)
        await sim.clock.sleep(20.0)
        sim.kill(2)

    flight = fly(spec, tmp_path / "out", seed, cfg=cfg, side=kill_vehicle_2)
    summary, error, truth = flight.summary, flight.error, flight.truth
    assert isinstance(error, MissionAborted)
    assert "only 2 vehicles left, below mission.min_vehicles = 3" in str(error)
    assert summary["error"] == str(error) and not summary["completed"]
    assert summary["vehicles_not_down"] == [2]
    for v in (1, 3):
        assert truth[v].landed and not truth[v].armed
        assert summary["vehicles"][str(v)]["state"] == "landed"


def test_spawn_outside_the_domain_is_flown_into_it(tmp_path: Path, seed: int) -> None:
    spec = mission(tmp_path, 2, planner={"name": "maxvar", "max_iterations": 2})
    starts = starts_of(spec, np.random.default_rng(seed))
    starts[0] = (-6.0, 50.0)  # 6 m south of the domain's edge
    flight = fly(spec, tmp_path / "out", seed, cfg=sim_config(spec, starts, 0.5))
    summary, error = flight.summary, flight.error
    assert error is None
    first = logged_iterations(summary)[0]
    p = first["positions"][0]
    assert p["north"] == pytest.approx(0.0, abs=spec.flight.arrival_tolerance + 0.1)
    assert p["east"] == pytest.approx(50.0, abs=1.0)


def test_lossy_links_still_fly_the_mission(tmp_path: Path, seed: int) -> None:
    spec = mission(tmp_path, 3, planner={"name": "maxvar", "max_iterations": 3})
    cfg = sim_config(spec, starts_of(spec, np.random.default_rng(seed)), 0.5)
    net = MemoryNetwork()
    faults: list[Any] = []

    async def lossy(sim: FleetSimulator, net: MemoryNetwork) -> None:
        rng = np.random.default_rng(seed + 7)
        for v in sim.vehicle_ids:
            faults.append(net.faults(sim.local_address(v), rng, loss=0.1, corruption=0.02))

    flight = fly(spec, tmp_path / "out", seed, cfg=cfg, side=lossy, net=net)
    summary, error, truth = flight.summary, flight.error, flight.truth
    assert error is None
    assert summary["iterations_total"] == 3 and summary["vehicles_not_down"] == []
    assert sum(f.dropped for f in faults) > 0 and sum(f.corrupted for f in faults) > 0
    assert all(t.landed and not t.armed for t in truth.values())
    assert math.isfinite(summary["max_variance"])


def test_packets_forged_with_a_vehicles_id_reach_nothing_and_every_vehicle_lands(
    tmp_path: Path, seed: int
) -> None:
    spec = mission(tmp_path, 3, planner={"name": "maxvar", "max_iterations": 4})
    cfg = sim_config(spec, starts_of(spec, np.random.default_rng(seed)), 0.5)
    net = MemoryNetwork()
    heard: list[bytes] = []
    sent = [0]

    async def inject(sim: FleetSimulator, net: MemoryNetwork) -> None:
        """From a foreign address, claim to be vehicle 2: heartbeats, positions and a huge reading."""
        link = await net.bind(spec.vehicles.host, 0)
        codec = MavlinkCodec(2, 1)

        async def listen() -> None:
            while True:
                data, _ = await link.recv()
                heard.append(data)

        listener = asyncio.create_task(listen())
        while sim.vehicle(2).mode != "OFFBOARD":  # discovered and flying: now take it over
            await sim.clock.sleep(0.5)
        try:
            gcs = (spec.vehicles.host, spec.ports[1])
            while True:
                ms = int(sim.clock.now() * 1000)
                for msg in (
                    mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3),
                    mavlink.MAVLink_local_position_ned_message(ms, 500.0, 500.0, -10.0, 0, 0, 0),
                    mavlink.MAVLink_named_value_float_message(ms, b"FIELD", 1.0e6),
                ):
                    link.send(codec.encode(msg), gcs)
                    sent[0] += 1
                await sim.clock.sleep(0.5)
        finally:
            listener.cancel()

    flight = fly(spec, tmp_path / "out", seed, cfg=cfg, side=inject, net=net)
    summary, error, truth = flight.summary, flight.error, flight.truth
    assert error is None, error
    assert sent[0] > 50 and heard == []  # no setpoint, command or heartbeat went to the injector
    assert summary["vehicles_not_down"] == [] and summary["vehicles_lost"] == []
    assert all(t.landed and not t.armed for t in truth.values())
    with MissionLogReader(Path(summary["log_path"])) as reader:
        values = [m.data["value"] for m in reader.messages("/ec/measurements")]
        positions = [
            (p["north"], p["east"])
            for m in reader.messages("/ec/iteration")
            for p in m.data["positions"]
        ]
    assert len(values) == summary["measurements"] and max(values) < 1.0e5
    assert all(0.0 <= n <= 100.0 and 0.0 <= e <= 100.0 for n, e in positions)


def test_a_second_source_for_one_system_id_stops_preflight(tmp_path: Path, seed: int) -> None:
    spec = mission(tmp_path, 2, planner={"name": "maxvar", "max_iterations": 2})
    cfg = sim_config(spec, starts_of(spec, np.random.default_rng(seed)), 0.5)

    async def impostor(sim: FleetSimulator, net: MemoryNetwork) -> None:
        link = await net.bind(spec.vehicles.host, 0)
        codec = MavlinkCodec(1, 1)
        while True:
            heartbeat = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)
            link.send(codec.encode(heartbeat), (spec.vehicles.host, spec.ports[0]))
            await sim.clock.sleep(0.2)

    flight = fly(spec, tmp_path / "out", seed, cfg=cfg, side=impostor)
    summary, error, truth = flight.summary, flight.error, flight.truth
    assert error is not None and exit_code(error) == 2
    assert "system id 1" in str(error) or "system id 1" in summary["error"]
    assert summary["iterations_total"] == 0 and summary["vehicles_not_down"] == []
    assert not any(t.armed for t in truth.values())


@pytest.mark.slow  # eight vehicles, twelve iterations
@pytest.mark.parametrize("planner", ["paper", "maxvar"])
def test_synchronous_planners_keep_the_vehicles_apart(
    tmp_path: Path, seed: int, planner: str
) -> None:
    """Each leg to the targets is flown on references kept 1.2 x mission.separation apart."""
    spec = mission(tmp_path, 8, planner={"name": planner, "max_iterations": 12})
    assert spec.flight.separation == 5.0
    starts = starts_of(spec, np.random.default_rng(seed))
    flight = fly(spec, tmp_path / "out", seed, cfg=sim_config(spec, starts, noise_std=0.5))
    summary, error = flight.summary, flight.error
    assert error is None
    assert summary["iterations_total"] >= 5
    # Vehicles lag their references by up to a metre in a turn (the demo test allows as much).
    assert summary["min_separation_m"] >= 0.8 * spec.flight.separation, summary["min_separation_m"]
