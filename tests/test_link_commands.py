"""Command protocol against a fake vehicle on an in-memory link: retries, timeouts, ACK matching.

Every exchange runs on a virtual-time event loop: the ACK delays and timeouts below are exact,
however busy the machine is.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable

import pytest

from ecfleet.fleet.gcs.commands import CommandSender, command_long
from ecfleet.fleet.gcs.router import Endpoint, Router
from ecfleet.fleet.mavlink import virtual_time
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.codec import MavlinkCodec, mavlink
from ecfleet.fleet.mavlink.errors import CommandRejected, LinkTimeout
from ecfleet.fleet.mavlink.memnet import MemoryLink, MemoryNetwork
from ecfleet.records import CommandRecord

GCS = (245, 190)
SPEEDUP = 20.0  # clock seconds per loop second (the loop's seconds are virtual)

# A responder maps a received COMMAND_LONG to the ACKs to send: (delay s, source sysid, result, target sysid).
Responder = Callable[[mavlink.MAVLink_message], list[tuple[float, int, int, int]]]


class FakeVehicle:
    """Answers COMMAND_LONG as its responder says and records every command it received."""

    def __init__(
        self, link: MemoryLink, clock: ScaledClock, responder: Responder, sysid: int = 1
    ) -> None:
        self.link = link
        self.clock = clock
        self.responder = responder
        self.sysid = sysid
        self.codecs: dict[int, MavlinkCodec] = {}
        self.decoder = MavlinkCodec(sysid, 1)
        self.received: list[mavlink.MAVLink_message] = []

    def send(self, msg: mavlink.MAVLink_message, sysid: int | None = None) -> None:
        sysid = self.sysid if sysid is None else sysid
        codec = self.codecs.setdefault(sysid, MavlinkCodec(sysid, 1))
        self.link.send(codec.encode(msg), ("mem", 1))

    def hello(self) -> None:
        """Send one heartbeat: on udpin the controller can only answer once it heard us."""
        self.send(
            mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 1, 0, 3, 3
            )
        )

    async def run(self) -> None:
        async with asyncio.TaskGroup() as tg:
            while True:
                try:
                    data, _ = await self.link.recv()
                except ConnectionError:
                    return
                for msg in self.decoder.feed(data):
                    if msg.get_type() == "COMMAND_LONG":
                        self.received.append(msg)
                        for delay, src, result, target in self.responder(msg):
                            tg.create_task(self._ack_later(delay, msg.command, src, result, target))

    async def _ack_later(
        self, delay: float, command: int, src: int, result: int, target: int
    ) -> None:
        await self.clock.sleep(delay)
        self.send(
            mavlink.MAVLink_command_ack_message(command, result, 0, 0, target, GCS[1]), sysid=src
        )


async def _with_sender(
    responder: Responder,
    body: Callable[[CommandSender, FakeVehicle], object],
    retries: int = 3,
    timeout: float = 2.0,
) -> tuple[FakeVehicle, list[CommandRecord]]:
    clock = ScaledClock(SPEEDUP)
    net = MemoryNetwork()
    ours, theirs = await net.bind("mem", 1), await net.bind("mem", 2)
    router = Router()
    endpoint = Endpoint(ours, router, clock, *GCS, vehicles=(1, 2))
    records: list[CommandRecord] = []
    sender = CommandSender(
        clock, endpoint.send, *GCS, timeout=timeout, retries=retries, on_record=records.append
    )
    router.subscribe(1, "COMMAND_ACK", sender.handle_ack)
    router.subscribe(2, "COMMAND_ACK", sender.handle_ack)
    vehicle = FakeVehicle(theirs, clock, responder)
    vehicle.hello()
    endpoint.feed(*await ours.recv())
    assert endpoint.knows(1)
    async with asyncio.TaskGroup() as tg:
        tg.create_task(endpoint.run())
        tg.create_task(vehicle.run())
        try:
            await body(sender, vehicle)  # type: ignore[misc]
        finally:
            ours.close()
            theirs.close()
    return vehicle, records


def test_command_long_pads_unused_params_with_nan() -> None:
    msg = command_long(3, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0])
    assert msg.target_system == 3 and msg.target_component == 1 and msg.confirmation == 0
    assert msg.param1 == 1.0 and all(math.isnan(getattr(msg, f"param{i}")) for i in range(2, 8))


def test_accepted_on_first_attempt() -> None:
    async def body(sender: CommandSender, vehicle: FakeVehicle) -> None:
        await sender.send(1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0])

    vehicle, records = virtual_time.run(_with_sender(lambda m: [(0.01, 1, 0, GCS[0])], body))
    assert len(vehicle.received) == 1
    assert [(r.attempt, r.result) for r in records] == [(1, None), (1, mavlink.MAV_RESULT_ACCEPTED)]


@pytest.mark.parametrize("retries", [0, 2])
def test_link_timeout_after_retries(retries: int) -> None:
    async def body(sender: CommandSender, vehicle: FakeVehicle) -> None:
        with pytest.raises(LinkTimeout, match="COMMAND_ACK for NAV_TAKEOFF") as info:
            await sender.send(1, mavlink.MAV_CMD_NAV_TAKEOFF, [])
        assert info.value.vehicle == 1

    vehicle, records = virtual_time.run(
        _with_sender(lambda m: [], body, retries=retries, timeout=0.5)
    )
    assert len(vehicle.received) == retries + 1  # the same command, counted by confirmation
    assert [r.attempt for r in records] == list(range(1, retries + 2))
    assert [m.confirmation for m in vehicle.received] == list(range(retries + 1))
    assert all(m.command == mavlink.MAV_CMD_NAV_TAKEOFF for m in vehicle.received)


def test_denied_raises_command_rejected() -> None:
    async def body(sender: CommandSender, vehicle: FakeVehicle) -> None:
        with pytest.raises(CommandRejected) as info:
            await sender.send(1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0])
        assert (info.value.command, info.value.result) == (
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
            mavlink.MAV_RESULT_DENIED,
        )

    vehicle, _ = virtual_time.run(
        _with_sender(lambda m: [(0.01, 1, mavlink.MAV_RESULT_DENIED, GCS[0])], body)
    )
    assert len(vehicle.received) == 1


def test_ack_from_wrong_vehicle_or_to_another_gcs_is_ignored() -> None:
    """Only the target's own ACK to us counts: the first attempt's stray ACKs force a retry."""

    def responder(msg: mavlink.MAVLink_message) -> list[tuple[float, int, int, int]]:
        if msg.get_seq() == 0:
            return [
                (0.01, 2, 0, GCS[0]),
                (0.02, 1, 0, 77),
            ]  # wrong vehicle; addressed to another GCS
        return [(0.01, 1, 0, GCS[0])]

    async def body(sender: CommandSender, vehicle: FakeVehicle) -> None:
        await sender.send(1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0])

    vehicle, records = virtual_time.run(_with_sender(responder, body))
    assert len(vehicle.received) == 2
    sends = [r.attempt for r in records if r.result is None]
    assert sends == [1, 2]


def test_in_progress_extends_the_timeout() -> None:
    """IN_PROGRESS acks keep the command alive past several timeouts without retransmission."""

    def responder(msg: mavlink.MAVLink_message) -> list[tuple[float, int, int, int]]:
        progress = [(0.5 * k, 1, mavlink.MAV_RESULT_IN_PROGRESS, GCS[0]) for k in range(1, 12)]
        return [*progress, (6.2, 1, mavlink.MAV_RESULT_ACCEPTED, GCS[0])]  # three timeouts later

    async def body(sender: CommandSender, vehicle: FakeVehicle) -> None:
        await sender.send(1, mavlink.MAV_CMD_NAV_TAKEOFF, [], retries=0)

    vehicle, _ = virtual_time.run(_with_sender(responder, body))
    assert len(vehicle.received) == 1


def test_one_outstanding_per_vehicle_and_command() -> None:
    """A second request for the same (vehicle, command) waits; the fake sees them strictly in turn."""

    def responder(msg: mavlink.MAVLink_message) -> list[tuple[float, int, int, int]]:
        return [(0.5, 1, 0, GCS[0])]

    async def body(sender: CommandSender, vehicle: FakeVehicle) -> None:
        async with asyncio.TaskGroup() as tg:
            first = tg.create_task(sender.send(1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0]))
            second = tg.create_task(sender.send(1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [0.0]))
            other = tg.create_task(sender.send(1, mavlink.MAV_CMD_NAV_LAND, []))
            await vehicle.clock.sleep(0.2)
            # While the first ARM waits for its ACK, the LAND went out but the second ARM did not.
            assert [m.command for m in vehicle.received] == [400, 21] or [
                m.command for m in vehicle.received
            ] == [21, 400]
        assert first.done() and second.done() and other.done()

    vehicle, records = virtual_time.run(_with_sender(responder, body))
    arms = [m.param1 for m in vehicle.received if m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
    assert arms == [1.0, 0.0]
    assert all(r.attempt <= 1 for r in records)
