"""What the fleet link needs from whatever sends its offboard setpoint streams."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from ecfleet.fleet.gcs.config import FleetStats
from ecfleet.fleet.mavlink.frames import LocalTransform
from ecfleet.fleet.mavlink.transport import DatagramLink
from ecfleet.records import Setpoint, Track

__all__ = ["OFFBOARD_LOSS", "SetpointDriver", "count_send"]

# What a stall of the mission's process does to setpoints sent from it.
OFFBOARD_LOSS = "vehicles fall back from OFFBOARD after 1 s without setpoints"


class SetpointDriver(Protocol):
    """Streams one target (a fixed setpoint or a timed track) per vehicle at the setpoint rate.

    :class:`~ecfleet.fleet.gcs.local_setpoints.LocalSetpoints` sends from the mission's
    process at each streaming tick;
    :class:`~ecfleet.fleet.gcs.child_setpoints.ChildSetpoints` from a child process whenever
    it runs. Either counts each setpoint sent in :class:`FleetStats` and hands it to the
    observer's ``on_setpoint``.
    """

    @property
    def period(self) -> float:
        """Clock seconds between two setpoints to one vehicle."""
        ...

    @property
    def sent_elsewhere(self) -> int:
        """Setpoints sent so far other than through the fleet's endpoints (their codecs do not count them)."""
        ...

    def start(self, boot: float, links: Sequence[DatagramLink]) -> None:
        """Begin, once the fleet's ``links`` are bound; ``time_boot_ms`` counts from clock time ``boot``."""
        ...

    def set_target(self, setpoint: Setpoint, transform: LocalTransform, now: float) -> None:
        """Stream ``setpoint`` (mission frame, ``transform`` to its vehicle's local NED) from ``now``."""
        ...

    def set_track(self, track: Track, transform: LocalTransform, now: float) -> Track:
        """Stream ``track`` from ``now``; returns it with the id its samples' records carry."""
        ...

    def stop(self, vehicle: int) -> None:
        """Stop streaming to ``vehicle``."""
        ...

    def started(self, vehicle: int) -> float | None:
        """Clock time the current stream to ``vehicle`` started, or None."""
        ...

    def tick(self, now: float) -> None:
        """A streaming tick at clock time ``now``: send the setpoints due, if sent from here."""
        ...

    def keep_alive(self) -> None:
        """End of a streaming tick: a stream sent elsewhere hears that this process still runs."""
        ...

    async def ready(self) -> None:
        """Wait until the stream is sent (immediately from this process)."""
        ...

    def stall_effect(self, gap: float) -> str:
        """What a ``gap`` clock-second stall of this process did to the stream (for the warning)."""
        ...

    async def close(self) -> None:
        """Stop streaming for good (the fleet link is closing)."""
        ...


def count_send(stats: FleetStats, gap: float, late: bool) -> None:
    """Count one setpoint sent ``gap`` clock s after the previous one to its vehicle (NaN: the first)."""
    stats.setpoints_sent += 1
    if late:
        stats.late_setpoints += 1
    if gap == gap:  # not NaN: the stream's first send has no gap
        stats.max_send_gap = max(stats.max_send_gap, gap)
