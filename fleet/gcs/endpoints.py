"""The fleet link's endpoints: one bound link per distinct vehicle address, and the router behind them."""

from __future__ import annotations

import time
from collections.abc import Callable

from ecfleet.fleet.gcs.config import FleetConfig
from ecfleet.fleet.gcs.router import Endpoint, Handler, Router
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.codec import Message, mavlink
from ecfleet.fleet.mavlink.errors import HostUnavailable
from ecfleet.fleet.mavlink.signing import MessageSigning
from ecfleet.fleet.mavlink.transport import Address, DatagramLink, LinkFactory
from ecfleet.records import FleetEvent

__all__ = ["FleetEndpoints"]


class FleetEndpoints:
    """Binds the fleet's links and sends each vehicle's messages on the endpoint it flies on.

    Vehicles that share a host and port share one endpoint; endpoint ``i`` signs with signing
    link id ``i`` (modulo 256) when the configuration has a key.

    Parameters
    ----------
    config : FleetConfig
        Vehicle addresses, our ids, the signing key.
    clock : ScaledClock
        Timestamps of what the endpoints read.
    bind : LinkFactory
        Opens one link per address.
    on_event : callable
        Receives the trust boundary's events (foreign sources, duplicate system ids).
    """

    def __init__(
        self,
        config: FleetConfig,
        clock: ScaledClock,
        bind: LinkFactory,
        on_event: Callable[[FleetEvent], None],
    ) -> None:
        self.config = config
        self.clock = clock
        self._bind = bind
        self._on_event = on_event
        self.router = Router()
        self.endpoints: list[Endpoint] = []
        self._endpoint_of: dict[int, Endpoint] = {}
        self._index_of: dict[int, int] = {}
        # Signing timestamps are UTC wall-clock time, whatever the clock's speed-up.
        self.signing = MessageSigning(config.signing_key, time.time) if config.signing_key else None

    async def open(self, on_turn: Callable[[], None]) -> None:
        """Bind one link per distinct address; on failure close those bound and raise.

        ``on_turn`` is called after each datagram read (see :class:`Endpoint`).

        Raises
        ------
        HostUnavailable
            If a vehicle's host cannot be bound, naming the ``vehicles.host`` setting.
        """
        addresses: dict[tuple[str, int], list[int]] = {}
        for v in self.config.vehicles:
            addresses.setdefault((v.host, v.port), []).append(v.system_id)
        try:
            for index, ((host, port), ids) in enumerate(addresses.items()):
                try:
                    link = await self._bind(host, port)
                except HostUnavailable as exc:
                    raise HostUnavailable(exc.host, exc.problem, "vehicles.host") from None
                endpoint = Endpoint(
                    link,
                    self.router,
                    self.clock,
                    self.config.system_id,
                    self.config.component_id,
                    ids,
                    on_event=self._on_event,
                    signing=self.signing.link(index % 256) if self.signing else None,
                    on_turn=on_turn,
                )
                self.endpoints.append(endpoint)
                self._endpoint_of.update(dict.fromkeys(ids, endpoint))
                self._index_of.update(dict.fromkeys(ids, index))
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Close every link (their readers then return)."""
        for endpoint in self.endpoints:
            endpoint.link.close()

    @property
    def links(self) -> list[DatagramLink]:
        """The bound links, in endpoint order."""
        return [e.link for e in self.endpoints]

    def subscribe(self, vehicle: int, msg_type: str | None, handler: Handler) -> None:
        """Route each ``msg_type`` message (None: all) from ``vehicle`` to ``handler(msg, now)``."""
        self.router.subscribe(vehicle, msg_type, handler)

    def send(self, vehicle: int, msg: Message) -> bool:
        """Send ``msg`` to ``vehicle``; False if it was not discovered yet."""
        return self._endpoint_of[vehicle].send(vehicle, msg)

    def heartbeat(self) -> int:
        """Send our GCS heartbeat to every discovered vehicle address; return how many."""
        msg = mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
        )
        return sum(endpoint.broadcast(msg) for endpoint in self.endpoints)

    def knows(self, vehicle: int) -> bool:
        """True once ``vehicle`` was discovered (so we can send to it)."""
        return self._endpoint_of[vehicle].knows(vehicle)

    def route(self, vehicle: int) -> tuple[int, Address] | None:
        """The index of ``vehicle``'s endpoint and the address it was discovered at (None: not yet)."""
        address = self._endpoint_of[vehicle].peers.address_of.get(vehicle)
        return None if address is None else (self._index_of[vehicle], address)

    def duplicate(self, vehicle: int) -> tuple[Address, Address] | None:
        """``vehicle``'s address and a second one that heartbeats with its system id, if any."""
        peers = self._endpoint_of[vehicle].peers
        other = peers.duplicates.get(vehicle)
        return None if other is None else (peers.address_of[vehicle], other)

    def settle(self, vehicle: int) -> None:
        """End discovery for ``vehicle``: a second address is a duplicate from now on."""
        self._endpoint_of[vehicle].peers.settle([vehicle])

    @property
    def signed_unverified(self) -> int:
        """Signed packets the (unsigned) endpoints could not verify."""
        return sum(e.stats.signed_unverified for e in self.endpoints)
