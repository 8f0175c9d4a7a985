"""Vehicle commands of the fleet link: pre-flight wait, arm, take off, offboard, hold, land, return.

Each verb follows the vehicle's autopilot (:mod:`ecfleet.fleet.gcs.autopilot`, read from its
heartbeat): PX4's OFFBOARD after a setpoint pre-stream, or ArduCopter's GUIDED.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Protocol

from ecfleet.fleet.gcs.commands import CommandSender, command_long
from ecfleet.fleet.gcs.config import FleetConfig
from ecfleet.fleet.gcs.endpoints import FleetEndpoints
from ecfleet.fleet.gcs.setpoint_driver import SetpointDriver
from ecfleet.fleet.gcs.state import VehicleState
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.codec import mavlink
from ecfleet.fleet.mavlink.errors import (
    CommandRejected,
    DuplicateSystemId,
    FleetError,
    LinkTimeout,
    ProtocolViolation,
)
from ecfleet.records import CommandRecord, Setpoint

__all__ = ["CommandCore", "FleetCommands"]

FORCE_DISARM = 21196.0
# PX4 enables OFFBOARD only after the setpoint stream has run for more than a second (PX4 user
# guide, Offboard Mode: the 2 Hz "proof of life" signal).
OFFBOARD_PRESTREAM = 1.0
OFFBOARD_ATTEMPTS = 5
OFFBOARD_BACKOFF = 0.5
REQUEST_INTERVAL = 1.0
# Clock s without a position from a vehicle that heartbeats before its streams are asked for
# again, when its autopilot streams only on request (ArduCopter: a reboot resets its streams).
RESTREAM_AFTER = 2.0


class CommandCore(Protocol):
    """What the command verbs need of the fleet link (:class:`~ecfleet.fleet.gcs.link.Fleet` is one)."""

    @property
    def config(self) -> FleetConfig: ...
    @property
    def clock(self) -> ScaledClock: ...
    @property
    def vehicle_ids(self) -> list[int]: ...
    def state(self, vehicle: int) -> VehicleState: ...
    def set_target(self, setpoint: Setpoint) -> None: ...
    def signing_hint(self) -> str: ...
    async def wait_until(self, predicate: Callable[[], bool], timeout: float) -> bool: ...


class FleetCommands:
    """The command verbs of a fleet link: pre-flight wait, arm, take off, offboard, hold, land, return.

    Every verb sends through the command protocol (:class:`CommandSender`: ACK matched on
    (vehicle, command), bounded retries) and then confirms its effect from a newer heartbeat.

    Parameters
    ----------
    fleet : CommandCore
        Vehicle state, waits, targets and the clock.
    endpoints : FleetEndpoints
        Sends to the vehicles and routes their COMMAND_ACKs here.
    setpoints : SetpointDriver
        The offboard setpoint stream (OFFBOARD needs one first; HOLD, LAND and RTL stop it).
    on_record : callable
        Receives a :class:`CommandRecord` for every transmission and every matched ACK.
    """

    def __init__(
        self,
        fleet: CommandCore,
        endpoints: FleetEndpoints,
        setpoints: SetpointDriver,
        on_record: Callable[[CommandRecord], None],
    ) -> None:
        self._fleet = fleet
        self._endpoints = endpoints
        self._setpoints = setpoints
        self._clock = clock = fleet.clock
        self._config = config = fleet.config
        self._sender = CommandSender(
            clock,
            endpoints.send,
            config.system_id,
            config.component_id,
            config.command_timeout,
            config.command_retries,
            on_record=on_record,
        )
        for v in fleet.vehicle_ids:
            endpoints.subscribe(v, "COMMAND_ACK", self._sender.handle_ack)
        self._asked: dict[int, float] = {}  # vehicle -> clock s its telemetry was last asked for

    async def _confirm(
        self, vehicle: int, predicate: Callable[[VehicleState], bool], what: str, since: float
    ) -> None:
        """Wait for a heartbeat newer than ``since`` whose state satisfies ``predicate``."""
        state = self._fleet.state(vehicle)

        def ok() -> bool:
            return (
                state.last_heartbeat is not None
                and state.last_heartbeat >= since
                and predicate(state)
            )

        # Under heavy loss several heartbeats in a row can be missing: wait as long as for the ACK.
        timeout = self._config.command_deadline(self._clock.speedup)
        if not await self._fleet.wait_until(ok, timeout):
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
        ids = list(self._fleet.vehicle_ids if vehicles is None else vehicles)
        states = [self._fleet.state(v) for v in ids]
        deadline = self._clock.now() + timeout
        while True:
            self._check_duplicates(ids)
            missing = {s.system_id: s.missing() for s in states if s.missing()}
            if not missing:
                for v in ids:
                    self._endpoints.settle(v)
                return
            remaining = deadline - self._clock.now()
            if remaining <= 0:
                detail = "; ".join(f"vehicle {v} lacks {', '.join(m)}" for v, m in missing.items())
                raise LinkTimeout(
                    f"pre-flight state ({detail}){self._fleet.signing_hint()}", timeout
                )
            self._request_missing(missing)
            await self._fleet.wait_until(
                lambda: not any(s.missing() for s in states), min(REQUEST_INTERVAL, remaining)
            )

    def _check_duplicates(self, ids: list[int]) -> None:
        for v in ids:
            duplicate = self._endpoints.duplicate(v)
            if duplicate is not None:
                raise DuplicateSystemId(v, *duplicate)

    def _request_missing(self, missing: dict[int, list[str]]) -> None:
        wanted = {
            "home": mavlink.MAVLINK_MSG_ID_HOME_POSITION,
            "origin": mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
        }
        for v, items in missing.items():
            for item in items:
                if item in wanted and self._endpoints.knows(v):
                    # Fire-and-forget on purpose: the answer is the message itself, not the ACK.
                    self._endpoints.send(
                        v, command_long(v, mavlink.MAV_CMD_REQUEST_MESSAGE, [wanted[item]])
                    )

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
        deadline = self._config.command_deadline(self._clock.speedup)
        if not await self._fleet.wait_until(lambda: self._endpoints.knows(vehicle), deadline):
            return [f"no heartbeat within {deadline:g} s"]
        problems = []
        self._asked[vehicle] = self._clock.now()
        autopilot = self._fleet.state(vehicle).autopilot
        for msg_id, interval in autopilot.stream_requests(self._config.position_rate_hz):
            name = mavlink.mavlink_map[msg_id].msgname
            try:
                result = await self._sender.request(
                    vehicle,
                    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                    autopilot.interval_params(msg_id, interval),
                )
            except FleetError as exc:
                problems.append(f"{name}: {exc}")
                continue
            if result != mavlink.MAV_RESULT_ACCEPTED:
                entry = mavlink.enums["MAV_RESULT"].get(result)
                problems.append(f"{name}: {entry.name if entry is not None else result}")
        return problems

    def ask_again(self, now: float) -> None:
        """Ask again for the telemetry of a vehicle that heartbeats but sends no position.

        Only for an autopilot that streams nothing until asked (ArduCopter: after a reboot
        only HEARTBEAT flows, so without this its new boot would never show); at most every
        :data:`RESTREAM_AFTER` s, without waiting for the ACKs (MAVProxy re-asks every 15 s).
        """
        for v, asked in self._asked.items():
            state = self._fleet.state(v)
            if state.autopilot.streams_by_default or state.lost or now - asked < RESTREAM_AFTER:
                continue
            if state.position_time is not None and now - state.position_time < RESTREAM_AFTER:
                continue
            self._asked[v] = now
            autopilot = state.autopilot
            for msg_id, interval in autopilot.stream_requests(self._config.position_rate_hz):
                params = autopilot.interval_params(msg_id, interval)
                self._endpoints.send(
                    v, command_long(v, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, params)
                )

    async def arm(self, vehicle: int) -> None:
        """Arm ``vehicle``; returns once its heartbeat shows it armed.

        An autopilot that takes off only from one mode (ArduCopter: GUIDED) is switched to it
        first, so that the take-off follows the arming at once (ArduCopter disarms by itself
        after DISARM_DELAY on the ground).
        """
        autopilot = self._fleet.state(vehicle).autopilot
        if autopilot.arm_mode is not None and self._fleet.state(vehicle).mode != autopilot.arm_mode:
            await self._switch(vehicle, autopilot.arm_mode)
        since = self._clock.now()
        await self._sender.send(vehicle, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1.0])
        await self._confirm(vehicle, lambda s: s.armed, "armed", since)

    async def disarm(self, vehicle: int, force: bool = False) -> None:
        """Disarm ``vehicle`` (``force`` also in the air); returns once its heartbeat shows it disarmed."""
        since = self._clock.now()
        params = [0.0, FORCE_DISARM] if force else [0.0]
        await self._sender.send(vehicle, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, params)
        await self._confirm(vehicle, lambda s: not s.armed, "disarmed", since)

    async def takeoff(self, vehicle: int, altitude: float) -> None:
        """Take off to ``altitude`` metres above home.

        Returns once the command is accepted and the heartbeat shows a take-off mode of the
        autopilot (PX4: TAKEOFF or HOLD; ArduCopter: GUIDED), not when the altitude is
        reached. NAV_TAKEOFF param7 is an AMSL altitude for PX4, computed from the vehicle's
        HOME_POSITION, and the height above home for ArduCopter.
        """
        state = self._fleet.state(vehicle)
        if state.home is None:
            raise ProtocolViolation(
                f"vehicle {vehicle}: home position unknown; call wait_connected first"
            )
        autopilot = state.autopilot
        params = autopilot.takeoff_params(state.home.geodetic.altitude, altitude)
        modes = autopilot.takeoff_modes
        since = self._clock.now()
        await self._sender.send(vehicle, mavlink.MAV_CMD_NAV_TAKEOFF, params)
        await self._confirm(vehicle, lambda s: s.mode in modes, " or ".join(modes) + " mode", since)

    async def _set_mode(self, vehicle: int, mode: str) -> int:
        state = self._fleet.state(vehicle)
        params = state.autopilot.set_mode_params(mode, state.armed)
        return await self._sender.request(vehicle, mavlink.MAV_CMD_DO_SET_MODE, params)

    async def _switch(self, vehicle: int, mode: str) -> None:
        """DO_SET_MODE to ``mode``; returns once the heartbeat shows it."""
        since = self._clock.now()
        result = await self._set_mode(vehicle, mode)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise CommandRejected(vehicle, mavlink.MAV_CMD_DO_SET_MODE, result, "DO_SET_MODE")
        await self._confirm(vehicle, lambda s: s.mode == mode, f"{mode} mode", since)

    async def start_offboard(self, setpoint: Setpoint) -> None:
        """Stream ``setpoint`` and switch its vehicle to position control (OFFBOARD / GUIDED).

        PX4 needs the stream for at least a second first; ArduCopter's GUIDED needs none (and
        holds its last position target). DO_SET_MODE is retried with a back-off while the
        vehicle answers TEMPORARILY_REJECTED; returns once the heartbeat shows the mode.
        """
        vehicle = setpoint.vehicle
        autopilot = self._fleet.state(vehicle).autopilot
        mode = autopilot.offboard
        await self._setpoints.ready()
        self._fleet.set_target(setpoint)
        if autopilot.prestream:
            started = self._setpoints.started(vehicle)
            assert started is not None
            await self._clock.sleep_until(started + OFFBOARD_PRESTREAM + self._setpoints.period)
        for attempt in range(1, OFFBOARD_ATTEMPTS + 1):
            since = self._clock.now()
            result = await self._set_mode(vehicle, mode)
            if result == mavlink.MAV_RESULT_ACCEPTED:
                await self._confirm(vehicle, lambda s: s.mode == mode, f"{mode} mode", since)
                return
            if result != mavlink.MAV_RESULT_TEMPORARILY_REJECTED or attempt == OFFBOARD_ATTEMPTS:
                raise CommandRejected(vehicle, mavlink.MAV_CMD_DO_SET_MODE, result, "DO_SET_MODE")
            await self._clock.sleep(OFFBOARD_BACKOFF * attempt)

    async def hold(self, vehicle: int) -> None:
        """Switch ``vehicle`` to its hold mode (PX4 HOLD, ArduCopter LOITER); stop its stream."""
        await self._mode_command(vehicle, self._fleet.state(vehicle).autopilot.hold, None)

    async def land(self, vehicle: int) -> None:
        """Land (PX4: NAV_LAND; ArduCopter: LAND mode), stop the stream; returns once the heartbeat shows it."""
        autopilot = self._fleet.state(vehicle).autopilot
        command = mavlink.MAV_CMD_NAV_LAND if autopilot.mode_commands else None
        await self._mode_command(vehicle, autopilot.land, command)

    async def rtl(self, vehicle: int) -> None:
        """Return (PX4: NAV_RETURN_TO_LAUNCH; ArduCopter: RTL mode), stop the stream; confirmed from the heartbeat."""
        autopilot = self._fleet.state(vehicle).autopilot
        command = mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH if autopilot.mode_commands else None
        await self._mode_command(vehicle, autopilot.rtl, command)

    async def _mode_command(self, vehicle: int, mode: str, command: int | None) -> None:
        since = self._clock.now()
        if command is None:
            result = await self._set_mode(vehicle, mode)
            if result != mavlink.MAV_RESULT_ACCEPTED:
                raise CommandRejected(vehicle, mavlink.MAV_CMD_DO_SET_MODE, result, "DO_SET_MODE")
        else:
            await self._sender.send(vehicle, command, [])
        self._setpoints.stop(vehicle)
        await self._confirm(vehicle, lambda s: s.mode == mode, f"{mode} mode", since)
