"""The EC worker process runs the same iterations as the in-process core, and fails in one line."""

from __future__ import annotations

import asyncio
import multiprocessing
import multiprocessing.process

import numpy as np
import pytest

from ecfleet.missions.ec.core import ECCore, partition_of, run_streams
from ecfleet.missions.examples import example_path
from ecfleet.missions.files.build import build_model
from ecfleet.missions.files.config import load_mission
from ecfleet.missions.run.ecworker import ECWorker, InFlight, WorkerFailed, think

# Slow: every test starts the EC worker as a child process.
pytestmark = pytest.mark.slow

ITERATIONS = 6


def _starts(core: ECCore, seed: int, n: int) -> np.ndarray:
    """``n`` start positions drawn in the 100 m example domain (the same for the same seed)."""
    return core.model.domain.nearest(np.random.default_rng([seed, 2]).uniform(0, 100, (n, 2)))


def _measure(rng: np.random.Generator, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One reading per vehicle where it stands, with values from the test's stream."""
    return x.copy(), rng.normal(10.0, 3.0, size=len(x))


def test_worker_iterations_equal_the_in_process_core(seed: int) -> None:
    spec = load_mission(example_path("paper.toml"))
    assert spec.planner.name == "info"  # the default planner: asynchronous, replanned in flight
    period = spec.planner.plan_period
    vehicles = list(spec.vehicle_ids)
    here = ECCore(build_model(spec, "exact"))
    here_rng = run_streams(np.random.default_rng(seed)).planner
    start = ECCore(build_model(spec, "exact"))
    start_rng = run_streams(np.random.default_rng(seed)).planner

    def flown(k: int, x: np.ndarray, thought: tuple | None) -> tuple[np.ndarray, InFlight]:
        """Where the fleet is at round ``k``: on the last round's references, aiming at its targets."""
        if thought is None:
            return x, (np.zeros_like(x), x.copy(), 0.0)
        plan, trajectory = thought[0], thought[4]
        p, v = trajectory.at(k * period)
        return p, (v, plan.targets.copy(), k * period)

    async def fly() -> tuple[list, ECCore, np.random.Generator]:
        thoughts: list = []
        readings = np.random.default_rng([seed, 1])
        x = _starts(start, seed, len(vehicles))
        async with ECWorker(start, start_rng) as worker:
            for k in range(ITERATIONS):
                x, flight = flown(k, x, thoughts[-1] if thoughts else None)
                points, values = _measure(readings, x)
                thoughts.append(await worker.iterate(x, vehicles, points, values, flight))
            core, rng = await worker.fetch()
        return thoughts, core, rng

    remote, core, rng = asyncio.run(fly())
    readings = np.random.default_rng([seed, 1])
    x = _starts(here, seed, len(vehicles))
    previous = None
    for k, (plan, record, cells, posterior, trajectory) in enumerate(remote):
        x, flight = flown(k, x, previous)
        points, values = _measure(readings, x)
        previous = think(here, here_rng, x, vehicles, points, values, flight)
        mine, mine_record, mine_cells, mine_posterior, mine_trajectory = previous
        assert plan.k == mine.k == k + 1 and plan.phase == mine.phase
        np.testing.assert_array_equal(plan.targets, mine.targets)
        np.testing.assert_array_equal(record.positions, mine_record.positions)
        np.testing.assert_array_equal(record.velocities, flight[0])
        np.testing.assert_array_equal(record.goals, flight[1])
        assert record.flight_time == mine_record.flight_time == k * period
        assert posterior is not None and mine_posterior is not None  # estimate_interval = 1
        np.testing.assert_array_equal(posterior[0], mine_posterior[0])
        np.testing.assert_array_equal(posterior[1], mine_posterior[1])
        assert [c.equals(d) for c, d in zip(cells, mine_cells, strict=True)] == [True] * len(cells)
        # The reference motion lives in the worker too: the same trajectories from the same time.
        assert trajectory is not None and mine_trajectory is not None
        assert trajectory.times[0] == k * period
        np.testing.assert_array_equal(trajectory.times, mine_trajectory.times)
        np.testing.assert_array_equal(trajectory.positions, mine_trajectory.positions)
        np.testing.assert_array_equal(trajectory.velocities, mine_trajectory.velocities)
    # The fetched core is the worker's final state: it continues exactly like ours.
    assert core.model.planner.k == here.model.planner.k == ITERATIONS
    assert core.model.estimator.n_measurements_ == here.model.estimator.n_measurements_
    assert rng.bit_generator.state == here_rng.bit_generator.state
    assert len(partition_of(core.model, remote[-1][1])) == len(vehicles)


def test_a_synchronous_planner_gets_no_trajectory_from_the_worker(seed: int) -> None:
    spec = load_mission(example_path("paper.toml"), {"planner": {"name": "maxvar"}})
    vehicles = list(spec.vehicle_ids)
    here = ECCore(build_model(spec, "exact"))
    here_rng = run_streams(np.random.default_rng(seed)).planner
    start = ECCore(build_model(spec, "exact"))
    start_rng = run_streams(np.random.default_rng(seed)).planner
    x = _starts(here, seed, len(vehicles))
    points, values = _measure(np.random.default_rng([seed, 1]), x)

    async def fly() -> tuple:
        async with ECWorker(start, start_rng) as worker:
            return await worker.iterate(x, vehicles, points, values)

    plan, record, _, _, trajectory = asyncio.run(fly())
    mine, mine_record, _, _, mine_trajectory = think(here, here_rng, x, vehicles, points, values)
    assert trajectory is None and mine_trajectory is None
    assert record.flight_time is None and record.velocities is None
    np.testing.assert_array_equal(plan.targets, mine.targets)
    np.testing.assert_array_equal(plan.targets, record.targets)


def test_a_failing_iteration_is_one_line_and_the_worker_stays_usable(seed: int) -> None:
    spec = load_mission(example_path("paper.toml"))
    core = ECCore(build_model(spec, "exact"))
    rng = run_streams(np.random.default_rng(seed)).planner

    async def fly() -> tuple[str, int]:
        x = _starts(core, seed, len(spec.vehicle_ids))
        async with ECWorker(core, rng) as worker:
            with pytest.raises(WorkerFailed) as info:  # readings at 3-D points
                await worker.iterate(x, list(spec.vehicle_ids), np.ones((len(x), 3)), x[:, 0])
            fetched, _ = await worker.fetch()
            return str(info.value), fetched.model.planner.k

    message, k = asyncio.run(fly())
    assert message.startswith("the EC worker failed while iterating: ") and "\n" not in message
    assert k == 0


def test_the_posterior_comes_back_only_for_the_iterations_whose_grid_is_logged(seed: int) -> None:
    spec = load_mission(example_path("paper.toml"), {"log": {"estimate_interval": 3}})
    assert spec.log["estimate_interval"] == 3
    vehicles = list(spec.vehicle_ids)
    core = ECCore(build_model(spec, "exact"))
    rng = run_streams(np.random.default_rng(seed)).planner
    readings = np.random.default_rng([seed, 1])
    x = _starts(core, seed, len(vehicles))
    sent, expected = {}, {}
    for _ in range(ITERATIONS):
        plan, record, _, posterior, _ = think(core, rng, x, vehicles, *_measure(readings, x))
        sent[record.k] = posterior is not None
        expected[record.k] = record.k == 1 or record.k % 3 == 0 or record.complete
        if posterior is not None:  # the estimator's grid as it is after this iteration
            np.testing.assert_array_equal(posterior[1], core.model.estimator.variance_)
        x = plan.targets
    assert sent == expected and list(sent) == list(range(1, ITERATIONS + 1))
    assert sent[2] is False  # neither the first iteration nor a multiple of 3


def _workers() -> list[multiprocessing.process.BaseProcess]:
    return [p for p in multiprocessing.active_children() if p.name == "ec-worker"]


def test_a_worker_stopped_while_it_starts_leaves_no_process_behind(seed: int) -> None:
    """Ctrl-C while the worker takes its start state: no __aexit__ follows, the child ends anyway.

    Left running, it would hold the command at exit: the interpreter joins its daemonic
    children after a SIGTERM, which the worker ignores.
    """
    spec = load_mission(example_path("paper.toml"))
    core = ECCore(build_model(spec, "exact"))
    rng = run_streams(np.random.default_rng(seed)).planner

    async def start_and_cancel() -> int:
        entering = asyncio.ensure_future(ECWorker(core, rng).__aenter__())
        # One loop turn: the child is started and the start state is being sent in a thread,
        # whose completion cannot reach the loop before the cancellation below does.
        await asyncio.sleep(0)
        started = len(_workers())
        entering.cancel()
        with pytest.raises(asyncio.CancelledError):
            await entering
        return started

    try:
        assert asyncio.run(start_and_cancel()) == 1
        assert _workers() == []
    finally:
        for process in _workers():
            process.kill()
            process.join()
