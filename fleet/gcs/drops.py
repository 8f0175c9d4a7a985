"""Packets dropped at the link: totals per reason, reported as rate-limited warnings."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

from ecfleet.fleet.gcs.config import IMPLAUSIBLE_DROPS
from ecfleet.fleet.gcs.readings import ReadingTagger
from ecfleet.fleet.gcs.state import VehicleState
from ecfleet.records import FleetEvent

__all__ = [
    "REPORT_INTERVAL",
    "DropReport",
    "implausible_counts",
    "implausible_text",
    "signing_text",
]

# Clock seconds between two warnings of one kind of drops.
REPORT_INTERVAL = 10.0


class DropReport:
    """One warning event of ``kind`` per :data:`REPORT_INTERVAL` while a kind of drops grows.

    Parameters
    ----------
    kind : str
        The event's name (``signing_drops``, ``implausible_packets``).
    explain : callable
        ``explain(new, counts)``: the event's text for ``new`` drops since the last report and
        the totals per reason.
    """

    def __init__(self, kind: str, explain: Callable[[int, Mapping[str, int]], str]) -> None:
        self.kind, self.explain = kind, explain
        self._reported = 0
        self._last = -math.inf

    def check(self, counts: Mapping[str, int], now: float) -> FleetEvent | None:
        """The warning to emit now for ``counts`` (totals per reason), if one is due."""
        total = sum(counts.values())
        if total == self._reported or now - self._last < REPORT_INTERVAL:
            return None
        new, self._reported, self._last = total - self._reported, total, now
        return FleetEvent(now, "warning", self.kind, self.explain(new, counts))


def _so_far(counts: Mapping[str, int], prefix: str = "") -> str:
    return ", ".join(f"{n} {reason.removeprefix(prefix)}" for reason, n in counts.items() if n)


def signing_text(new: int, counts: Mapping[str, int]) -> str:
    """The ``signing_drops`` warning."""
    return (
        f"{new} packets failed the MAVLink signature checks and were dropped (so far: "
        f"{_so_far(counts)}): unsigned or bad_signature come from a sender without our key, "
        "replayed from a duplicating link or a replay"
    )


def implausible_text(value_range: tuple[float, float]) -> Callable[[int, Mapping[str, int]], str]:
    """The ``implausible_packets`` warning of a link whose sensors read ``value_range``."""
    low, high = value_range

    def text(new: int, counts: Mapping[str, int]) -> str:
        return (
            f"{new} implausible packets were dropped (so far: {_so_far(counts, 'implausible_')}): "
            f"readings outside the sensor range [{low:g}, {high:g}] or not finite, positions "
            "beyond physical bounds, origins or fixes off the globe, or times off the vehicle's "
            "clock that later samples never confirmed"
        )

    return text


def implausible_counts(
    states: Mapping[int, VehicleState], taggers: Mapping[int, ReadingTagger]
) -> dict[str, int]:
    """Packets dropped as implausible so far, per key of :data:`IMPLAUSIBLE_DROPS`."""
    position = geodetic = time_ = reading = 0
    for v, state in states.items():
        counts = state.implausible
        position += counts["position"]
        geodetic += counts["geodetic"]
        stats = taggers[v].stats
        time_ += counts["time"] + stats.off_timeline
        reading += stats.implausible
    return dict(zip(IMPLAUSIBLE_DROPS, (position, geodetic, time_, reading), strict=True))
