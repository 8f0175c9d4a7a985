"""Per-vehicle state as the fleet link reads it: heartbeats, positions, readings, mission-frame snapshots."""

from __future__ import annotations

from ecfleet.errors import ParameterError
from ecfleet.fleet.gcs.config import FleetObserver
from ecfleet.fleet.gcs.drops import implausible_counts
from ecfleet.fleet.gcs.endpoints import FleetEndpoints
from ecfleet.fleet.gcs.readings import ReadingTagger
from ecfleet.fleet.gcs.router import Handler
from ecfleet.fleet.gcs.state import STATE_MESSAGES, VehicleState
from ecfleet.fleet.gcs.telemetry import TelemetryBuilder
from ecfleet.fleet.gcs.waiters import Waiters
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.codec import Message
from ecfleet.fleet.mavlink.frames import MissionFrame
from ecfleet.records import Reading, Telemetry

__all__ = ["Vehicles"]


class Vehicles:
    """Every vehicle's :class:`VehicleState` and reading tagger, fed by the messages routed to them.

    Telemetry snapshots are built in batches (:class:`TelemetryBuilder`) at each streaming
    tick (:meth:`housekeeping`) or when one is asked for; readings are tagged with the
    vehicle's position and queued for :meth:`drain_readings`.

    Parameters
    ----------
    ids : list of int
        The vehicles' system ids.
    frame : MissionFrame
        The mission frame of the snapshots.
    clock : ScaledClock
        The controller clock.
    reading_range : tuple of float
        ``(low, high)``: readings outside are implausible (sensor units).
    loss_timeout : float
        Clock seconds without a heartbeat after which a vehicle is lost.
    observer : FleetObserver
        Receives telemetry, readings and vehicle events (guarded, see :class:`GuardedObserver`).
    waiters : Waiters
        Told of every state change.
    """

    def __init__(
        self,
        ids: list[int],
        frame: MissionFrame,
        clock: ScaledClock,
        reading_range: tuple[float, float],
        loss_timeout: float,
        observer: FleetObserver,
        waiters: Waiters,
    ) -> None:
        self.ids = ids
        self.clock = clock
        self.loss_timeout = loss_timeout
        self.states = {v: VehicleState(v, frame) for v in ids}
        self.taggers = {
            v: ReadingTagger(s, value_range=reading_range) for v, s in self.states.items()
        }
        self._observer = observer
        self._waiters = waiters
        self._telemetry = TelemetryBuilder(frame)
        self._readings: list[Reading] = []

    def listen(self, endpoints: FleetEndpoints) -> None:
        """Subscribe the states and taggers to their vehicles' messages."""
        for v, state in self.states.items():
            for msg_type in STATE_MESSAGES:
                endpoints.subscribe(v, msg_type, self._state_handler(state))
            endpoints.subscribe(v, "NAMED_VALUE_FLOAT", self._reading_handler(self.taggers[v]))

    def _state_handler(self, state: VehicleState) -> Handler:
        tagger = self.taggers[state.system_id]

        def handle(msg: Message, now: float) -> None:
            for event in state.feed(msg, now):
                self._observer.on_event(event)
            if msg.get_type() == "LOCAL_POSITION_NED":
                self._telemetry.mark(state.system_id)
                self._deliver(tagger.release(now))
            self._waiters.changed()

        return handle

    def _reading_handler(self, tagger: ReadingTagger) -> Handler:
        def handle(msg: Message, now: float) -> None:
            self._deliver(tagger.add(msg, now))

        return handle

    def _deliver(self, readings: list[Reading]) -> None:
        for r in readings:
            self._readings.append(r)
            self._observer.on_reading(r)

    def state(self, vehicle: int) -> VehicleState:
        """``vehicle``'s state.

        Raises
        ------
        ParameterError
            If ``vehicle`` is not one of the fleet's.
        """
        try:
            return self.states[vehicle]
        except KeyError:
            raise ParameterError("vehicle", "Fleet", f"one of {self.ids}", vehicle) from None

    def telemetry(self, vehicle: int) -> Telemetry | None:
        """Latest snapshot of ``vehicle``, built together with every other vehicle's new one."""
        state = self.state(vehicle)
        now = self.clock.now()
        if self._telemetry.marked(vehicle):
            self._flush_telemetry(now)
        return self._telemetry.snapshot(state, now)

    def _flush_telemetry(self, now: float) -> None:
        """Build (in one vectorised call) and emit the snapshots of every vehicle with a new position."""
        for snapshot in self._telemetry.flush(self.states, now):
            self._observer.on_telemetry(snapshot)

    @property
    def lost(self) -> set[int]:
        """System ids of the vehicles currently lost."""
        return {v for v, s in self.states.items() if s.lost}

    def drain_readings(self) -> list[Reading]:
        """All tagged readings since the previous call, in arrival order."""
        out, self._readings = self._readings, []
        return out

    def housekeeping(self, now: float, listening_since: float) -> None:
        """A streaming tick's checks: lost links, readings due, telemetry snapshots.

        Heartbeat silence counts from ``listening_since`` at the earliest (clock s: the end of
        the last stall of the link's own loop).
        """
        for v, state in self.states.items():
            event = state.check_link(now, self.loss_timeout, listening_since)
            if event is not None:
                self._observer.on_event(event)
                self._waiters.wake()
            self._deliver(self.taggers[v].release(now))
        self._flush_telemetry(now)

    def messages_in(self) -> dict[int, int]:
        """Messages read so far per vehicle."""
        return {v: s.messages_in for v, s in self.states.items()}

    def implausible(self) -> dict[str, int]:
        """Packets dropped as implausible so far, per reason."""
        return implausible_counts(self.states, self.taggers)
