"""The simulator's battery: the pure energy model, PX4's warning levels and the low-battery failsafe."""

from __future__ import annotations

import asyncio
import dataclasses
import math
from typing import Any

import numpy as np
import pytest

from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.codec import MavlinkCodec, mavlink
from ecfleet.fleet.mavlink.frames import Geodetic
from ecfleet.fleet.sim.battery import (
    AVIONICS_W,
    CRITICAL,
    EMERGENCY,
    LOW,
    OK,
    BatteryModel,
    drain,
    failsafe_mode,
    fresh,
    open_circuit_voltage,
    power_draw,
    warning_level,
)
from ecfleet.fleet.sim.physics import Limits
from ecfleet.fleet.sim.simulator import FleetSimulator
from ecfleet.fleet.sim.vehicle import PHYSICS_DT, Vehicle
from ecfleet.missions.run.sim_setup import example_sim_config

from support.ports import free_udp_base

HOME = Geodetic(45.4064, 11.8768, 30.0)
MODEL = BatteryModel()


def test_drain_is_monotone_for_any_draw(rng: np.random.Generator) -> None:
    state = fresh(MODEL, 1.0)
    for power in rng.uniform(0.0, 2000.0, size=500):
        after = drain(state, MODEL, float(power), 1.0)
        assert after.remaining <= state.remaining
        assert after.consumed_mah >= state.consumed_mah and after.consumed_j >= state.consumed_j
        assert open_circuit_voltage(MODEL, after.remaining) <= open_circuit_voltage(
            MODEL, state.remaining
        )
        state = after


def test_energy_drawn_matches_the_capacity() -> None:
    state = fresh(MODEL, 1.0)
    hover = power_draw(MODEL, armed=True, on_ground=False, speed=0.0)
    seconds = int(0.5 * MODEL.capacity_wh * 3600.0 / hover)
    for _ in range(seconds):
        state = drain(state, MODEL, hover, 1.0)
    assert state.remaining == pytest.approx(0.5, abs=1e-3)
    assert state.consumed_j == pytest.approx(0.5 * MODEL.capacity_wh * 3600.0, rel=1e-3)
    # mAh drawn at a voltage between empty and full brackets the nominal-voltage capacity.
    full, empty = (open_circuit_voltage(MODEL, x) for x in (1.0, 0.0))
    half_wh = 0.5 * MODEL.capacity_wh
    assert half_wh / full * 1000 < state.consumed_mah < half_wh / empty * 1000 * 1.01
    # Voltage sags under load below the open-circuit voltage.
    assert state.voltage < open_circuit_voltage(MODEL, state.remaining)
    assert state.current == pytest.approx(hover / open_circuit_voltage(MODEL, 0.5), rel=1e-2)


def test_speed_costs_more_than_hover_and_hover_more_than_the_ground() -> None:
    disarmed = power_draw(MODEL, armed=False, on_ground=True, speed=0.0)
    idle = power_draw(MODEL, armed=True, on_ground=True, speed=0.0)
    hover = power_draw(MODEL, armed=True, on_ground=False, speed=0.0)
    fast = power_draw(MODEL, armed=True, on_ground=False, speed=8.0)
    assert disarmed < idle < hover < fast
    assert fast - hover == pytest.approx(8.0 * MODEL.speed_w)
    slow_state, fast_state = fresh(MODEL, 1.0), fresh(MODEL, 1.0)
    for _ in range(600):
        slow_state = drain(slow_state, MODEL, hover, 1.0)
        fast_state = drain(fast_state, MODEL, fast, 1.0)
    assert fast_state.remaining < slow_state.remaining


@pytest.mark.parametrize(
    ("remaining", "level"),
    [(1.0, OK), (0.15, OK), (0.1499, LOW), (0.07, LOW), (0.0699, CRITICAL), (0.05, CRITICAL),
     (0.0499, EMERGENCY), (0.0, EMERGENCY)],
)  # fmt: skip
def test_warning_levels_at_px4_default_thresholds(remaining: float, level: int) -> None:
    assert warning_level(remaining, 0.15, 0.07, 0.05) == level


def test_com_low_bat_act_actions_as_px4() -> None:
    # 0 warning, 1 return, 2 land, 3 return at critical then land at emergency.
    assert [failsafe_mode(CRITICAL, a) for a in range(4)] == [None, "RTL", "LAND", "RTL"]
    assert [failsafe_mode(EMERGENCY, a) for a in range(4)] == [None, "RTL", "LAND", "LAND"]
    assert {failsafe_mode(level, 3) for level in (OK, LOW)} == {None}


class Bench:
    """One vehicle with a tiny pack (minutes of flight become seconds), a GCS codec, a hand clock."""

    def __init__(self, charge: float, capacity_wh: float = 2.0) -> None:
        self.now = 0.0
        model = BatteryModel(capacity_wh=capacity_wh)
        self.v = Vehicle(1, (0.0, 0.0), HOME, Limits(), self.now, battery=model, charge=charge)
        self.gcs, self.rx = MavlinkCodec(255, 190), MavlinkCodec(1, 1)
        self.out: list[mavlink.MAVLink_message] = []

    def send(self, msg: mavlink.MAVLink_message) -> list[mavlink.MAVLink_message]:
        (decoded,) = self.rx.feed(self.gcs.encode(msg))
        return [m for m, _ in self.v.handle(decoded, self.now)]

    def command(self, cmd: int, *params: float) -> int:
        p = [*params, *([math.nan] * (7 - len(params)))]
        replies = self.send(mavlink.MAVLink_command_long_message(1, 1, cmd, 0, *p))
        return next(m.result for m in replies if m.get_type() == "COMMAND_ACK")

    def advance(self, seconds: float) -> None:
        for _ in range(int(round(seconds / PHYSICS_DT))):
            self.now += PHYSICS_DT
            self.out.extend(self.v.tick(self.now))

    def texts(self) -> list[str]:
        return [m.text for m in self.out if m.get_type() == "STATUSTEXT"]

    def param(self, name: str) -> float:
        msg = mavlink.MAVLink_param_request_read_message(1, 1, name.encode(), -1)
        (value,) = self.send(msg)
        return float(value.param_value)


def test_thresholds_are_parameters_with_px4_defaults() -> None:
    b = Bench(1.0)
    assert b.param("BAT_LOW_THR") == pytest.approx(0.15)
    assert b.param("BAT_CRIT_THR") == pytest.approx(0.07)
    assert b.param("BAT_EMERGEN_THR") == pytest.approx(0.05)
    # COM_LOW_BAT_ACT is an INT32: its bytes ride in the float (PX4's bytewise encoding).
    raw = b.param("COM_LOW_BAT_ACT")
    assert int(np.array([raw], dtype=np.float32).view(np.int32)[0]) == 3


def test_low_battery_warns_returns_then_lands_and_telemetry_reports_it() -> None:
    b = Bench(charge=0.2)
    assert b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert b.command(mavlink.MAV_CMD_NAV_TAKEOFF) == mavlink.MAV_RESULT_ACCEPTED
    modes: list[str] = []
    levels: list[int] = []
    for _ in range(2000):
        b.advance(0.1)
        modes.append(b.v.mode)
        levels.append(b.v.battery.level)
        if b.v.truth().landed and not b.v.armed:
            break
    assert levels == sorted(levels) and levels[-1] == EMERGENCY  # never goes back up
    texts = b.texts()
    low = next(i for i, t in enumerate(texts) if t.startswith("Low battery"))
    crit = next(i for i, t in enumerate(texts) if t.startswith("Critical battery"))
    emerg = next(i for i, t in enumerate(texts) if t.startswith("Dangerously low"))
    assert low < crit < emerg
    assert "RTL" in modes and "LAND" in modes and modes.index("RTL") < modes.index("LAND")
    assert not b.v.armed and b.v.truth().landed
    # The latest BATTERY_STATUS and SYS_STATUS agree with the pack.
    status = [m for m in b.out if m.get_type() == "BATTERY_STATUS"][-1]
    sys_status = [m for m in b.out if m.get_type() == "SYS_STATUS"][-1]
    cells = [v for v in status.voltages if v != 65535]
    assert len(cells) == MODEL.cells
    assert sum(cells) / 1000 == pytest.approx(sys_status.voltage_battery / 1000, abs=0.01)
    assert status.battery_remaining == sys_status.battery_remaining < 5
    assert status.charge_state == mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY
    assert status.current_consumed > 0 and status.energy_consumed > 0


def test_the_failsafe_takes_the_vehicle_back_from_offboard() -> None:
    b = Bench(charge=0.075)
    b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    b.command(mavlink.MAV_CMD_NAV_TAKEOFF)
    while b.v.battery.level < CRITICAL:
        b.advance(0.1)
    assert b.v.mode == "RTL" and b.v.failsafe
    # A ground station that puts it back in a mode is overridden at the next step.
    b.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3)
    b.advance(0.1)
    assert b.v.mode in ("RTL", "LAND")


def test_a_level_reached_before_arming_does_not_trigger() -> None:
    b = Bench(
        charge=0.1, capacity_wh=100.0
    )  # LOW at arming: the LOW warning does not repeat in flight
    b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    b.command(mavlink.MAV_CMD_NAV_TAKEOFF)
    b.advance(2.0)
    assert b.v.battery.level == LOW and not any(t.startswith("Low") for t in b.texts())


@pytest.mark.slow  # MAVSDK over real UDP
def test_mavsdk_reads_the_battery_status(rng: np.random.Generator) -> None:
    pytest.importorskip("mavsdk")
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    port = free_udp_base(1, rng)
    cfg = example_sim_config(n_vehicles=1, base_port=port, gcs_port=0)
    cfg = dataclasses.replace(cfg, vehicles=(dataclasses.replace(cfg.vehicles[0], charge=0.42),))
    model = cfg.battery

    async def main() -> Any:
        ground = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with (
            FleetSimulator(cfg, clock=ScaledClock(1.0), rng=rng) as sim,
            Mavsdk(ground) as gcs,
        ):
            await sim.wait_ready()
            await gcs.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await gcs.first_autopilot(timeout_s=20.0)
            assert system is not None
            async with asyncio.timeout(20.0):
                async for b in TelemetryAsync(system).subscribe_battery():
                    if b.battery_function == mavlink.MAV_BATTERY_FUNCTION_ALL:  # BATTERY_STATUS
                        return b
        raise AssertionError("no BATTERY_STATUS")

    battery = asyncio.run(main())
    assert battery.remaining_percent == 42.0
    assert battery.voltage_v == pytest.approx(open_circuit_voltage(model, 0.42), abs=0.05)
    # Disarmed: the avionics' draw, and hours to empty at that draw.
    assert battery.current_battery_a == pytest.approx(AVIONICS_W / battery.voltage_v, abs=0.02)
    assert battery.time_remaining_s > 3600.0
