"""Honest summaries after an early stop: nothing scored without an iteration, nothing flown before the link."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ecfleet.fleet.mavlink import virtual_time
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.errors import LinkTimeout, PortInUse
from ecfleet.fleet.mavlink.memnet import MemoryNetwork
from ecfleet.logs.reader import MissionLogReader
from ecfleet.missions.examples import example_path
from ecfleet.missions.files.config import load_mission
from ecfleet.missions.run.progress import Progress
from ecfleet.missions.run.runner import run_mission

from support.harness import inline


def _fly(tmp_path: Path, seed: int, bind: Any, reference: Any) -> tuple[BaseException, dict]:
    spec = load_mission(example_path("paper.toml"), {"vehicles": {"count": 2}})
    outcome: dict[str, Any] = {}

    async def main_() -> BaseException:
        try:
            await run_mission(
                spec,
                out_dir=tmp_path,
                clock=ScaledClock(1.0),
                rng=np.random.default_rng(seed),
                progress=Progress(quiet=True),
                connect_timeout=2.0,
                bind=bind,
                offload=inline,
                reference=reference,
                outcome=outcome,
            )
        except Exception as exc:  # the early stop under test
            return exc
        raise AssertionError("the mission cannot succeed without vehicles")

    return virtual_time.run(main_()), outcome["summary"]


def test_a_mission_stopped_before_its_first_iteration_scores_nothing(
    tmp_path: Path, seed: int
) -> None:
    asked = []

    def reference(*args: Any) -> Any:
        asked.append(args)
        raise AssertionError("no coverage to score")

    error, summary = _fly(tmp_path, seed, MemoryNetwork().bind, reference)
    assert isinstance(error, LinkTimeout)  # nobody answered the pre-flight
    assert summary["iterations_total"] == 0 and not summary["completed"]
    for key in ("coverage_cost_ratio", "final_cost", "best_known_cost", "rmse"):
        assert summary[key] is None, key
    assert asked == []
    assert {st["state"] for st in summary["vehicles"].values()} == {"unknown"}
    assert not any(st["launched"] for st in summary["vehicles"].values())


def test_a_link_that_cannot_open_still_leaves_a_summary_in_the_log(
    tmp_path: Path, seed: int
) -> None:
    async def taken(host: str, port: int) -> Any:
        raise PortInUse(host, port)

    error, summary = _fly(tmp_path, seed, taken, None)
    assert isinstance(error, PortInUse)
    assert summary["error"] == str(error) and summary["iterations_total"] == 0
    assert summary["vehicles_not_down"] == [] and set(summary["vehicles"]) == {"1", "2"}
    with MissionLogReader(Path(summary["log_path"])) as reader:
        logged = reader.final_summary()
    assert logged is not None and logged["error"] == summary["error"]


@pytest.mark.parametrize("count", [1, 3])
def test_the_early_summary_has_every_key_of_a_full_one(
    tmp_path: Path, seed: int, count: int
) -> None:
    from ecfleet.fleet.mavlink.transport import Faults
    from ecfleet.missions.run.inmemory import fly_in_memory
    from ecfleet.missions.run.outcome import early_summary

    spec = load_mission(
        example_path("paper.toml"),
        {
            "vehicles": {"count": count},
            "planner": {"max_iterations": 1},
            "mission": {"min_vehicles": 1},
        },
    )
    full = fly_in_memory(spec, tmp_path, seed, Faults()).summary
    early = early_summary(spec, tmp_path / "mission.mcap", KeyboardInterrupt())
    assert set(early) == set(full) and early["error"] == "interrupted"
    assert set(early["vehicles"]["1"]) == set(full["vehicles"]["1"])


def test_ctrl_c_at_preflight_leaves_a_summary(tmp_path: Path, seed: int) -> None:
    """Cancelled (as Ctrl-C cancels the mission's task) while waiting for vehicles that never come."""
    import asyncio

    spec = load_mission(example_path("paper.toml"), {"vehicles": {"count": 2}})
    outcome: dict[str, Any] = {}

    async def main_() -> BaseException | None:
        task = asyncio.ensure_future(
            run_mission(
                spec,
                out_dir=tmp_path,
                clock=ScaledClock(1.0),
                rng=np.random.default_rng(seed),
                progress=Progress(quiet=True),
                connect_timeout=60.0,
                bind=MemoryNetwork().bind,
                offload=inline,
                reference=None,
                outcome=outcome,
            )
        )
        await asyncio.sleep(5.0)  # in the pre-flight wait
        task.cancel()
        try:
            await task
        except asyncio.CancelledError as exc:
            return exc
        return None

    assert virtual_time.run(main_()) is not None
    summary = outcome["summary"]
    assert summary["error"] == "interrupted" and summary["iterations_total"] == 0
    assert summary["vehicles_not_down"] == [] and set(summary["vehicles"]) == {"1", "2"}


def test_a_dropped_vehicle_already_landed_and_disarmed_is_not_sent_home() -> None:
    """An RTL to a vehicle on the ground would take it up again: it is only accounted as home."""
    import asyncio

    from ecfleet.missions.run.outcome import VehicleAccount
    from ecfleet.missions.run.partition import Partition
    from ecfleet.records import Telemetry

    def snapshot(v: int, armed: bool, landed: str) -> Telemetry:
        return Telemetry(v, 0.0, 0, 0, 0, 0, 0, 0, 0, 45.0, 11.0, 30.0, "HOLD", armed, landed, True)

    class Fleet:
        vehicle_ids = [1, 2]
        states = {1: snapshot(1, False, "ON_GROUND"), 2: snapshot(2, True, "IN_AIR")}

        def telemetry(self, v: int) -> Telemetry:
            return self.states[v]

        def is_lost(self, v: int) -> bool:
            return False

        def state(self, v: int) -> Any:
            return type("S", (), {"boots": 0})()

    class Ops:
        homed: list[int] = []

        async def command_home(self, v: int) -> None:
            self.homed.append(v)

    fleet, ops = Fleet(), Ops()
    account = VehicleAccount(fleet, "land")  # type: ignore[arg-type]
    spec = load_mission(example_path("paper.toml"), {"vehicles": {"count": 2}})
    events: list[tuple[Any, ...]] = []
    partition = Partition(
        fleet,
        ScaledClock(1.0),
        ops,
        account,
        None,
        spec,
        lambda *a, **k: events.append(a),  # type: ignore[arg-type]
    )
    partition.drop([1, 2], "is out of offboard control", check=False)
    asyncio.run(partition.send_home_recovered())
    assert ops.homed == [2] and account.sent_home == {1, 2}
