"""Vehicle commands of the fleet link: pre-flight wait, arm, take off, offboard, hold, land, return."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING

from ecfleet.fleet.gcs.commands import CommandSender, command_long
from ecfleet.fleet.gcs.config import FleetConfig
from ecfleet.fleet.gcs.rates import stream_requests
from ecfleet.fleet.gcs.router import Endpoint
from ecfleet.fleet.gcs.state import VehicleState
from ecfleet.fleet.gcs.streaming import SetpointStreams
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.codec import Message, mavlink
from ecfleet.fleet.mavlink.errors import (
    CommandRejected,
    DuplicateSystemId,
    FleetError,
    LinkTimeout,
    ProtocolViolation,
)
from ecfleet.fleet.mavlink.px4 import MODES
from ecfleet.fleet.mavlink.signing import MessageSigning
from ecfleet.records import Setpoint

__all__ = ["FleetCommands"]

FORCE_DISARM = 21196.0
# PX4 asks for a stream of at least a second before it accepts OFFBOARD (reference 1.1).
OFFBOARD_PRESTREAM = 1.0
OFFBOARD_ATTEMPTS = 5
OFFBOARD_BACKOFF = 0.5
REQUEST_INTERVAL = 1.0


class FleetCommands:
    """The command verbs of :class:`ecfleet.fleet.gcs.link.Fleet` (a mixin; the link supplies the state).

    Every verb sends through the command protocol (ACK matched on (vehicle, command),
    bounded retries) and then confirms its effect from a newer heartbeat.
    """

    config: FleetConfig
    clock: ScaledClock
    _commands: CommandSender
    _streams: SetpointStreams
    _endpoint_of: dict[int, Endpoint]
    _signing: MessageSigning | None
    vehicle_ids: list[int]

    if TYPE_CHECKING:  # provided by Fleet

        def _state(self, vehicle: int) -> VehicleState: ...
        def _send(self, vehicle: int, msg: Message) -> bool: ...
        def set_target(self, setpoint: Setpoint) -> None: ...
        def _stop_stream(self, vehicle: int) -> None: ...
        async def _stream_ready(self) -> None: ...
        async def wait_until(self, predicate: Callable[[], bool], timeout: float) -> bool: ...

    async def _confirm(
        self, vehicle: int, predicate: Callable[[VehicleState], bool], what: str, since: float
    ) -> None:
        """Wait for a heartbeat newer than ``since`` whose state satisfies ``predicate``."""
        state = self._state(vehicle)

        def ok() -> bool:
            return (
                state.last_heartbeat is not None
                and state.last_heartbeat >= since
                and predicate(state)
            )

        # Under heavy loss several heartbeats in a row can be missing: wait as long as for the ACK.
        timeout = self.config.command_deadline(self.clock.speedup)
        if not await self.wait_until(ok, timeout):
            raise LinkTimeout(
                f"{what} (heartbeat shows mode {state.mode}, armed={state.armed})", timeout, vehicle
            )

    async def wait_connected(self, timeout: float, vehicles: Iterable[int] | None = None) -> None:
        """Pre-flight: wait until every vehicle heartbeats and has position, home and origin.

        Missing HOME_POSITION / GPS_GLOBAL_ORIGIN are requested (REQUEST_MESSAGE) once a second.

        Discovery ends here: each vehicle's address is the one its first heartbeat came
        from, and a second address heartbeating with one of these system ids fails the
        pre-flight (afterwards it is a ``duplicate_system_id`` event).

        Raises
        ------
        LinkTimeout
            Naming each vehicle and what it still lacks.
        DuplicateSystemId
            If two addresses heartbeat as one of the vehicles.
        """
        ids = list(self.vehicle_ids if vehicles is None else vehicles)
        states = [self._state(v) for v in ids]
        deadline = self.clock.now() + timeout
        while True:
            self._check_duplicates(ids)
            missing = {s.system_id: s.missing() for s in states if s.missing()}
            if not missing:
                for v in ids:
                    self._endpoint_of[v].peers.settle([v])
                return
            remaining = deadline - self.clock.now()
            if remaining <= 0:
                detail = "; ".join(f"vehicle {v} lacks {', '.join(m)}" for v, m in missing.items())
                raise LinkTimeout(f"pre-flight state ({detail}){self.signing_hint()}", timeout)
            self._request_missing(missing)
            await self.wait_until(
                lambda: not any(s.missing() for s in states), min(REQUEST_INTERVAL, remaining)
            )

    def signing_hint(self) -> str:
        """Why a link may hear nothing or be ignored: signing problems seen so far ("" if none).

        On a signed link: packets that failed the signature checks. On an unsigned one: signed
        packets from the vehicles, which then ignore our unsigned commands.
        """
        stats = self._signing.stats if self._signing is not None else None
        if stats is None:
            signed = sum(e.stats.signed_unverified for e in set(self._endpoint_of.values()))
            if not signed:
                return ""
            return (
                f"; {signed} packets from the vehicles were signed (MAVLink 2 signing) and this "
                "link is not: signed vehicles ignore unsigned commands; give the mission their "
                "key ([link] signing_key or --signing-key)"
            )
        if not (stats.drops["bad_signature"] or stats.drops["unsigned"]):
            return ""
        return (
            f"; {stats.drops['bad_signature']} packets failed the signature check and "
            f"{stats.drops['unsigned']} were unsigned: check that the vehicles use the same "
            "signing key"
        )

    def _check_duplicates(self, ids: list[int]) -> None:
        for v in ids:
            peers = self._endpoint_of[v].peers
            other = peers.duplicates.get(v)
            if other is not None:
                raise DuplicateSystemId(v, peers.address_of[v], other)

    def _request_missing(self, missing: dict[int, list[str]]) -> None:
        wanted = {
            "home": mavlink.MAVLINK_MSG_ID_HOME_POSITION,
            "origin": mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
        }
        for v, items in missing.items():
            for item in items:
                if item in wanted and self._endpoint_of[v].knows(v):
                    # Fire-and-forget on purpose: the answer is the message itself, not the ACK.
                    self._send(v, command_long(v, mavlink.MAV_CMD_REQUEST_MESSAGE, [wanted[item]]))

    async def configure_telemetry(self, vehicle: int) -> list[str]:
        """Ask ``vehicle`` for the telemetry the link reads (:mod:`ecfleet.fleet.gcs.rates`).

        Waits for the vehicle's first heartbeat (so it can run beside :meth:`wait_connected`),
        then sends MAV_CMD_SET_MESSAGE_INTERVAL for each stream in turn, on this link only.
        A refusal is not an error (the vehicle then keeps streaming what it streamed).

        Returns
        -------
        list of str
            ``"<MESSAGE>: <why>"`` for each stream the vehicle did not accept (empty if all).
        """
        endpoint = self._endpoint_of[vehicle]
        deadline = self.config.command_deadline(self.clock.speedup)
        if not await self.wait_until(lambda: endpoint.knows(vehicle), deadline):
            return [f"no heartbeat within {deadline:g} s"]
        problems = []
        for msg_id, interval in stream_requests(self.config.position_rate_hz):
            name = mavlink.mavlink_map[msg_id].msgname
            try:
                result = await self._commands.request(
                    vehicle, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, [float(msg_id), interval]
                )
            except FleetError as exc:
                problems.append(f"{name}: {exc}")
                continue
            if result != mavlink.MAV_RESULT_ACCEPTED:
                entry = mavlink.enums["MAV_RESULT"].get(result)
                problems.append(f"{name}: {entry.name if entry is not None else result}")
        return problems

    async def arm(self, vehicle: int) -> None:
        """Arm ``vehicle``; returns once its heartbeat shows it armed."""
        since = self.clock.now()
        await self._commands.send(vehicle, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0])
        await self._confirm(vehicle, lambda s: s.armed, "armed", since)

    async def disarm(self, vehicle: int, force: bool = False) -> None:
        """Disarm ``vehicle`` (``force`` also in the air); returns once its heartbeat shows it disarmed."""
        since = self.clock.now()
        params = [0.0, FORCE_DISARM] if force else [0.0]
        await self._commands.send(vehicle, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, params)
        await self._confirm(vehicle, lambda s: not s.armed, "disarmed", since)

    async def takeoff(self, vehicle: int, altitude: float) -> None:
        """Take off to ``altitude`` metres above home.

        Returns once the command is accepted and the heartbeat shows TAKEOFF or HOLD
        (not when the altitude is reached). NAV_TAKEOFF param7 is an AMSL altitude
        (PX4), computed from the vehicle's HOME_POSITION.
        """
        state = self._state(vehicle)
        if state.home is None:
            raise ProtocolViolation(
                f"vehicle {vehicle}: home position unknown; call wait_connected first"
            )
        amsl = state.home.geodetic.altitude + float(altitude)
        since = self.clock.now()
        await self._commands.send(vehicle, mavlink.MAV_CMD_NAV_TAKEOFF, [math.nan] * 6 + [amsl])
        await self._confirm(
            vehicle, lambda s: s.mode in ("TAKEOFF", "HOLD"), "TAKEOFF or HOLD mode", since
        )

    async def _set_mode(self, vehicle: int, mode: str) -> int:
        main, sub = MODES[mode]
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self._state(vehicle).armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        return await self._commands.request(
            vehicle, mavlink.MAV_CMD_DO_SET_MODE, [float(base), float(main), float(sub)]
        )

    async def start_offboard(self, setpoint: Setpoint) -> None:
        """Stream ``setpoint`` for at least a second, then switch its vehicle to OFFBOARD.

        DO_SET_MODE is retried with a back-off while the vehicle answers
        TEMPORARILY_REJECTED; returns once the heartbeat shows OFFBOARD.
        """
        vehicle = setpoint.vehicle
        await self._stream_ready()
        self.set_target(setpoint)
        started = self._streams.started(vehicle)
        assert started is not None
        await self.clock.sleep_until(started + OFFBOARD_PRESTREAM + self._streams.period)
        for attempt in range(1, OFFBOARD_ATTEMPTS + 1):
            since = self.clock.now()
            result = await self._set_mode(vehicle, "OFFBOARD")
            if result == mavlink.MAV_RESULT_ACCEPTED:
                await self._confirm(vehicle, lambda s: s.mode == "OFFBOARD", "OFFBOARD mode", since)
                return
            if result != mavlink.MAV_RESULT_TEMPORARILY_REJECTED or attempt == OFFBOARD_ATTEMPTS:
                raise CommandRejected(vehicle, mavlink.MAV_CMD_DO_SET_MODE, result, "DO_SET_MODE")
            await self.clock.sleep(OFFBOARD_BACKOFF * attempt)

    async def hold(self, vehicle: int) -> None:
        """Switch ``vehicle`` to HOLD and stop its setpoint stream."""
        await self._mode_command(vehicle, "HOLD", None)

    async def land(self, vehicle: int) -> None:
        """Command NAV_LAND and stop the stream; returns once the heartbeat shows LAND."""
        await self._mode_command(vehicle, "LAND", mavlink.MAV_CMD_NAV_LAND)

    async def rtl(self, vehicle: int) -> None:
        """Command NAV_RETURN_TO_LAUNCH and stop the stream; returns once the heartbeat shows RTL."""
        await self._mode_command(vehicle, "RTL", mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)

    async def _mode_command(self, vehicle: int, mode: str, command: int | None) -> None:
        since = self.clock.now()
        if command is None:
            result = await self._set_mode(vehicle, mode)
            if result != mavlink.MAV_RESULT_ACCEPTED:
                raise CommandRejected(vehicle, mavlink.MAV_CMD_DO_SET_MODE, result, "DO_SET_MODE")
        else:
            await self._commands.send(vehicle, command, [])
        self._stop_stream(vehicle)
        await self._confirm(vehicle, lambda s: s.mode == mode, f"{mode} mode", since)
