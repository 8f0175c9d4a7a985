"""Plausibility from the mission: forged values within the old bounds, forged times, origins off the globe.

An attacker who can forge a vehicle's source address (a raw socket; here the in-memory network's
``forge``) on an unsigned link sends readings of 1e11, a position from the far future and a
GPS_GLOBAL_ORIGIN at latitude 214.7, all through a whole mission in memory on virtual time.
"""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from ecfleet.fleet.mavlink.codec import MavlinkCodec, mavlink
from ecfleet.fleet.mavlink.memnet import MemoryNetwork
from ecfleet.fleet.sim.simulator import FleetSimulator
from ecfleet.logs.reader import MissionLogReader
from ecfleet.logs.topics import EVENTS, MEASUREMENTS
from ecfleet.missions.examples import example_path
from ecfleet.missions.files.config import load_mission
from ecfleet.missions.run.inmemory import fly_in_memory


def forged_frames(codec: MavlinkCodec, k: int) -> list[bytes]:
    msgs = [
        mavlink.MAVLink_named_value_float_message(1000 * k, b"FIELD", 1e11),
        mavlink.MAVLink_local_position_ned_message(2**32 - 1000 + k, 1.0, 2.0, -3.0, 0, 0, 0),
        mavlink.MAVLink_gps_global_origin_message(2_147_000_000, 118_768_000, 30_000, 0),
    ]
    return [codec.encode(m) for m in msgs]


def test_forged_packets_from_a_vehicles_address_are_dropped_counted_and_logged(
    tmp_path: Path, seed: int, caplog: pytest.LogCaptureFixture
) -> None:
    overrides = {
        "vehicles": {"count": 3},
        "planner": {"name": "maxvar", "threshold": 0.9, "max_iterations": 80},
        "mission": {"altitude": 4.0, "altitude_step": 1.0},
    }
    spec = load_mission(example_path("paper.toml"), overrides)
    net = MemoryNetwork()
    sent = []

    async def forger(sim: FleetSimulator) -> None:
        codec = MavlinkCodec(1, 1)
        source, fleet = sim.local_address(1), (spec.vehicles.host, spec.ports[0])
        k = 0
        while True:
            for frame in forged_frames(codec, k):
                net.forge(frame, source, fleet)
                sent.append(frame)
            k += 1
            await sim.clock.sleep(0.5)

    with caplog.at_level(logging.ERROR, logger="ecfleet"):
        flight = fly_in_memory(spec, tmp_path, seed, scenario=forger, network=net)
    assert len(sent) > 100
    assert flight.error is None, flight.error
    s = flight.summary
    assert s["completed"] and s["vehicles_not_down"] == [] and s["vehicles_lost"] == []
    assert all(t.landed and not t.armed for t in flight.truth.values())
    assert "vehicle_rebooted" not in flight.events and "time_jump" not in flight.events
    dropped = s["packets_dropped"]
    assert dropped["implausible_reading"] >= len(sent) // 3 - 5
    assert dropped["implausible_geodetic"] >= len(sent) // 3 - 5
    assert dropped["implausible_time"] >= 1
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR]  # no traceback logged
    low, high = spec.sensor.range
    with MissionLogReader(Path(s["log_path"])) as reader:
        values = [m.data["value"] for m in reader.messages(MEASUREMENTS)]
        warnings = [
            m.data["message"]
            for m in reader.messages(EVENTS)
            if m.data["name"] == "implausible_packets"
        ]
    assert values and all(low <= v <= high for v in values)
    assert warnings and "sensor range [-10, 60]" in warnings[0]
