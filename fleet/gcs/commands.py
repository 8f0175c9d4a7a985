"""MAVLink command protocol: COMMAND_LONG retried with its confirmation counter, ACKs matched on (vehicle, command)."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.codec import Message, mavlink
from ecfleet.fleet.mavlink.errors import CommandRejected, LinkTimeout, ProtocolViolation
from ecfleet.records import CommandRecord

__all__ = ["CommandSender", "command_long", "command_name"]

NAN = math.nan
# Sends one message to one vehicle; returns False if it could not be sent (peer never heard).
SendFn = Callable[[int, Message], bool]
# Replies travel in real time (scheduling, network), not in clock time: however fast the clock
# runs, an attempt waits at least this many real seconds.
MIN_REPLY_REAL = 0.1
# COMMAND_LONG.confirmation is a uint8: later retransmissions all carry 255.
MAX_CONFIRMATION = 255


def command_name(command: int) -> str:
    """MAV_CMD name without the ``MAV_CMD_`` prefix, e.g. ``"COMPONENT_ARM_DISARM"``."""
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name.removeprefix("MAV_CMD_") if entry is not None else str(command)


def command_long(
    target_system: int,
    command: int,
    params: Sequence[float],
    target_component: int = mavlink.MAV_COMP_ID_AUTOPILOT1,
) -> Message:
    """A COMMAND_LONG with ``params`` padded to seven with NaN (unused, PX4 convention)."""
    if len(params) > 7:
        raise ProtocolViolation(f"COMMAND_LONG takes at most 7 params, got {len(params)}")
    p = [float(x) for x in params] + [NAN] * (7 - len(params))
    return mavlink.MAVLink_command_long_message(target_system, target_component, command, 0, *p)


@dataclass
class _Pending:
    done: asyncio.Future[int]
    progress: asyncio.Event = field(default_factory=asyncio.Event)
    attempt: int = 0


class CommandSender:
    """Sends commands and waits for their COMMAND_ACK, one outstanding per (vehicle, command).

    The waiter is registered before the command is sent; each attempt waits
    ``timeout`` clock seconds; an IN_PROGRESS ack re-arms that timeout without a
    retransmission; up to ``retries`` retransmissions follow a silent attempt, each
    with the next value of COMMAND_LONG's ``confirmation`` counter (0 for the first
    transmission, as the MAVLink command protocol has it), so a retry after a lost
    ACK is the same command again: every verb we send is idempotent on the vehicle
    (arming an armed vehicle, entering the mode it is in, are accepted). An ACK counts
    only if it comes from the vehicle's autopilot component and is addressed to us
    (or to 0).

    Parameters
    ----------
    clock : ScaledClock
        Controller clock; all timeouts are in its seconds.
    send : callable
        ``send(vehicle, msg) -> bool`` puts one message on the vehicle's link.
    system_id, component_id : int
        Our ids, to check an ACK's target.
    timeout : float
        Clock seconds per attempt (at least :data:`MIN_REPLY_REAL` real seconds).
    retries : int
        Retransmissions after the first attempt.
    on_record : callable, optional
        Receives a :class:`CommandRecord` for every transmission and every matched ACK.
    """

    def __init__(
        self,
        clock: ScaledClock,
        send: SendFn,
        system_id: int,
        component_id: int,
        timeout: float = 0.5,
        retries: int = 3,
        on_record: Callable[[CommandRecord], None] | None = None,
    ) -> None:
        self.clock = clock
        self._send = send
        self.system_id = system_id
        self.component_id = component_id
        self.timeout = float(timeout)
        self.retries = int(retries)
        self._on_record = on_record or (lambda record: None)
        self._pending: dict[tuple[int, int], _Pending] = {}
        self._locks: dict[tuple[int, int], asyncio.Lock] = {}
        self.unmatched_acks = 0

    def handle_ack(self, msg: Message, now: float) -> bool:
        """Feed one COMMAND_ACK; return True if it completed or extended a pending command."""
        if msg.get_srcComponent() != mavlink.MAV_COMP_ID_AUTOPILOT1:
            return False
        if msg.target_system not in (0, self.system_id) or msg.target_component not in (
            0,
            self.component_id,
        ):
            return False
        key = (msg.get_srcSystem(), msg.command)
        pending = self._pending.get(key)
        # An ACK's record carries the attempt it answers (0 when nothing was pending).
        attempt = pending.attempt if pending is not None else 0
        self._on_record(
            CommandRecord(
                key[0], now, msg.command, command_name(msg.command), (), attempt, int(msg.result)
            )
        )
        if pending is None or pending.done.done():
            self.unmatched_acks += 1
            return False
        if msg.result == mavlink.MAV_RESULT_IN_PROGRESS:
            pending.progress.set()
        else:
            pending.done.set_result(int(msg.result))
        return True

    async def send(
        self,
        vehicle: int,
        command: int,
        params: Sequence[float],
        timeout: float | None = None,
        retries: int | None = None,
    ) -> None:
        """Send a command and wait until it is ACCEPTED.

        Raises
        ------
        CommandRejected
            The vehicle answered with a result other than ACCEPTED / IN_PROGRESS.
        LinkTimeout
            No final ACK after all attempts.
        """
        result = await self.request(vehicle, command, params, timeout, retries)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise CommandRejected(vehicle, command, result, command_name(command))

    async def request(
        self,
        vehicle: int,
        command: int,
        params: Sequence[float],
        timeout: float | None = None,
        retries: int | None = None,
    ) -> int:
        """Send a command and return the final MAV_RESULT of its ACK (raises LinkTimeout)."""
        key = (vehicle, command)
        lock = self._locks.setdefault(key, asyncio.Lock())
        async with lock:  # one outstanding per (vehicle, command)
            pending = _Pending(asyncio.get_running_loop().create_future())
            self._pending[key] = pending
            try:
                return await self._attempts(
                    vehicle,
                    command,
                    params,
                    pending,
                    self.timeout if timeout is None else timeout,
                    self.retries if retries is None else retries,
                )
            finally:
                del self._pending[key]

    async def _attempts(
        self,
        vehicle: int,
        command: int,
        params: Sequence[float],
        pending: _Pending,
        timeout: float,
        retries: int,
    ) -> int:
        timeout = max(timeout, MIN_REPLY_REAL * self.clock.speedup)
        msg = command_long(vehicle, command, params)
        record_params = (
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            msg.param5,
            msg.param6,
            msg.param7,
        )
        name = command_name(command)
        for attempt in range(1, retries + 2):
            pending.attempt = attempt
            msg.confirmation = min(attempt - 1, MAX_CONFIRMATION)
            self._on_record(
                CommandRecord(vehicle, self.clock.now(), command, name, record_params, attempt)
            )
            self._send(vehicle, msg)
            deadline = self.clock.now() + timeout
            while not pending.done.done():
                remaining = deadline - self.clock.now()
                if remaining <= 0:
                    break
                progress = asyncio.ensure_future(pending.progress.wait())
                waited: set[asyncio.Future[Any]] = {pending.done, progress}
                try:
                    await asyncio.wait(
                        waited,
                        timeout=self.clock.real_seconds(remaining),
                        return_when=asyncio.FIRST_COMPLETED,
                    )
                finally:
                    progress.cancel()
                if pending.progress.is_set():  # IN_PROGRESS: the vehicle is working on it
                    pending.progress.clear()
                    deadline = self.clock.now() + timeout
            if pending.done.done():
                return pending.done.result()
        raise LinkTimeout(f"COMMAND_ACK for {name}", timeout * (retries + 1), vehicle)
