"""Adapter that writes everything the fleet link reports into the mission log."""

from __future__ import annotations

from typing import TYPE_CHECKING

from ecfleet.coverage.separation import SeparationMonitor
from ecfleet.records import CommandRecord, FleetEvent, Reading, Setpoint, Telemetry

if TYPE_CHECKING:
    from ecfleet.logs.writer import MissionLog
    from ecfleet.missions.run.progress import Progress


# A stream re-sending the same target is logged at least this often (clock seconds).
SETPOINT_KEEPALIVE = 1.0


class LoggingObserver:
    """A fleet observer that forwards the fleet's records to a :class:`MissionLog`.

    Every record goes in except repeated setpoints: the link re-sends each vehicle's target
    20 times a second (4,000 a second at 200 vehicles), so ``/setpoints`` holds each new
    target when first sent, every late send, and the current target once per
    :data:`SETPOINT_KEEPALIVE` (the stream's timing is in the summary and ``link_stall``
    events). Warnings and errors are also printed as permanent progress lines.

    Every telemetry snapshot also feeds a :class:`SeparationMonitor` (``separation``, the
    mission's radius): two vehicles at one altitude closer than it are a ``separation``
    warning naming both, and the closest approach is in the summary.
    """

    def __init__(
        self, log: MissionLog, progress: Progress | None = None, separation: float = 0.0
    ) -> None:
        self.log = log
        self.progress = progress
        self._logged: dict[int, tuple[float, Setpoint]] = {}  # vehicle -> (time, setpoint)
        self.separation = SeparationMonitor(separation)

    def on_telemetry(self, t: Telemetry) -> None:
        self.log.telemetry(t)
        for approach in self.separation.update(t.vehicle, t.time, t.north, t.east, -t.down):
            a, b = approach.vehicles
            self.on_event(
                FleetEvent(
                    approach.time,
                    "warning",
                    "separation",
                    f"vehicles {a} and {b} {approach.distance:.2f} m apart, closer than "
                    f"mission.separation = {self.separation.radius:g} m",
                )
            )

    def on_setpoint(self, time: float, setpoint: Setpoint, late: bool) -> None:
        last = self._logged.get(setpoint.vehicle)
        # A track's samples differ every tick: a new track, not a new sample, is a new target.
        new = last is None or (
            last[1].track != setpoint.track if setpoint.track else last[1] != setpoint
        )
        if new or late or (last is not None and time - last[0] >= SETPOINT_KEEPALIVE):
            self._logged[setpoint.vehicle] = (time, setpoint)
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
