"""A fleet observer that keeps everything the fleet link reports."""

from __future__ import annotations

from ecfleet.fleet.gcs.link import NullObserver
from ecfleet.records import CommandRecord, FleetEvent, Reading, Setpoint, Telemetry


class Recorder(NullObserver):
    """Records every callback of the fleet link's observer interface, in arrival order.

    Attributes
    ----------
    telemetry : list of Telemetry
    setpoints : list of (float, Setpoint, bool)
        Send time, setpoint and whether it was late, as ``on_setpoint`` got them.
    commands : list of CommandRecord
    events : list of FleetEvent
    readings : list of Reading
    """

    def __init__(self) -> None:
        self.telemetry: list[Telemetry] = []
        self.setpoints: list[tuple[float, Setpoint, bool]] = []
        self.commands: list[CommandRecord] = []
        self.events: list[FleetEvent] = []
        self.readings: list[Reading] = []

    def on_telemetry(self, t: Telemetry) -> None:
        self.telemetry.append(t)

    def on_setpoint(self, time: float, setpoint: Setpoint, late: bool) -> None:
        self.setpoints.append((time, setpoint, late))

    def on_command(self, record: CommandRecord) -> None:
        self.commands.append(record)

    def on_event(self, event: FleetEvent) -> None:
        self.events.append(event)

    def on_reading(self, reading: Reading) -> None:
        self.readings.append(reading)

    def kinds(self, kind: str) -> list[FleetEvent]:
        """The recorded events of ``kind`` (``"vehicle_lost"``, ``"mode"``, ...), in order."""
        return [e for e in self.events if e.kind == kind]

    @property
    def setpoint_times(self) -> list[float]:
        """Send times of the recorded setpoints, in order."""
        return [t for t, _, _ in self.setpoints]
