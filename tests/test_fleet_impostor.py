"""An impostor heartbeating as a vehicle's system id before the real vehicle appears.

Policy: on a signed link an unsigned impostor is never discovered and is sent nothing. On an
unsigned link the first address to heartbeat as a system id is taken for it (MAVLink gives no
other way to tell); the real vehicle appearing later stops the pre-flight with both addresses
named, before anything is armed, so the impostor only ever gets the pre-flight's requests.
"""

from __future__ import annotations

import asyncio
import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ecfleet.fleet.mavlink import virtual_time
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.codec import MavlinkCodec, mavlink
from ecfleet.fleet.mavlink.errors import DuplicateSystemId
from ecfleet.fleet.mavlink.memnet import MemoryNetwork
from ecfleet.fleet.mavlink.signing import create_key_file
from ecfleet.fleet.sim.simulator import FleetSimulator
from ecfleet.missions.examples import example_path
from ecfleet.missions.files.config import load_mission
from ecfleet.missions.run import sim_setup
from ecfleet.missions.run.progress import Progress
from ecfleet.missions.run.runner import run_mission

IMPOSTOR_LEAD = 5.0  # s the impostor heartbeats before the simulator starts


async def _inline(fn: Callable[[], Any]) -> Any:
    return fn()


def _scenario(tmp_path: Path, seed: int, signed: bool) -> dict[str, Any]:
    overrides: dict[str, Any] = {
        "vehicles": {"count": 2},
        # A fixed prior and a threshold that switches at once: a short mission.
        "estimator": {
            "kernel_variance": 1.0,
            "kernel_width": 200.0,
            "noise_variance": 0.25,
            "prior_mean": 0.0,
        },
        "planner": {"threshold": 0.9999999999, "max_iterations": 400},
    }
    key = None
    if signed:
        key = create_key_file(tmp_path / "fleet.key")
        overrides["link"] = {"signing_key": str(tmp_path / "fleet.key")}
    spec = load_mission(example_path("paper.toml"), overrides)
    cfg = dataclasses.replace(sim_setup.sim_config(spec), signing_key=key)
    net = MemoryNetwork()
    out = tmp_path / "out"
    out.mkdir()
    got: list[mavlink.MAVLink_message] = []

    async def impostor(link: Any) -> None:
        codec, reader = MavlinkCodec(1, 1), MavlinkCodec(1, 1)
        beat = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)

        async def listen() -> None:
            while True:
                data, _ = await link.recv()
                got.extend(reader.feed_datagram(data))

        listener = asyncio.ensure_future(listen())
        try:
            while True:
                link.send(codec.encode(beat), (spec.vehicles.host, spec.ports[0]))
                await asyncio.sleep(0.2)
        finally:
            listener.cancel()

    async def main_() -> dict[str, Any]:
        clock = ScaledClock(1.0)
        link = await net.bind(spec.vehicles.host, 0)
        stop = asyncio.Event()
        armed: dict[int, bool] = {}

        async def simulator_later() -> None:
            await asyncio.sleep(IMPOSTOR_LEAD)
            rng = np.random.default_rng(seed)
            async with FleetSimulator(cfg, clock=clock, rng=rng, bind=net.bind) as sim:
                await stop.wait()
                armed.update({v: sim.truth(v).armed for v in sim.vehicle_ids})

        error: BaseException | None = None
        outcome: dict[str, Any] = {}
        async with asyncio.TaskGroup() as tg:
            side = tg.create_task(impostor(link))
            tg.create_task(simulator_later())
            try:
                await run_mission(
                    spec,
                    out_dir=out,
                    clock=clock,
                    rng=np.random.default_rng(seed),
                    progress=Progress(quiet=True),
                    bind=net.bind,
                    offload=_inline,
                    reference=None,
                    outcome=outcome,
                )
            except Exception as exc:  # the outcome under test
                error = exc
            stop.set()
            side.cancel()
        return {"error": error, "summary": outcome["summary"], "armed": armed, "got": got}

    return virtual_time.run(main_())


def test_on_a_signed_link_an_unsigned_impostor_heartbeating_first_is_never_adopted(
    tmp_path: Path, seed: int
) -> None:
    out = _scenario(tmp_path, seed, signed=True)
    assert out["error"] is None, out["error"]
    assert out["summary"]["completed"] and out["summary"]["vehicles_not_down"] == []
    assert out["got"] == []  # not one datagram went to the impostor
    assert out["summary"]["packets_dropped"]["unsigned"] > 0


def test_on_an_unsigned_link_the_real_vehicle_appearing_stops_the_preflight_before_any_arm(
    tmp_path: Path, seed: int
) -> None:
    out = _scenario(tmp_path, seed, signed=False)
    error = out["error"]
    assert isinstance(error, DuplicateSystemId) and error.system_id == 1
    assert out["summary"]["iterations_total"] == 0
    assert not any(out["armed"].values())
    commands = {m.command for m in out["got"] if m.get_type() == "COMMAND_LONG"}
    assert mavlink.MAV_CMD_COMPONENT_ARM_DISARM not in commands
    # What the impostor got is the pre-flight's asking: stream rates and home / origin.
    assert commands <= {mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_CMD_REQUEST_MESSAGE}
