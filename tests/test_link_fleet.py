"""The Fleet flies the real FleetSimulator over loopback UDP: arm, take off, offboard, tag readings, land."""

from __future__ import annotations

import asyncio
import dataclasses
import math

import numpy as np
import pytest

from ecfleet.fleet.gcs.link import Fleet, FleetConfig, VehicleEndpoint
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.errors import LinkTimeout, PortInUse
from ecfleet.fleet.mavlink.frames import Geodetic
from ecfleet.fleet.sim.config import SimConfig
from ecfleet.fleet.sim.simulator import FleetSimulator
from ecfleet.missions.run.sim_setup import example_sim_config
from ecfleet.records import FleetEvent, Reading, Setpoint

from support.fleet import fleet_config
from support.ports import free_udp_base
from support.recorder import Recorder

# Slow: real UDP sockets and real (scaled) time; the same flights on virtual time are in test_fleet_memory.
pytestmark = pytest.mark.slow

SPEEDUP = 10.0
# Tag error bound, per reading. LOCAL_POSITION_NED reaches us once per simulator tick (gap T, 0.1 s
# sim at speed-up 10, longer when the machine is busy). Between two samples linear interpolation is off
# by at most sqrt(2) a_max T^2 / 8 where the acceleration is capped (max_accel per axis group), plus
# dv T / 4 where the velocity jumps by dv within one physics step (touchdown at the 0.7 m/s landing
# speed; the simulator's on-target clamp below 0.5 m/s): 2.5 cm at T = 0.1 s. Add 1 cm for the vehicle
# origin travelling as 1e-7 deg / mm in GPS_GLOBAL_ORIGIN (<= 0.7 cm) and float32 positions.
# T is measured per reading: the larger of the gaps between the LOCAL_POSITION_NED samples and between
# the recorded truth samples that bracket it.
A_MAX = 4.0
V_KINK = 0.7
TAG_SLACK = 0.01


async def _record_truth(
    sim: FleetSimulator, clock: ScaledClock, out: dict[int, dict[int, tuple[float, float, float]]]
) -> None:
    """Sample every vehicle's true mission-frame position against its own time_boot_ms."""
    while True:
        for v in sim.vehicle_ids:
            t = sim.truth(v)
            out[v][sim.vehicle(v).time_boot_ms()] = (t.north, t.east, -t.up)
        await clock.sleep(0.02)


def _gaps(times_ms: list[int], t_ms: np.ndarray) -> np.ndarray:
    """Gap (s) between the two sample times that bracket each of ``t_ms``."""
    times = np.unique(np.asarray(times_ms, dtype=np.float64))
    i = np.clip(np.searchsorted(times, t_ms), 1, len(times) - 1)
    return (times[i] - times[i - 1]) / 1000.0


def _truth_at(
    samples: dict[int, tuple[float, float, float]], t_ms: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """True positions at ``t_ms`` (interpolated, shape (m, 3)) and the bracketing sample gap (s, (m,))."""
    times = np.array(sorted(samples), dtype=np.float64)
    pos = np.array([samples[int(t)] for t in times])
    return np.column_stack([np.interp(t_ms, times, pos[:, k]) for k in range(3)]), _gaps(
        times, t_ms
    )


async def _all(coros: list) -> None:
    async with asyncio.TaskGroup() as tg:
        for c in coros:
            tg.create_task(c)


async def _fly_eight(seed: int) -> dict:
    rng = np.random.default_rng(seed)
    n = 8
    cfg = dataclasses.replace(
        example_sim_config(n_vehicles=n, base_port=free_udp_base(n, rng)), noise_std=0.0
    )
    clock = ScaledClock(SPEEDUP)
    observer = Recorder()
    truth: dict[int, dict[int, tuple[float, float, float]]] = {
        v.system_id: {} for v in cfg.vehicles
    }
    positions: dict[int, list[int]] = {v.system_id: [] for v in cfg.vehicles}
    result: dict = {"cfg": cfg, "observer": observer, "truth": truth, "positions": positions}
    # Generous loss and command timeouts: at speed-up 10 the defaults (3 s, 0.5 s) are 0.3 s and 50 ms
    # of real time, which a busy machine can stall for; loss detection has its own test below.
    config = fleet_config(cfg, heartbeat_timeout=10.0, command_timeout=1.5)
    async with (
        Fleet(config, clock, observer) as fleet,
        FleetSimulator(cfg, clock=clock, rng=rng) as sim,
    ):
        await sim.wait_ready()
        await fleet.wait_connected(timeout=10.0)
        ids = fleet.vehicle_ids
        for v in ids:
            fleet.subscribe(
                v, "LOCAL_POSITION_NED", lambda m, now, v=v: positions[v].append(m.time_boot_ms)
            )
        async with asyncio.TaskGroup() as tg:
            recorder = tg.create_task(_record_truth(sim, clock, truth))
            await _all([fleet.arm(v) for v in ids])
            await _all([fleet.takeoff(v, 2.5) for v in ids])
            starts = {v: fleet.telemetry(v) for v in ids}
            altitudes = {v: 6.0 + 2.0 * i for i, v in enumerate(ids)}
            await _all(
                [
                    fleet.start_offboard(
                        Setpoint(v, starts[v].north, starts[v].east, -altitudes[v])
                    )
                    for v in ids
                ]
            )
            angles = rng.uniform(0, 2 * np.pi) + 2 * np.pi * np.arange(n) / n
            targets = {
                v: Setpoint(v, 50 + 30 * math.cos(a), 50 + 30 * math.sin(a), -altitudes[v])
                for v, a in zip(ids, angles, strict=True)
            }
            for sp in targets.values():
                fleet.set_target(sp)

            def arrived() -> bool:
                return all(_distance(fleet.telemetry(v), targets[v]) < 0.3 for v in ids)

            assert await fleet.wait_until(arrived, timeout=30.0), (
                "vehicles did not reach their targets"
            )
            result["arrived"] = {v: (sim.truth(v), targets[v]) for v in ids}
            await _all([fleet.land(v) for v in ids])
            landed_at = clock.now()

            def down_and_disarmed() -> bool:
                return all(
                    not fleet.state(v).armed and fleet.state(v).landed_state == "ON_GROUND"
                    for v in ids
                )

            assert await fleet.wait_until(down_and_disarmed, 40.0)
            down_at = clock.now()
            # Sends are counted by their time: the stream process reports them in batches. The
            # stop reaches that process through a pipe, so a loaded machine may see a few more
            # setpoints after the last land command returned; none once the fleet is down
            # (seconds of descent later).
            result["streamed_after_land"] = sum(t > landed_at for t in observer.setpoint_times)
            result["streamed_after_down"] = sum(t > down_at for t in observer.setpoint_times)
            result["landing_s"] = down_at - landed_at
            result["stream_events"] = [e for e in observer.events if e.kind == "stream_process"]
            result["final"] = {
                v: (fleet.state(v).armed, fleet.state(v).landed_state, sim.truth(v)) for v in ids
            }
            recorder.cancel()
        ports = {v.port for v in cfg.vehicles} | {sim.local_address(v)[1] for v in sim.vehicle_ids}
        result["kernel_drops"] = kernel_drops(ports)
        result["readings"] = fleet.drain_readings()
        result["stats"] = fleet.stats
    return result


def kernel_drops(ports: set[int]) -> int:
    """Datagrams the kernel dropped on full receive queues of the loopback UDP sockets on ``ports``."""
    total = 0
    with open("/proc/net/udp") as f:
        next(f)
        for line in f:
            fields = line.split()
            if int(fields[1].split(":")[1], 16) in ports:
                total += int(fields[-1])
    return total


def _distance(t, sp: Setpoint) -> float:
    return math.dist((t.north, t.east, t.down), (sp.north, sp.east, sp.down)) if t else math.inf


@pytest.fixture(scope="module")
def flight(request: pytest.FixtureRequest) -> dict:
    return asyncio.run(_fly_eight(int(request.config.ecfleet_seed)))  # type: ignore[attr-defined]


def test_eight_vehicles_reach_distinct_targets_and_land(flight: dict) -> None:
    for v, (truth, target) in flight["arrived"].items():
        assert (
            math.dist(
                (truth.north, truth.east, -truth.up), (target.north, target.east, target.down)
            )
            < 0.35
        ), v
    for v, (armed, landed_state, truth) in flight["final"].items():
        assert not armed and landed_state == "ON_GROUND" and truth.landed and not truth.armed, v
    # Land stops the offboard stream: at most a tick or two of each vehicle's 20 Hz stream
    # while the stop crosses to the stream process, nothing once the fleet is down.
    assert flight["landing_s"] > 1.0
    assert flight["streamed_after_down"] == 0
    assert flight["streamed_after_land"] <= 2 * len(flight["arrived"])
    # Over UDP the stream is sent by its own process.
    assert [e.level for e in flight["stream_events"]] == ["info"]
    stats = flight["stats"]
    assert stats.setpoints_sent > 0 and stats.bad_frames == 0 and stats.observer_errors == 0
    assert flight["kernel_drops"] == 0  # every socket drains its kernel queue on each wake-up
    kinds = {e.kind for e in flight["observer"].events}
    assert {"mode", "statustext"} <= kinds and "vehicle_lost" not in kinds


def test_readings_are_tagged_with_the_true_position(flight: dict) -> None:
    readings: list[Reading] = flight["readings"]
    # The observer saw the drained readings first (more may arrive before the link closes).
    assert readings == flight["observer"].readings[: len(readings)]
    cfg: SimConfig = flight["cfg"]
    by_vehicle = {
        v.system_id: [r for r in readings if r.vehicle == v.system_id] for v in cfg.vehicles
    }
    worst = 0.0
    for v, rs in by_vehicle.items():
        assert len(rs) > 20, v
        t_ms = np.array([r.time_boot_ms for r in rs], dtype=np.float64)
        tags = np.array([(r.north, r.east, r.down) for r in rs])
        truth, gap = _truth_at(flight["truth"][v], t_ms)
        err = np.linalg.norm(tags - truth, axis=1)
        t = np.maximum(np.maximum(gap, _gaps(flight["positions"][v], t_ms)), 0.1)
        bound = math.sqrt(2.0) * A_MAX * t**2 / 8.0 + V_KINK * t / 4.0 + TAG_SLACK
        worst = max(worst, float((err / bound).max()))
        # Independent check: with noise off, each value is the true field at the true position.
        values = np.array([r.value for r in rs])
        field_at_tags = cfg.field(tags[:, :2])
        assert np.all(np.abs(field_at_tags - values) <= _max_gradient(cfg) * bound + 1e-4), v
    assert worst <= 1.0, f"worst tag error is {worst:.2f} of its bound"
    moving = [r for r in readings if r.down < -5.0]
    assert len(moving) > 50  # the bound was exercised in flight, not only on the ground


def _max_gradient(cfg: SimConfig) -> float:
    g = np.linspace(-20.0, 120.0, 281)
    nn, ee = np.meshgrid(g, g, indexing="ij")
    f = cfg.field(np.column_stack([nn.ravel(), ee.ravel()])).reshape(nn.shape)
    dn, de = np.gradient(f, g, g)
    return float(np.hypot(dn, de).max()) * 1.1


KILL_SPEEDUP = 2.0  # the default 3 s loss timeout is then 1.5 s of real time, the floor
HEARTBEAT_TIMEOUT = 3.0


def test_killed_vehicle_is_reported_lost(seed: int) -> None:
    async def scenario() -> tuple[float, float, FleetEvent, set[int]]:
        rng = np.random.default_rng(seed)
        cfg = example_sim_config(n_vehicles=2, base_port=free_udp_base(2, rng))
        clock = ScaledClock(KILL_SPEEDUP)
        observer = Recorder()
        async with (
            Fleet(fleet_config(cfg, heartbeat_timeout=HEARTBEAT_TIMEOUT), clock, observer) as fleet,
            FleetSimulator(cfg, clock=clock, rng=rng) as sim,
        ):
            await sim.wait_ready()
            await fleet.wait_connected(timeout=10.0)
            last_heartbeat = fleet.state(2).last_heartbeat
            sim.kill(2)
            killed = clock.now()
            assert await fleet.wait_until(lambda: fleet.is_lost(2), timeout=10.0)
            detected = clock.now()
            [event] = [e for e in observer.events if e.kind == "vehicle_lost" and e.vehicle == 2]
            assert fleet.telemetry(2).link_ok is False and fleet.telemetry(1).link_ok
            return detected - max(killed, last_heartbeat), detected - killed, event, fleet.lost

    since_heartbeat, since_kill, event, lost = asyncio.run(scenario())
    assert lost == {2}
    assert event.vehicle == 2 and event.level == "warning"
    assert since_kill <= HEARTBEAT_TIMEOUT + 1.0
    assert since_heartbeat >= 0.0


def test_wait_connected_names_what_is_missing(seed: int) -> None:
    async def scenario() -> None:
        rng = np.random.default_rng(seed)
        cfg = example_sim_config(n_vehicles=1, base_port=free_udp_base(2, rng))
        extra = VehicleEndpoint(2, cfg.host, cfg.vehicles[0].port + 1)  # nobody flies this one
        fc = dataclasses.replace(fleet_config(cfg), vehicles=(*fleet_config(cfg).vehicles, extra))
        clock = ScaledClock(SPEEDUP)
        async with Fleet(fc, clock) as fleet, FleetSimulator(cfg, clock=clock, rng=rng) as sim:
            await sim.wait_ready()
            with pytest.raises(
                LinkTimeout, match=r"vehicle 2 lacks heartbeat, position, home, origin"
            ):
                await fleet.wait_connected(timeout=2.0)
            await fleet.wait_connected(timeout=2.0, vehicles=[1])

    asyncio.run(scenario())


def test_port_in_use_is_reported(seed: int) -> None:
    async def scenario() -> None:
        base = free_udp_base(1, np.random.default_rng(seed))
        fc = FleetConfig((VehicleEndpoint(1, "127.0.0.1", base),), Geodetic(45.0, 11.0, 30.0))
        clock = ScaledClock(SPEEDUP)
        async with Fleet(fc, clock):
            with pytest.raises(PortInUse):
                async with Fleet(fc, clock):
                    pass

    asyncio.run(scenario())
