"""Asyncio shell of the fleet simulator: N PX4-like vehicles, each on its own UDP socket(s)."""

from __future__ import annotations

import asyncio
import logging
import math
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ecfleet.coverage.separation import SeparationMonitor
from ecfleet.errors import ParameterError
from ecfleet.fleet.mavlink.clock import Clock, ScaledClock
from ecfleet.fleet.mavlink.codec import MavlinkCodec, Message, mavlink
from ecfleet.fleet.mavlink.errors import HostUnavailable
from ecfleet.fleet.mavlink.frames import Geodetic, MissionFrame
from ecfleet.fleet.mavlink.signing import LinkSigning, MessageSigning, SigningStats
from ecfleet.fleet.mavlink.signing_state import SigningStateFile
from ecfleet.fleet.mavlink.transport import (
    Address,
    DatagramLink,
    FaultyLink,
    LinkFactory,
    UdpLink,
)
from ecfleet.fleet.sim.config import SimConfig, VehicleSpec
from ecfleet.fleet.sim.flavours import vehicle_class
from ecfleet.fleet.sim.vehicle import REPLY, Vehicle, VehicleTruth

__all__ = ["FleetSimulator", "VehicleTruth", "home_of"]

log = logging.getLogger(__name__)

PEER_TIMEOUT = 10.0  # sim s: keep sending telemetry to a peer this long after it last spoke
# Sim seconds of physics one tick steps at most: a vehicle further behind (the host was paused
# or cannot keep up with the speed-up) skips the rest, so no tick blocks the loop for long.
MAX_TICK_SPAN = 1.0
# Real seconds without a setpoint before a vehicle's OFFBOARD counts as lost, at the least (PX4's
# COM_OF_LOSS_T is 1 s of vehicle time: 0.1 s of a host's time at speed-up 10, shorter than the
# stalls of a busy host).
OFFBOARD_REAL_FLOOR = 0.5
COMPONENT_ID = 1


def home_of(config: SimConfig, spec: VehicleSpec) -> Geodetic:
    """Geodetic home of a vehicle: the mission origin displaced by its spawn point, at the origin's altitude."""
    o = config.origin
    g = MissionFrame(o).to_geodetic(spec.start_north, spec.start_east, 0.0)
    return Geodetic(g.latitude, g.longitude, o.altitude)


@dataclass(eq=False)
class _Unit:
    """One simulated vehicle with its sockets, codecs and peers."""

    vehicle: Vehicle
    spec: VehicleSpec
    links: list[DatagramLink]
    fixed: list[tuple[int, Address]]  # (link index, address) always sent to
    peers: dict[tuple[int, Address], float] = field(default_factory=dict)  # -> last heard (sim s)
    parsers: dict[tuple[int, Address], MavlinkCodec] = field(default_factory=dict)
    encoders: dict[tuple[int, Address], MavlinkCodec] = field(default_factory=dict)
    signing: list[LinkSigning] | None = None  # per link index, on a signed simulator
    system_signing: MessageSigning | None = None  # the vehicle's one state, shared by its links
    dead: bool = False  # killed: no physics, no traffic
    silent: bool = False  # keeps flying, sends and hears nothing

    def _encoder(self, key: tuple[int, Address]) -> MavlinkCodec:
        codec = self.encoders.get(key)
        if codec is None:
            codec = self.encoders[key] = self.codec(key[0])
        return codec

    def codec(self, index: int) -> MavlinkCodec:
        """A new codec for a peer of link ``index`` (signing with that link's id when keyed)."""
        signing = self.signing[index] if self.signing is not None else None
        return MavlinkCodec(self.vehicle.system_id, COMPONENT_ID, signing)

    def send(self, msg: Message, key: tuple[int, Address]) -> None:
        self.links[key[0]].send(self._encoder(key).encode(msg), key[1])

    def destinations(self, now: float) -> list[tuple[int, Address]]:
        out = list(self.fixed)
        for key, heard in list(self.peers.items()):
            if now - heard > PEER_TIMEOUT:
                del self.peers[key]
                self.parsers.pop(key, None)
                if key not in self.fixed:
                    self.encoders.pop(key, None)
            elif key not in out:
                out.append(key)
        return out

    def broadcast(self, msgs: list[Message], now: float) -> None:
        if not msgs:
            return
        for key in self.destinations(now):
            for msg in msgs:
                self.send(msg, key)

    def tick(self, now: float) -> None:
        """Step the vehicle to ``now``; send each link's due streams (main, GCS) and the common traffic."""
        v = self.vehicle
        common = v.step_to(now, MAX_TICK_SPAN)
        streams = [v.due_streams(0, now)]
        if len(self.links) > 1:
            streams.append(v.due_streams(1, now))
        if self.silent or not (common or streams[0] or streams[-1]):
            return
        for key in self.destinations(now):
            for msg in streams[key[0]]:
                self.send(msg, key)
            for msg in common:
                self.send(msg, key)


class FleetSimulator:
    """Run the vehicles of a :class:`SimConfig` on UDP until the ``async with`` block ends.

    Parameters
    ----------
    config : SimConfig
        Vehicles, origin, field and limits.
    clock : Clock, optional
        Sim clock (default real time, ``ScaledClock(1.0)``); every rate and timeout reads it.
    rng : numpy.random.Generator, optional
        Parent of the vehicles' sensor-noise generators (one child per vehicle).
    tick_interval : float, optional
        Sim seconds between wake-ups of the stepping task; default
        ``clamp(0.02 * speedup, 0.02, 0.1)`` (50 Hz physics runs in between).
    bind : LinkFactory, optional
        Opens every link of every vehicle (default :meth:`UdpLink.bind`). With a
        custom one, ``config.host`` is used as given, without name resolution.
    signing_state : path, optional
        On a signed simulator, the folder where each vehicle's signing state (newest
        timestamps per stream, local timestamp) survives a restart of the simulator
        (:class:`~ecfleet.fleet.mavlink.signing_state.SigningStateFile`; ``ecfleet sim`` passes
        one). Default None: kept in memory only, over vehicle reboots (:meth:`restart`) but
        not over a new simulator.

    Each vehicle is one MAVLink system with one signing state for all its sockets: a signed
    frame obeyed on one socket is a replay on the other.

    Examples
    --------
    >>> async with FleetSimulator(SimConfig.default(2), clock=ScaledClock(5.0)) as sim:  # doctest: +SKIP
    ...     await sim.wait_ready()
    ...     sim.truth(1)
    """

    def __init__(
        self,
        config: SimConfig,
        clock: Clock | None = None,
        rng: np.random.Generator | None = None,
        tick_interval: float | None = None,
        *,
        bind: LinkFactory | None = None,
        signing_state: str | Path | None = None,
    ) -> None:
        self.config = config
        self.clock: Clock = clock if clock is not None else ScaledClock(1.0)
        self._rng = rng if rng is not None else np.random.default_rng()
        speedup = self.clock.speedup
        self.tick_interval = (
            tick_interval if tick_interval is not None else min(0.1, max(0.02, 0.02 * speedup))
        )
        self._bind_link: LinkFactory | None = bind
        self._signing_state = None if signing_state is None else Path(signing_state)
        # Counters of every vehicle's signing (each vehicle has a state of its own).
        self._signing_stats = SigningStats() if config.signing_key else None
        self._fault_rng: np.random.Generator | None = None
        self._units: dict[int, _Unit] = {}
        self._tg: asyncio.TaskGroup | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._ready = asyncio.Event()
        self._ticked = asyncio.Condition()
        self.errors = 0
        # Airborne vehicles closer than the separation radius (``config.separation``).
        self._separation = SeparationMonitor(config.separation) if config.separation > 0 else None
        self.separation_breaches = 0

    # ------------------------------------------------------------------ lifecycle
    async def __aenter__(self) -> FleetSimulator:
        await self._bind()
        tg = asyncio.TaskGroup()
        await tg.__aenter__()
        self._tg = tg
        for unit in self._units.values():
            for index, link in enumerate(unit.links):
                self._tasks.append(tg.create_task(self._receive(unit, index, link)))
        self._tasks.append(tg.create_task(self._run()))
        return self

    async def __aexit__(self, *exc: object) -> None:
        for task in self._tasks:
            task.cancel()
        try:
            if self._tg is not None:
                await self._tg.__aexit__(None, None, None)
        finally:
            self._close()
            self._tasks.clear()
            self._tg = None
            for unit in self._units.values():  # a clean exit: store the exact signing state
                if unit.system_signing is not None:
                    unit.system_signing.close()

    async def _resolve(self) -> tuple[str, LinkFactory]:
        """The host to bind and send to, and the link factory."""
        host = self.config.host
        if self._bind_link is not None:
            return host, self._bind_link
        # Resolve once, so replies from "localhost" peers match the fixed destination.
        try:
            infos = await asyncio.get_running_loop().getaddrinfo(host, None, family=socket.AF_INET)
        except OSError as exc:
            problem = f"does not resolve to an IPv4 address ({exc.strerror or exc})"
            raise HostUnavailable(host, problem, "vehicles.host") from None
        return str(infos[0][4][0]), UdpLink.bind

    async def _open(self, bind: LinkFactory, host: str, port: int) -> DatagramLink:
        try:
            link = await bind(host, port)
        except HostUnavailable as exc:
            raise HostUnavailable(exc.host, exc.problem, "vehicles.host") from None
        if self._fault_rng is None:
            return link
        faults = self.config.faults
        return FaultyLink(link, self._fault_rng.spawn(1)[0], send=faults, receive=faults)

    async def _bind(self) -> None:
        cfg = self.config
        host, bind = await self._resolve()
        now = self.clock.now()
        unix_offset = time.time() - now
        rngs = self._rng.spawn(len(cfg.vehicles))
        if cfg.faults.active:  # drawn after the vehicles' streams, which stay as without faults
            seed = cfg.fault_seed
            self._fault_rng = (
                np.random.default_rng(seed) if seed is not None else self._rng.spawn(1)[0]
            )
        links: list[DatagramLink] = []
        try:
            for spec, rng in zip(cfg.vehicles, rngs, strict=True):
                links = [await self._open(bind, host, spec.local_port)]
                fixed = [(0, (host, spec.port))]
                if cfg.gcs_port:
                    links.append(await self._open(bind, host, 0))
                    fixed.append((1, (host, cfg.gcs_port)))
                vehicle = vehicle_class(spec.autopilot)(
                    spec.system_id,
                    (spec.start_north, spec.start_east),
                    home_of(cfg, spec),
                    cfg.limits,
                    now,
                    field=cfg.field,
                    noise_std=cfg.noise_std,
                    sensor_rate_hz=cfg.sensor_rate_hz,
                    rng=rng,
                    unix_offset=unix_offset,
                    battery=cfg.battery,
                    charge=spec.charge,
                    links=len(links),
                    offboard_floor=OFFBOARD_REAL_FLOOR * self.clock.speedup,
                )
                system = self._system_signing(spec.system_id)
                # Link id = link index: 0 main, 1 GCS link; one replay table for both.
                signing = None if system is None else [system.link(i) for i in range(len(links))]
                self._units[spec.system_id] = _Unit(
                    vehicle, spec, links, fixed, signing=signing, system_signing=system
                )
        except BaseException:
            for link in links:
                link.close()
            self._close()
            raise

    def _system_signing(self, system_id: int) -> MessageSigning | None:
        """The signing state of vehicle ``system_id`` (read from its file if there is a folder)."""
        key = self.config.signing_key
        if key is None:
            return None
        store = None
        if self._signing_state is not None:
            store = SigningStateFile(self._signing_state, key, system_id)
        # Signing timestamps are UTC wall-clock time, whatever the clock's speed-up.
        return MessageSigning(key, time.time, stats=self._signing_stats, store=store)

    def _close(self) -> None:
        for unit in self._units.values():
            for link in unit.links:
                link.close()

    async def wait_ready(self, timeout: float = 10.0) -> None:
        """Wait (at most ``timeout`` real seconds) until every vehicle has sent its first telemetry."""
        async with asyncio.timeout(timeout):
            await self._ready.wait()

    async def wait_until(self, predicate: Callable[[], bool], timeout: float = 30.0) -> None:
        """Wait until ``predicate()`` is true, checking after every physics tick.

        Parameters
        ----------
        predicate : callable
            Called with no arguments, e.g. ``lambda: sim.truth(1).armed``.
        timeout : float
            Bound in real seconds; ``TimeoutError`` when it expires.
        """
        async with asyncio.timeout(timeout), self._ticked:
            await self._ticked.wait_for(predicate)

    # ------------------------------------------------------------------ tasks
    async def _run(self) -> None:
        deadline = self.clock.now()
        while True:
            # Let the receivers handle datagrams that arrived with this wake-up first, so a
            # late wake-up does not judge setpoints already in the socket as missing.
            await asyncio.sleep(0)
            now = self.clock.now()
            for unit in self._units.values():
                if unit.dead:
                    continue
                try:
                    unit.tick(now)
                except Exception:  # one vehicle's bug must not stop the fleet
                    self.errors += 1
                    log.exception("vehicle %d: tick failed", unit.vehicle.system_id)
            self._check_separation(now)
            self._ready.set()
            async with self._ticked:
                self._ticked.notify_all()
            deadline = max(deadline + self.tick_interval, now)
            await self.clock.sleep(deadline - self.clock.now())

    def _check_separation(self, now: float) -> None:
        """Flag airborne vehicles newly closer than the separation radius: STATUSTEXT from both."""
        monitor = self._separation
        if monitor is None:
            return
        flying = [
            (sid, t)
            for sid, unit in self._units.items()
            if not unit.dead and not (t := unit.vehicle.truth()).landed
        ]
        if len(flying) < 2:
            return
        ids = [sid for sid, _ in flying]
        points = np.array([(t.north, t.east) for _, t in flying])
        altitudes = np.array([t.up for _, t in flying])
        for approach in monitor.update_all(now, ids, points, altitudes):
            self.separation_breaches += 1
            a, b = approach.vehicles
            log.warning("vehicles %d and %d %.2f m apart", a, b, approach.distance)
            for own, other in ((a, b), (b, a)):
                self._units[own].vehicle.status(
                    mavlink.MAV_SEVERITY_WARNING,
                    f"separation: {approach.distance:.1f} m from vehicle {other}",
                )

    @property
    def closest_approach(self) -> float:
        """Closest horizontal approach of two airborne vehicles in one band so far, m (inf: none seen)."""
        return self._separation.closest if self._separation is not None else math.inf

    async def _receive(self, unit: _Unit, index: int, link: DatagramLink) -> None:
        while True:
            try:
                data, address = await link.recv()
            except ConnectionError:
                return
            if unit.dead or unit.silent:
                continue
            key = (index, address)
            parser = unit.parsers.get(key)
            if parser is None:
                parser = unit.parsers[key] = unit.codec(index)
            now = self.clock.now()
            msgs = parser.feed_datagram(data)
            if msgs:  # only a peer that speaks MAVLink becomes a telemetry destination
                unit.peers[key] = now
            for msg in msgs:
                self._dispatch(unit, msg, key, now)

    def _dispatch(self, unit: _Unit, msg: Message, key: tuple[int, Address], now: float) -> None:
        try:
            out = unit.vehicle.handle(msg, now, key[0])
        except Exception:  # a message we mishandle must not stop the vehicle
            self.errors += 1
            log.exception("vehicle %d: handling %s failed", unit.vehicle.system_id, msg.get_type())
            return
        broadcast = []
        for reply, where in out:
            if where == REPLY:
                unit.send(reply, key)
            else:
                broadcast.append(reply)
        unit.broadcast(broadcast, now)
        if unit.vehicle.reboot_requested:  # PREFLIGHT_REBOOT_SHUTDOWN, acknowledged above
            self.restart(unit.vehicle.system_id)

    # ------------------------------------------------------------------ test API
    @property
    def vehicle_ids(self) -> list[int]:
        """System ids of the simulated vehicles, in configuration order."""
        return [spec.system_id for spec in self.config.vehicles]

    def _unit(self, system_id: int, owner: str) -> _Unit:
        unit = self._units.get(system_id)
        if unit is None:
            raise ParameterError("system_id", owner, f"one of {self.vehicle_ids}", system_id)
        return unit

    def vehicle(self, system_id: int) -> Vehicle:
        """The sans-I/O vehicle object (parameters, streams) of ``system_id``."""
        return self._unit(system_id, "FleetSimulator.vehicle").vehicle

    def truth(self, system_id: int) -> VehicleTruth:
        """True mission-frame state of ``system_id``."""
        return self._unit(system_id, "FleetSimulator.truth").vehicle.truth()

    def kill(self, system_id: int) -> None:
        """Silence ``system_id`` immediately: no telemetry, no replies (a crash or link loss)."""
        self._unit(system_id, "FleetSimulator.kill").dead = True

    def restart(self, system_id: int) -> None:
        """Reboot ``system_id`` now: a new boot on the ground at its spawn point, disarmed, no peers.

        Like an autopilot restart: ``time_boot_ms`` starts from 0, sequence numbers restart,
        every stream, parameter and speed limit is back to its default, the battery keeps the
        charge it had, and it sends from the same socket (PX4 SITL binds fixed ports). A
        killed vehicle comes back too.
        """
        unit = self._unit(system_id, "FleetSimulator.restart")
        old = unit.vehicle
        unit.vehicle = type(old)(
            old.system_id,
            old.start,
            old.build.home,
            self.config.limits,  # a speed set by DO_CHANGE_SPEED does not survive a reboot
            self.clock.now(),
            field=old.field,
            noise_std=old.noise_std,
            sensor_rate_hz=1.0 / old.sensor_interval,
            rng=old.rng,
            unix_offset=old.unix_offset,
            battery=old.battery.model,  # the same pack, with the charge it had left
            charge=old.battery.state.remaining,
            links=len(unit.links),
            offboard_floor=old.offboard_floor,
        )
        unit.peers.clear()
        unit.parsers.clear()
        unit.encoders.clear()
        unit.dead = False

    def silence(self, system_id: int, silent: bool) -> None:
        """Stop (``silent=True``) or resume all traffic of ``system_id``; it keeps flying meanwhile.

        While silent the vehicle neither sends nor hears anything, as on a broken radio
        link, so its own failsafes (offboard loss, data-link loss) run as they would.
        """
        self._unit(system_id, "FleetSimulator.silence").silent = bool(silent)

    @property
    def faulty_links(self) -> list[FaultyLink]:
        """The fault wrappers of every vehicle link, with their counters (none without faults)."""
        links = (link for unit in self._units.values() for link in unit.links)
        return [link for link in links if isinstance(link, FaultyLink)]

    def local_address(self, system_id: int) -> Address:
        """The address the vehicle's main socket is bound to."""
        return self._unit(system_id, "FleetSimulator.local_address").links[0].local_address

    @property
    def fence_breaches(self) -> int:
        """Geofence breaches of all vehicles since they booted (:mod:`ecfleet.fleet.sim.fence_breach`)."""
        return sum(unit.vehicle.geofence.breaches for unit in self._units.values())

    def fence_breaches_of(self, system_id: int) -> int:
        """Geofence breaches of one vehicle since it booted."""
        return self._unit(system_id, "FleetSimulator.fence_breaches_of").vehicle.geofence.breaches

    @property
    def physics_skipped(self) -> float:
        """Sim seconds of physics the vehicles skipped, summed (see :data:`MAX_TICK_SPAN`)."""
        return sum(unit.vehicle.skipped for unit in self._units.values())

    @property
    def signing_stats(self) -> SigningStats | None:
        """Frames signed, accepted and dropped per reason by all vehicles; None when not keyed."""
        return self._signing_stats

    def gcs_address(self, system_id: int) -> Address | None:
        """The address the vehicle's GCS-link socket is bound to (None without a GCS port)."""
        links = self._unit(system_id, "FleetSimulator.gcs_address").links
        return links[1].local_address if len(links) > 1 else None

    def home(self, system_id: int) -> Geodetic:
        """Geodetic home (= local NED origin) of ``system_id``."""
        return self._unit(system_id, "FleetSimulator.home").vehicle.build.home
