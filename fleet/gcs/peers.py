"""The trust boundary of one endpoint: which address speaks for which vehicle, and what is dropped."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from ecfleet.fleet.mavlink.codec import Message, mavlink
from ecfleet.fleet.mavlink.transport import Address
from ecfleet.records import FleetEvent

__all__ = ["DROP_REASONS", "Admission", "PeerTable"]

#: Why a decoded message is dropped before routing.
#: ``foreign_source``: a discovered vehicle's system id from another address;
#: ``unknown_system``: a system id this endpoint does not fly;
#: ``undiscovered``: anything but a HEARTBEAT from a vehicle not discovered yet.
DROP_REASONS = ("foreign_source", "unknown_system", "undiscovered")

# Offending addresses remembered for rate-limiting their events (oldest forgotten first), how often
# each may be reported, and how long one is remembered after it last offended (clock seconds).
MAX_OFFENDERS = 256
REPORT_INTERVAL = 10.0
OFFENDER_TTL = 60.0


@dataclass(frozen=True)
class Admission:
    """The verdict on one decoded message: ``reason`` is None when it may be routed."""

    reason: str | None
    events: tuple[FleetEvent, ...] = ()


# The verdict on nearly every message (one object, not one per message).
ADMITTED = Admission(None)


def _is_vehicle_heartbeat(msg: Message) -> bool:
    return (
        msg.get_type() == "HEARTBEAT"
        and msg.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1
        and msg.type != mavlink.MAV_TYPE_GCS
    )


class PeerTable:
    """Sans-I/O record of the vehicles discovered on one endpoint and the packets refused.

    A vehicle is discovered by its first autopilot HEARTBEAT: the address it came
    from is its reply address from then on, never moved. Whatever claims its
    system id from another address is dropped (``foreign_source``) and reported
    as one ``warning`` event per offending address (at most every
    :data:`REPORT_INTERVAL` s; at most :data:`MAX_OFFENDERS` addresses remembered,
    each forgotten :data:`OFFENDER_TTL` s after it last offended). A foreign
    autopilot HEARTBEAT is a second vehicle with the same id: recorded in
    :attr:`duplicates` while discovery runs (the fleet's pre-flight raises), and an
    ``error`` event ``duplicate_system_id`` once :meth:`settle` was called.

    Parameters
    ----------
    vehicles : iterable of int
        System ids flown on this endpoint.
    """

    def __init__(self, vehicles: Iterable[int]) -> None:
        self.vehicles = frozenset(vehicles)
        self.address_of: dict[int, Address] = {}
        self.drops: dict[str, int] = dict.fromkeys(DROP_REASONS, 0)
        self.duplicates: dict[int, Address] = {}
        self._settled: set[int] = set()
        self._offenders: dict[tuple[str, Address], tuple[float, float]] = {}  # -> (reported, seen)

    def admit(self, msg: Message, address: Address, now: float) -> Admission:
        """Decide whether ``msg``, decoded from a datagram sent by ``address``, may be routed."""
        sysid = msg.get_srcSystem()
        if sysid not in self.vehicles:
            self.drops["unknown_system"] += 1
            return Admission("unknown_system")
        known = self.address_of.get(sysid)
        if known is None:
            if not _is_vehicle_heartbeat(msg):
                self.drops["undiscovered"] += 1
                return Admission("undiscovered")
            self.address_of[sysid] = address
            return ADMITTED
        if known == address:
            return ADMITTED
        self.drops["foreign_source"] += 1
        if _is_vehicle_heartbeat(msg):
            return Admission("foreign_source", tuple(self._duplicate(sysid, known, address, now)))
        return Admission("foreign_source", tuple(self._foreign(sysid, known, address, now)))

    def settle(self, vehicles: Iterable[int]) -> None:
        """End discovery for ``vehicles``: a second vehicle with one of their ids is now an event."""
        self._settled.update(vehicles)

    @property
    def offenders(self) -> int:
        """Offending addresses currently remembered (at most :data:`MAX_OFFENDERS`)."""
        return len(self._offenders)

    @property
    def addresses(self) -> list[Address]:
        """Distinct addresses of the discovered vehicles, in discovery order."""
        return list(dict.fromkeys(self.address_of.values()))

    def _duplicate(
        self, sysid: int, known: Address, address: Address, now: float
    ) -> list[FleetEvent]:
        if sysid not in self._settled:
            self.duplicates.setdefault(sysid, address)
            return []
        if not self._due("duplicate_system_id", address, now):
            return []
        text = (
            f"a second vehicle heartbeats as system id {sysid} from {_fmt(address)} (the vehicle "
            f"is at {_fmt(known)}); its packets are dropped"
        )
        return [FleetEvent(now, "error", "duplicate_system_id", text, sysid)]

    def _foreign(
        self, sysid: int, known: Address, address: Address, now: float
    ) -> list[FleetEvent]:
        if not self._due("foreign_source", address, now):
            return []
        text = (
            f"packets claiming system id {sysid} from {_fmt(address)} (the vehicle is at "
            f"{_fmt(known)}) are dropped"
        )
        return [FleetEvent(now, "warning", "foreign_source", text, sysid)]

    def _due(self, kind: str, address: Address, now: float) -> bool:
        """True if an event of ``kind`` about ``address`` may be emitted now (and remember it)."""
        while self._offenders:  # ordered by last offence: the expired ones are in front
            oldest = next(iter(self._offenders))
            if now - self._offenders[oldest][1] <= OFFENDER_TTL:
                break
            del self._offenders[oldest]
        key = (kind, address)
        reported, _ = self._offenders.pop(key, (-float("inf"), now))
        due = now - reported >= REPORT_INTERVAL
        self._offenders[key] = (now if due else reported, now)
        while len(self._offenders) > MAX_OFFENDERS:
            del self._offenders[next(iter(self._offenders))]
        return due


def _fmt(address: Address) -> str:
    return f"{address[0]}:{address[1]}"
