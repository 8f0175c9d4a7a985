"""Stream rates per link, as PX4 keeps them per MAVLink instance: the main link and the GCS link each
obey only the SET_MESSAGE_INTERVAL commands they receive; events still reach both."""

from __future__ import annotations

import asyncio
import time
from collections import Counter

import numpy as np
import pytest
from pymavlink import mavutil

from ecfleet.fleet.mavlink import virtual_time
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.codec import MavlinkCodec, Message, mavlink
from ecfleet.fleet.mavlink.frames import Geodetic
from ecfleet.fleet.mavlink.memnet import MemoryNetwork
from ecfleet.fleet.sim.physics import Limits
from ecfleet.fleet.sim.simulator import FleetSimulator
from ecfleet.fleet.sim.vehicle import PHYSICS_DT, Vehicle
from ecfleet.missions.run.sim_setup import example_sim_config

from support.ports import free_udp_port

M = mavlink
ATTITUDE = M.MAVLINK_MSG_ID_ATTITUDE
LOCAL = M.MAVLINK_MSG_ID_LOCAL_POSITION_NED
HOME = Geodetic(45.4064, 11.8768, 30.0)
WAIT = 30.0  # real seconds, bound of each wait on real UDP (never reached when things work)


def _interval(msg_id: int, micros: float, command: int = 511) -> Message:
    return M.MAVLink_command_long_message(1, 1, command, 0, msg_id, micros, 0, 0, 0, 0, 0)


# --------------------------------------------------------------------------- sans-I/O
def test_a_rate_set_on_one_link_is_that_links_rate_only() -> None:
    v = Vehicle(1, (0.0, 0.0), HOME, Limits(), 0.0, links=2)
    (ack,) = [m for m, _ in v.handle(_interval(LOCAL, 200_000), 0.0, link=0)]
    assert ack.get_type() == "COMMAND_ACK" and ack.result == M.MAV_RESULT_ACCEPTED
    v.handle(_interval(ATTITUDE, -1), 0.0, link=1)
    counts: list[Counter[str]] = [Counter(), Counter()]
    common: Counter[str] = Counter()
    steps = int(round(20.0 / PHYSICS_DT))
    for k in range(1, steps + 1):
        now = k * PHYSICS_DT
        common.update(m.get_type() for m in v.step_to(now))
        for link in (0, 1):
            counts[link].update(m.get_type() for m in v.due_streams(link, now))
    # 20 s: 5 Hz on link 0, PX4's 30 Hz default on link 1 (plus the one due at boot).
    assert abs(counts[0]["LOCAL_POSITION_NED"] - 100) <= 1
    assert abs(counts[1]["LOCAL_POSITION_NED"] - 600) <= 1
    assert counts[1]["ATTITUDE"] == 0 and abs(counts[0]["ATTITUDE"] - 200) <= 1
    assert counts[0]["HEARTBEAT"] == counts[1]["HEARTBEAT"] > 0
    assert "LOCAL_POSITION_NED" not in common  # streams are per link, never common traffic


def test_get_message_interval_answers_for_the_link_asked_on() -> None:
    v = Vehicle(1, (0.0, 0.0), HOME, Limits(), 0.0, links=2)
    v.handle(_interval(LOCAL, 100_000), 0.0, link=1)
    v.handle(_interval(ATTITUDE, -1), 0.0, link=0)

    def asked(msg_id: int, link: int) -> int:
        out = [m for m, _ in v.handle(_interval(msg_id, 0, command=510), 0.0, link=link)]
        (reply,) = [m for m in out if m.get_type() == "MESSAGE_INTERVAL"]
        assert reply.message_id == msg_id
        return int(reply.interval_us)

    assert (asked(LOCAL, 0), asked(LOCAL, 1)) == (33333, 100_000)
    assert (asked(ATTITUDE, 0), asked(ATTITUDE, 1)) == (-1, 100_000)
    assert asked(M.MAVLINK_MSG_ID_PARAM_VALUE, 0) == 0  # not a stream


def test_one_message_object_serves_both_links_in_a_tick() -> None:
    v = Vehicle(1, (0.0, 0.0), HOME, Limits(), 0.0, links=2)
    v.step_to(0.0)
    first, second = v.due_streams(0, 0.0), v.due_streams(1, 0.0)
    assert [m.get_type() for m in first] == [m.get_type() for m in second]
    assert all(a is b for a, b in zip(first, second, strict=True))


# --------------------------------------------------------------------------- in memory
def test_events_reach_both_links_and_each_link_keeps_its_own_rates(seed: int) -> None:
    cfg = example_sim_config(n_vehicles=1, gcs_port=14550)

    async def scenario() -> list[Counter[str]]:
        net = MemoryNetwork()
        peers = [await net.bind(cfg.host, cfg.vehicles[0].port), await net.bind(cfg.host, 14550)]
        codecs = [MavlinkCodec(255, 190), MavlinkCodec(255, 190)]
        seen: list[Counter[str]] = [Counter(), Counter()]
        counting = asyncio.Event()

        async def listen(i: int) -> None:
            while True:
                data, _ = await peers[i].recv()
                for msg in codecs[i].feed_datagram(data):
                    if counting.is_set():
                        seen[i][msg.get_type()] += 1

        clock = ScaledClock(1.0)
        async with FleetSimulator(
            cfg, clock=clock, rng=np.random.default_rng(seed), bind=net.bind
        ) as sim:
            tasks = [asyncio.create_task(listen(i)) for i in (0, 1)]
            vehicle = (sim.local_address(1), sim.gcs_address(1))
            await clock.sleep(1.0)
            peers[0].send(codecs[0].encode(_interval(ATTITUDE, -1)), vehicle[0])
            peers[1].send(codecs[1].encode(_interval(LOCAL, 500_000)), vehicle[1])
            await clock.sleep(1.0)
            counting.set()
            arm = M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            peers[1].send(codecs[1].encode(arm), vehicle[1])  # "Armed by ..." to both links
            await clock.sleep(5.0)  # before the preflight auto-disarm (COM_DISARM_PRFLT 10 s)
            for task in tasks:
                task.cancel()
        return seen

    main, gcs = virtual_time.run(scenario())
    # 5 s counted: ATTITUDE 10 Hz on the GCS link only; LOCAL_POSITION_NED 30 Hz / 2 Hz.
    assert main["ATTITUDE"] == 0 and gcs["ATTITUDE"] >= 45
    assert main["LOCAL_POSITION_NED"] >= 145 and abs(gcs["LOCAL_POSITION_NED"] - 10) <= 2
    assert main["STATUSTEXT"] == gcs["STATUSTEXT"] >= 1
    assert gcs["COMMAND_ACK"] == 1 and main["COMMAND_ACK"] == 0  # replies go to the sender only
    assert main["NAMED_VALUE_FLOAT"] >= 20 and gcs["NAMED_VALUE_FLOAT"] >= 20  # 5 Hz on both


# --------------------------------------------------------------------------- real UDP
def _ack_then_count(
    conn: mavutil.mavfile, name: str, until: float
) -> tuple[bool, int]:  # (acked, messages of type ``name`` after the ack)
    acked, count = False, 0
    while time.monotonic() < until:
        msg = conn.recv_match(blocking=True, timeout=0.2)
        if msg is None:
            continue
        if msg.get_type() == "COMMAND_ACK" and msg.command == 511:
            acked, count = True, 0
        elif acked and msg.get_type() == name:
            count += 1
    return acked, count


@pytest.mark.slow  # real UDP sockets, real time
def test_attitude_off_on_one_real_udp_link_stays_on_the_other(seed: int) -> None:
    main_port, gcs_port = free_udp_port(), free_udp_port()
    cfg = example_sim_config(n_vehicles=1, base_port=main_port, gcs_port=gcs_port)
    main = mavutil.mavlink_connection(f"udpin:127.0.0.1:{main_port}", source_system=255)
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=255)

    async def scenario() -> list[tuple[bool, int]]:
        loop = asyncio.get_running_loop()
        async with FleetSimulator(cfg, clock=ScaledClock(1.0), rng=np.random.default_rng(seed)):
            results = []
            for off, on in ((main, gcs), (gcs, main)):
                for conn in (main, gcs):  # learn the vehicle's address on each link
                    await loop.run_in_executor(None, lambda c=conn: c.wait_heartbeat(timeout=WAIT))  # type: ignore[misc]
                off.mav.command_long_send(1, 1, 511, 0, ATTITUDE, -1, 0, 0, 0, 0, 0)
                on.mav.command_long_send(1, 1, 511, 0, ATTITUDE, 0, 0, 0, 0, 0, 0)
                until = time.monotonic() + 2.0
                results += await asyncio.gather(
                    *(
                        loop.run_in_executor(None, _ack_then_count, c, "ATTITUDE", until)
                        for c in (off, on)
                    )
                )
            return results

    try:
        (main_off, gcs_on, gcs_off, main_on) = asyncio.run(scenario())
    finally:
        main.close()
        gcs.close()
    assert main_off == (True, 0) and gcs_on[0] and gcs_on[1] > 0
    assert gcs_off == (True, 0) and main_on[0] and main_on[1] > 0


def test_a_stream_faster_than_the_tick_is_sent_once_per_tick() -> None:
    v = Vehicle(1, (0.0, 0.0), HOME, Limits(), 0.0)
    v.handle(_interval(ATTITUDE, 1), 0.0)  # 1 us
    ticks = [v.tick(k * 0.1) for k in range(1, 11)]
    assert [sum(m.get_type() == "ATTITUDE" for m in out) for out in ticks] == [1] * 10
