"""Adapter that writes everything the fleet link reports into the mission log."""

from __future__ import annotations

from typing import TYPE_CHECKING

from ecfleet.fleet.gcs.records import CommandRecord, FleetEvent, Reading, Setpoint, Telemetry

if TYPE_CHECKING:
    from ecfleet.logs.writer import MissionLog
    from ecfleet.missions.run.progress import Progress


class LoggingObserver:
    """A fleet observer that forwards every record to a :class:`MissionLog`.

    Warnings and errors are also printed as permanent progress lines.
    """

    def __init__(self, log: MissionLog, progress: Progress | None = None) -> None:
        self.log = log
        self.progress = progress

    def on_telemetry(self, t: Telemetry) -> None:
        self.log.telemetry(t)

    def on_setpoint(self, time: float, setpoint: Setpoint, late: bool) -> None:
        self.log.setpoint(time, setpoint, late)

    def on_command(self, record: CommandRecord) -> None:
        self.log.command(record)

    def on_event(self, event: FleetEvent) -> None:
        self.log.event(event)
        if self.progress is not None and event.level in ("warning", "error"):
            who = f"vehicle {event.vehicle}: " if event.vehicle is not None else ""
            self.progress.message(f"{event.level}: {who}{event.message}")

    def on_reading(self, reading: Reading) -> None:
        self.log.reading(reading)
