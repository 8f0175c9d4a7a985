"""A host that does not resolve or is not local is one line naming vehicles.host, never a traceback."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ecfleet.fleet.gcs.link import Fleet, FleetConfig, VehicleEndpoint
from ecfleet.fleet.mavlink import virtual_time
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.errors import FleetError, HostUnavailable
from ecfleet.fleet.mavlink.frames import Geodetic
from ecfleet.fleet.sim.simulator import FleetSimulator
from ecfleet.missions.cli.exits import exit_code
from ecfleet.missions.run.sim_setup import example_sim_config

from support.ports import free_udp_base

ORIGIN = Geodetic(45.4064, 11.8768, 30.0)
# Does not resolve (RFC 2606 reserves .invalid); a documentation address no machine has (RFC 5737).
BAD_HOSTS = {
    "no-such-host.invalid": "does not resolve",
    "192.0.2.1": "not an address of this machine",
}


def _check(exc: FleetError, host: str, problem: str) -> None:
    message = str(exc)
    assert "\n" not in message and exit_code(exc) == 2
    assert message.startswith(f"vehicles.host {host!r} ") and problem in message
    assert "127.0.0.1" in message  # the fix


@pytest.mark.parametrize("host", sorted(BAD_HOSTS))
def test_fleet_on_a_bad_host_raises_one_line(host: str, seed: int) -> None:
    port = free_udp_base(1, np.random.default_rng(seed))
    config = FleetConfig((VehicleEndpoint(1, host, port),), ORIGIN)

    async def scenario() -> None:
        async with Fleet(config, ScaledClock(1.0)):
            pass

    with pytest.raises(HostUnavailable) as info:
        virtual_time.run(scenario())
    _check(info.value, host, BAD_HOSTS[host])


@pytest.mark.parametrize("host", sorted(BAD_HOSTS))
def test_simulator_on_a_bad_host_raises_one_line(host: str, seed: int) -> None:
    cfg = example_sim_config(n_vehicles=1, base_port=free_udp_base(1, np.random.default_rng(seed)))
    cfg = dataclasses.replace(cfg, host=host)

    async def scenario() -> None:
        async with FleetSimulator(cfg, clock=ScaledClock(1.0)):
            pass

    with pytest.raises(HostUnavailable) as info:
        virtual_time.run(scenario())
    _check(info.value, host, BAD_HOSTS[host])
