"""The fleet's observer behind a guard: observer code that fails is logged and counted, never breaks the link."""

from __future__ import annotations

import logging
from collections.abc import Callable

from ecfleet.fleet.gcs.config import FleetObserver, FleetStats
from ecfleet.records import CommandRecord, FleetEvent, Reading, Setpoint, Telemetry

__all__ = ["GuardedObserver"]

# Observer failures are the fleet link's to report: users filter them under the link's logger.
log = logging.getLogger("ecfleet.fleet.gcs.link")


class GuardedObserver:
    """Forwards everything to ``observer``; an exception it raises is logged with its traceback.

    Every part of the fleet link reports through one of these, so a failing observer costs
    the link one count in :attr:`FleetStats.observer_errors` and nothing else.

    Parameters
    ----------
    observer : FleetObserver
        The mission's observer.
    stats : FleetStats
        Where the failures are counted.
    """

    def __init__(self, observer: FleetObserver, stats: FleetStats) -> None:
        self._observer = observer
        self._stats = stats

    def on_telemetry(self, t: Telemetry) -> None:
        self._call(self._observer.on_telemetry, t)

    def on_setpoint(self, time: float, setpoint: Setpoint, late: bool) -> None:
        self._call(self._observer.on_setpoint, time, setpoint, late)

    def on_command(self, record: CommandRecord) -> None:
        self._call(self._observer.on_command, record)

    def on_event(self, event: FleetEvent) -> None:
        self._call(self._observer.on_event, event)

    def on_reading(self, reading: Reading) -> None:
        self._call(self._observer.on_reading, reading)

    def _call(self, method: Callable[..., None], *args: object) -> None:
        try:
            method(*args)
        except (
            Exception
        ):  # observer code must not break the link: log it with its traceback, count it
            self._stats.observer_errors += 1
            log.exception("fleet observer %s failed", getattr(method, "__name__", method))
