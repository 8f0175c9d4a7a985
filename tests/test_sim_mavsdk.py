"""Unmodified MAVSDK (native 4.x) flies the simulated vehicles over UDP."""

from __future__ import annotations

import asyncio
import math
from typing import TYPE_CHECKING

import numpy as np
import pytest

from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.sim.simulator import FleetSimulator
from ecfleet.missions.run.sim_setup import example_sim_config

from support.ports import free_udp_base, free_udp_port

# Slow: MAVSDK's own server process, over real UDP, on real-time timers.
pytestmark = pytest.mark.slow

if TYPE_CHECKING:
    from mavsdk.asyncio import Mavsdk

WAIT = 30.0  # real seconds, bound of each phase (never reached when things work)


def _ground_station() -> Mavsdk:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

    return Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))


async def _first(stream, predicate, timeout: float = WAIT):
    async with asyncio.timeout(timeout):
        async for value in stream:
            if predicate(value):
                return value
    raise AssertionError("stream ended")


def test_mavsdk_flies_one_vehicle_through_offboard(rng: np.random.Generator) -> None:
    pytest.importorskip("mavsdk")
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    port = free_udp_port()
    cfg = example_sim_config(n_vehicles=1, base_port=port)
    spawn = cfg.vehicles[0]
    target = (3.0, 2.0, -4.0)  # local NED, short so real-time MAVSDK timers are not stretched

    async def main() -> None:
        # Speedup 1: MAVSDK's heartbeat timeout and offboard watchdog run on real time.
        async with (
            FleetSimulator(cfg, clock=ScaledClock(1.0), rng=rng) as sim,
            _ground_station() as gcs,
        ):
            await sim.wait_ready()
            await gcs.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await gcs.first_autopilot(timeout_s=WAIT)
            assert system is not None and await system.get_system_id() == 1
            telemetry, action, offboard = (
                TelemetryAsync(system),
                ActionAsync(system),
                OffboardAsync(system),
            )
            await _first(telemetry.subscribe_health_all_ok(), bool)
            await action.arm()
            await _first(telemetry.subscribe_armed(), bool)
            await action.takeoff()
            await _first(telemetry.subscribe_in_air(), bool)
            await sim.wait_until(lambda: sim.truth(1).mode == "HOLD" and sim.truth(1).up > 2.3)
            await offboard.set_position_ned(PositionNedYaw(*target, 0.0))
            await offboard.start()
            assert await offboard.is_active()

            def reached() -> bool:
                t = sim.truth(1)
                return (
                    math.dist(
                        (t.north - spawn.start_north, t.east - spawn.start_east, -t.up), target
                    )
                    < 0.5
                )

            await sim.wait_until(reached)
            assert sim.truth(1).mode == "OFFBOARD"
            ned = await telemetry.position_velocity_ned()
            assert (
                math.dist((ned.position.north_m, ned.position.east_m, ned.position.down_m), target)
                < 0.6
            )
            await offboard.stop()
            await sim.wait_until(lambda: sim.truth(1).mode == "HOLD")
            await action.land()
            await _first(telemetry.subscribe_armed(), lambda armed: not armed)
            t = sim.truth(1)
            assert t.landed and not t.armed and sim.errors == 0

    asyncio.run(main())


def test_mavsdk_sees_three_vehicles_at_once(rng: np.random.Generator) -> None:
    pytest.importorskip("mavsdk")
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    cfg = example_sim_config(n_vehicles=3, base_port=free_udp_base(3, rng))
    ports = [v.port for v in cfg.vehicles]

    async def main() -> None:
        async with (
            FleetSimulator(cfg, clock=ScaledClock(1.0), rng=rng) as sim,
            _ground_station() as gcs,
        ):
            await sim.wait_ready()
            for p in ports:
                await gcs.add_any_connection(f"udpin://127.0.0.1:{p}")

            async def ids() -> set[int]:
                return {
                    await s.get_system_id()
                    for s in await gcs.get_systems()
                    if await s.has_autopilot()
                }

            async with asyncio.timeout(WAIT):
                # MAVSDK signals new systems, not when their autopilot component is known: poll.
                while await ids() != {1, 2, 3}:  # noqa: ASYNC110
                    await asyncio.sleep(0.1)
            systems = {await s.get_system_id(): s for s in await gcs.get_systems()}
            # Command one vehicle: only that vehicle arms.
            await ActionAsync(systems[2]).arm()
            await sim.wait_until(lambda: sim.truth(2).armed)
            assert [sim.truth(i).armed for i in (1, 2, 3)] == [False, True, False]
            # Parameter protocol (PX4 bytewise ints) through MAVSDK's param plugin.
            params = ParamAsync(systems[3])
            assert await params.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(2.5)
            assert await params.get_param_int("MAV_SYS_ID") == 3
            await params.set_param_int("COM_OBL_RC_ACT", 4)
            assert sim.vehicle(3).params["COM_OBL_RC_ACT"] == 4
            for sysid, system in systems.items():
                home = await _first(
                    TelemetryAsync(system).subscribe_home(), lambda h: math.isfinite(h.latitude_deg)
                )
                expected = sim.home(sysid)
                assert abs(home.latitude_deg - expected.latitude) < 1e-6
                assert abs(home.longitude_deg - expected.longitude) < 1e-6

    asyncio.run(main())
