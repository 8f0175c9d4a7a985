"""The setpoint stream's child process: reports, scheduling, and a signed flight that outlives it."""

from __future__ import annotations

import asyncio
import dataclasses
import math
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from ecfleet.fleet.gcs import scheduling, stream_process
from ecfleet.fleet.gcs.child_setpoints import ChildSetpoints
from ecfleet.fleet.gcs.link import Fleet
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.sim.config import SimConfig
from ecfleet.fleet.sim.simulator import FleetSimulator
from ecfleet.missions.run.sim_setup import example_sim_config
from ecfleet.records import Setpoint

from support.fleet import fleet_config
from support.ports import free_udp_base
from support.recorder import Recorder

SPEEDUP = 5.0
WAIT = 60.0  # clock seconds, bound of every wait (never reached when things work)


def _sends(rng: np.random.Generator, n: int) -> list[stream_process.SendReport]:
    gaps = rng.uniform(0.0, 0.2, n)
    gaps[rng.random(n) < 0.1] = math.nan  # first sends of streams
    return [
        (int(rng.integers(1, 255)), int(rng.integers(0, 2**32)), float(t), float(g), bool(g > 0.1))
        for t, g in zip(rng.uniform(0, 1e4, n), gaps, strict=True)
    ]


def test_reports_round_trip_in_datagrams_of_bounded_size(rng: np.random.Generator) -> None:
    n = 2 * stream_process.REPORT_MAX + int(rng.integers(1, stream_process.REPORT_MAX))
    sends = _sends(rng, n)
    datagrams = stream_process._pack(sends, 7, scheduling.SHORT_SLICE, 3)
    assert len(datagrams) == 3
    assert max(map(len, datagrams)) <= stream_process._MAX_REPORT_BYTES
    back = []
    for d in datagrams:
        errors, sched, pauses, batch = stream_process.unpack_report(d)
        assert (errors, sched, pauses) == (7, scheduling.SHORT_SLICE, 3)
        back += batch
    assert len(back) == n
    for (v, g, t, gap, late), (v2, g2, t2, gap2, late2) in zip(sends, back, strict=True):
        assert (v, g, t, late) == (v2, g2, t2, late2)
        assert gap == gap2 or (math.isnan(gap) and math.isnan(gap2))
    # The first report is empty but still a message (an empty one would read as the child's end).
    (empty,) = stream_process._pack([], 0, scheduling.DEFAULT, 0)
    assert empty and stream_process.unpack_report(empty) == (0, scheduling.DEFAULT, 0, [])


def test_guard_leaves_realtime_only_after_a_run_of_long_ticks(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    calls: list[str] = []
    monkeypatch.setattr(scheduling, "request_timely", lambda realtime: scheduling.REALTIME)
    monkeypatch.setattr(scheduling, "leave_realtime", lambda: calls.append("leave"))
    monkeypatch.setattr(scheduling, "request_short_slice", lambda: calls.append("slice") or True)
    setup = stream_process.StreamSetup(20.0, 20.0, 0.0, 0.0, 245, 190, None)
    child = stream_process._Child(setup, [])
    period = 0.0025
    for _ in range(stream_process.OVERRUN_TICKS - 1):
        child.guard(0.6 * period, period)
    child.guard(0.1 * period, period)  # one tick on time: the run starts again
    for _ in range(stream_process.OVERRUN_TICKS - 1):
        child.guard(0.6 * period, period)
    assert child.scheduling == scheduling.REALTIME and calls == []
    child.guard(0.6 * period, period)
    assert child.scheduling == scheduling.SHORT_SLICE and calls == ["leave", "slice"]
    child.guard(0.9 * period, period)  # nothing more to leave
    assert calls == ["leave", "slice"]


_PROBE = """
import os
from ecfleet.fleet.gcs import scheduling
got = scheduling.request_timely({realtime})
policy = os.sched_getscheduler(0)
scheduling.leave_realtime()
print(got, policy == os.SCHED_FIFO, os.sched_getscheduler(0) == os.SCHED_OTHER)
"""


@pytest.mark.skipif(sys.platform != "linux", reason="Linux scheduling policies")
@pytest.mark.parametrize("realtime", [True, False])
def test_scheduling_is_what_was_granted_and_can_be_left(realtime: bool) -> None:
    out = subprocess.run(
        [sys.executable, "-c", _PROBE.format(realtime=realtime)],
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    ).stdout.split()
    got, fifo, other_after = int(out[0]), out[1] == "True", out[2] == "True"
    assert got in scheduling.SCHEDULING_NAMES
    if not realtime:
        assert got != scheduling.REALTIME
    # Real-time priority is reported exactly when the kernel runs the process at SCHED_FIFO.
    assert fifo == (got == scheduling.REALTIME)
    assert other_after


async def _fly_and_kill_the_stream(seed: int) -> dict:
    rng = np.random.default_rng(seed)
    cfg = dataclasses.replace(
        example_sim_config(n_vehicles=2, base_port=free_udp_base(2, rng)),
        noise_std=0.0,
        signing_key=rng.bytes(32),
    )
    config = fleet_config(
        cfg,
        heartbeat_timeout=10.0,
        command_timeout=1.5,
        signing_key=cfg.signing_key,
    )
    clock = ScaledClock(SPEEDUP)
    observer = Recorder()
    out: dict = {}
    async with (
        Fleet(config, clock, observer) as fleet,
        FleetSimulator(cfg, clock=clock, rng=rng) as sim,
    ):
        await sim.wait_ready()
        await fleet.wait_connected(timeout=WAIT)
        ids = fleet.vehicle_ids
        await asyncio.gather(*(fleet.arm(v) for v in ids))
        await asyncio.gather(*(fleet.takeoff(v, 2.5) for v in ids))

        async def reach(targets: dict[int, Setpoint]) -> bool:
            for sp in targets.values():
                fleet.set_target(sp)

            def there() -> bool:
                return all(
                    math.dist(
                        (sim.truth(v).north, sim.truth(v).east, -sim.truth(v).up),
                        (sp.north, sp.east, sp.down),
                    )
                    < 0.5
                    for v, sp in targets.items()
                )

            return await fleet.wait_until(there, WAIT)

        first = {v: Setpoint(v, 10.0 * i, 5.0, -6.0 - 2 * i) for i, v in enumerate(ids)}
        await asyncio.gather(*(fleet.start_offboard(first[v]) for v in ids))
        out["reached_first"] = await reach(first)
        driver = fleet.setpoints
        assert isinstance(driver, ChildSetpoints) and driver.process is not None
        process = driver.process
        out["events_before"] = [e.kind for e in observer.events if "stream" in e.kind]
        os.kill(process.pid, signal.SIGKILL)
        killed_at = clock.now()
        second = {v: Setpoint(v, 20.0 - 10.0 * i, -5.0, -8.0) for i, v in enumerate(ids)}
        out["reached_second"] = await reach(second)
        out["modes"] = {v: fleet.state(v).mode for v in ids}
        out["sent_after_kill"] = sum(t > killed_at for t in observer.setpoint_times)
        out["ended"] = [e for e in observer.events if e.kind == "stream_process_ended"]
        out["sim_drops"] = dict(sim.signing_stats.drops) if sim.signing_stats else None
        await asyncio.gather(*(fleet.land(v) for v in ids))
    return out


@pytest.mark.slow  # a signed flight over UDP with the stream's child process
def test_a_signed_flight_goes_on_when_the_stream_process_dies(seed: int) -> None:
    out = asyncio.run(_fly_and_kill_the_stream(seed))
    # The child's stream (its own signing link id) is accepted: nothing dropped by the vehicles.
    assert out["reached_first"]
    assert out["events_before"] == ["stream_process"]
    assert out["sim_drops"] is not None and sum(out["sim_drops"].values()) == 0
    # Killed mid-flight: one warning, and the mission's process streams on in OFFBOARD.
    assert [e.level for e in out["ended"]] == ["warning"]
    assert out["reached_second"] and out["sent_after_kill"] > 0
    assert set(out["modes"].values()) == {"OFFBOARD"}


def _simulate_in_a_thread(cfg: SimConfig, seed: int, box: dict, stop: threading.Event) -> None:
    """The simulator on its own event loop, so that blocking the mission's loop leaves it running."""

    async def main() -> None:
        rng = np.random.default_rng(seed)
        async with FleetSimulator(cfg, clock=ScaledClock(BLOCK_SPEEDUP), rng=rng) as sim:
            await sim.wait_ready()
            box["sim"] = sim
            await asyncio.to_thread(stop.wait)

    asyncio.run(main())


async def _block_the_mission(seed: int) -> dict:
    """One vehicle in OFFBOARD; the mission's event loop blocked briefly, then for longer."""
    rng = np.random.default_rng(seed)
    cfg = dataclasses.replace(
        example_sim_config(n_vehicles=1, base_port=free_udp_base(1, rng)), noise_std=0.0
    )
    config = fleet_config(cfg, heartbeat_timeout=10.0, command_timeout=1.5)
    clock = ScaledClock(BLOCK_SPEEDUP)
    observer = Recorder()
    out: dict = {}
    box: dict = {}
    stop = threading.Event()
    thread = threading.Thread(target=_simulate_in_a_thread, args=(cfg, seed, box, stop))
    thread.start()
    try:
        async with Fleet(config, clock, observer) as fleet:
            await fleet.wait_connected(timeout=WAIT)
            (v,) = fleet.vehicle_ids
            await fleet.arm(v)
            await fleet.takeoff(v, 2.5)
            await fleet.start_offboard(Setpoint(v, 5.0, 5.0, -6.0))
            driver = fleet.setpoints
            assert isinstance(driver, ChildSetpoints) and driver.process is not None
            process = driver.process
            out["silence"] = process.silence

            # Blocking the loop is the point: longer than the vehicle's offboard-loss timeout,
            # shorter than the child's patience.
            def stalls() -> list[str]:
                return [e.message for e in observer.events if e.kind == "link_stall"]

            before = len(stalls())
            time.sleep(SHORT_BLOCK)  # noqa: ASYNC251
            await clock.sleep(1.0)
            out["mode_after_short"] = box["sim"].vehicle(v).mode
            out["stalls_short"], before = stalls()[before:], len(stalls())
            out["paused_after_short"] = [e for e in observer.events if e.kind == "stream_paused"]
            # A hung mission: the child pauses and the vehicle's failsafe acts.
            time.sleep(LONG_BLOCK)  # noqa: ASYNC251
            out["left_offboard"] = await fleet.wait_until(
                lambda: fleet.state(v).mode != "OFFBOARD", WAIT
            )
            await clock.sleep(1.0)  # the child's next report
            out["mode_after_long"] = box["sim"].vehicle(v).mode
            out["paused_after_long"] = [e for e in observer.events if e.kind == "stream_paused"]
            out["stalls_long"] = stalls()[before:]
            await fleet.land(v)
    finally:
        stop.set()
        await asyncio.to_thread(thread.join)
    return out


BLOCK_SPEEDUP = 2.0  # offboard-loss failsafe after 0.5 s real, the child pauses after 1 s real
SHORT_BLOCK = 0.6
LONG_BLOCK = 2.5


@pytest.mark.slow  # a signed flight over UDP with the stream's child process
def test_the_stream_outlives_short_stalls_but_not_a_hung_mission(seed: int) -> None:
    out = asyncio.run(_block_the_mission(seed))
    assert out["silence"] == pytest.approx(1.0)
    assert out["mode_after_short"] == "OFFBOARD" and out["paused_after_short"] == []
    assert out["left_offboard"] and out["mode_after_long"] != "OFFBOARD"
    assert [e.level for e in out["paused_after_long"]] == ["warning"]
    # The stall warnings say what the stream did meanwhile.
    (short,) = out["stalls_short"]
    assert short.endswith("the stream process kept sending setpoints)")
    assert any("the stream process paused after 2 s" in m for m in out["stalls_long"])
