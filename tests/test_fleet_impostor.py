"""An impostor heartbeating as a vehicle's system id before the real vehicle appears.

Policy: on a signed link an unsigned impostor is never discovered and is sent nothing. On an
unsigned link the first address to heartbeat as a system id is taken for it (MAVLink gives no
other way to tell); the real vehicle appearing later stops the pre-flight with both addresses
named, before anything is armed, so the impostor only ever gets the pre-flight's requests.
"""

from __future__ import annotations

import asyncio
import dataclasses
from pathlib import Path
from typing import Any

import pytest

from ecfleet.fleet.mavlink.codec import MavlinkCodec, mavlink
from ecfleet.fleet.mavlink.errors import DuplicateSystemId
from ecfleet.fleet.mavlink.memnet import MemoryNetwork
from ecfleet.fleet.mavlink.signing import create_key_file
from ecfleet.fleet.sim.simulator import FleetSimulator
from ecfleet.missions.examples import example_path
from ecfleet.missions.files.config import load_mission
from ecfleet.missions.run import sim_setup

from support.harness import fly, short_mission

IMPOSTOR_LEAD = 5.0  # s the impostor heartbeats before the simulator starts


def _scenario(tmp_path: Path, seed: int, signed: bool) -> dict[str, Any]:
    overrides = short_mission()
    key = None
    if signed:
        key = create_key_file(tmp_path / "fleet.key")
        overrides["link"] = {"signing_key": str(tmp_path / "fleet.key")}
    spec = load_mission(example_path("paper.toml"), overrides)
    cfg = dataclasses.replace(sim_setup.sim_config(spec), signing_key=key)
    got: list[mavlink.MAVLink_message] = []

    async def impostor(sim: FleetSimulator, net: MemoryNetwork) -> None:
        link = await net.bind(spec.vehicles.host, 0)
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

    flight = fly(
        spec,
        tmp_path / "out",
        seed,
        cfg=cfg,
        side=impostor,
        tick=None,
        sim_seed=seed,
        sim_delay=IMPOSTOR_LEAD,
        reference=None,
    )
    armed = {v: t.armed for v, t in flight.truth.items()}
    return {"error": flight.error, "summary": flight.summary, "armed": armed, "got": got}


@pytest.mark.slow  # a whole signed mission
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
