"""The fleet link's health: counters, stalls of its own loop, and warnings about dropped packets."""

from __future__ import annotations

import math
from collections.abc import Callable

from ecfleet.fleet.gcs.config import FleetStats
from ecfleet.fleet.gcs.drops import DropReport, implausible_text, signing_text
from ecfleet.fleet.gcs.endpoints import FleetEndpoints
from ecfleet.fleet.gcs.peers import DROP_REASONS
from ecfleet.fleet.gcs.vehicles import Vehicles
from ecfleet.records import FleetEvent

__all__ = ["STALL_EVENT_INTERVAL", "STALL_GAP", "LinkHealth"]

# A streaming tick later than this (clock s) after the previous one is a stall: half of PX4's
# 1 s offboard-loss timeout. Stall events are rate-limited.
STALL_GAP = 0.5
STALL_EVENT_INTERVAL = 5.0


class LinkHealth:
    """Keeps :class:`FleetStats` up to date and warns of stalls and of packets dropped.

    Parameters
    ----------
    stats : FleetStats
        The counters (the guarded observer counts its failures in them too).
    on_event : callable
        Receives the warnings (``link_stall``, ``implausible_packets``, ``signing_drops``).
    endpoints : FleetEndpoints
        Whose traffic, drops and signing the counters sum up.
    vehicles : Vehicles
        Whose messages and implausible packets the counters sum up.
    reading_range : tuple of float
        The sensors' range, for the ``implausible_packets`` text.

    Attributes
    ----------
    listening_since : float
        Clock time the last stall ended (-inf: none yet). The datagrams that arrived during a
        stall are still queued unread after it, so heartbeat silence counts from here (ours is
        not the vehicle's).
    """

    def __init__(
        self,
        stats: FleetStats,
        on_event: Callable[[FleetEvent], None],
        endpoints: FleetEndpoints,
        vehicles: Vehicles,
        reading_range: tuple[float, float],
    ) -> None:
        self.stats = stats
        self._on_event = on_event
        self._endpoints = endpoints
        self._vehicles = vehicles
        self.listening_since = -math.inf
        self._last_stall_event = -math.inf
        self._signing_report = DropReport("signing_drops", signing_text)
        self._implausible_report = DropReport(
            "implausible_packets", implausible_text(reading_range)
        )

    def check_tick(self, gap: float, now: float, effect: Callable[[float], str]) -> bool:
        """Count a tick that came ``gap`` s after the previous one; True if the loop was stalled.

        ``effect(gap)`` says what the stall did to the setpoint stream, for the warning.
        """
        self.stats.max_loop_gap = max(self.stats.max_loop_gap, gap)
        if gap <= STALL_GAP:
            return False
        self.stats.loop_stalls += 1
        if now - self._last_stall_event >= STALL_EVENT_INTERVAL:
            self._last_stall_event = now
            text = f"fleet link loop stalled for {gap:.2f} s (the event loop was blocked; {effect(gap)})"
            self._on_event(FleetEvent(now, "warning", "link_stall", text))
        self.listening_since = now
        return True

    def update(self, now: float, elapsed: float, sent_elsewhere: int) -> None:
        """Sum the counters up at clock time ``now``, ``elapsed`` s after the link started.

        ``sent_elsewhere`` counts the messages sent other than through the endpoints (a
        setpoint stream's child process). Warns of drops (at most once per kind and
        :data:`~ecfleet.fleet.gcs.drops.REPORT_INTERVAL`).
        """
        endpoints = self._endpoints.endpoints
        s = self.stats
        s.elapsed = elapsed
        s.messages_in = sum(e.messages_in for e in endpoints)
        s.messages_out = sent_elsewhere + sum(e.messages_out for e in endpoints)
        s.bad_frames = sum(e.bad_frames for e in endpoints)
        s.ignored = sum(e.ignored for e in endpoints)
        s.dropped = {
            reason: sum(e.peers.drops[reason] for e in endpoints) for reason in DROP_REASONS
        }
        s.messages_in_by_vehicle = self._vehicles.messages_in()
        implausible = self._vehicles.implausible()
        s.dropped |= implausible
        reports = [self._implausible_report.check(implausible, now)]
        signing = self._endpoints.signing
        if signing is not None:
            s.dropped |= signing.stats.drops
            reports.append(self._signing_report.check(signing.stats.drops, now))
        for event in reports:
            if event is not None:
                self._on_event(event)

    def signing_hint(self) -> str:
        """Why a link may hear nothing or be ignored: signing problems seen so far ("" if none).

        On a signed link: packets that failed the signature checks. On an unsigned one: signed
        packets from the vehicles, which then ignore our unsigned commands.
        """
        signing = self._endpoints.signing
        if signing is None:
            signed = self._endpoints.signed_unverified
            if not signed:
                return ""
            return (
                f"; {signed} packets from the vehicles were signed (MAVLink 2 signing) and this "
                "link is not: signed vehicles ignore unsigned commands; give the mission their "
                "key ([link] signing_key or --signing-key)"
            )
        drops = signing.stats.drops
        if not (drops["bad_signature"] or drops["unsigned"]):
            return ""
        return (
            f"; {drops['bad_signature']} packets failed the signature check and "
            f"{drops['unsigned']} were unsigned: check that the vehicles use the same "
            "signing key"
        )
