"""Vehicles back from a restart: noticed by their new boot, launched again into the mission or dropped."""

from __future__ import annotations

from ecfleet.fleet.gcs.link import Fleet
from ecfleet.missions.run.flight import EventSink, FlightOps

# Restarts of one vehicle the mission recovers from; after that it is dropped for good.
MAX_RELAUNCHES = 2


class Restarts:
    """Each vehicle's boot count as last handled, and what to do with a vehicle that restarted.

    A restart is a new boot of the autopilot (its ``time_boot_ms`` went back, see
    :attr:`~ecfleet.fleet.gcs.state.VehicleState.boots`): it comes back disarmed on the
    ground, out of offboard, with no memory of the mission. Such a vehicle is armed,
    taken off and put in offboard again (it rejoins the partition) at most
    :data:`MAX_RELAUNCHES` times; otherwise, or if that fails, it is dropped.

    Parameters
    ----------
    fleet : Fleet
    ops : FlightOps
        Launches the vehicles again.
    event : callable
        ``event(level, kind, message, vehicle=None)`` sink for the mission log.
    """

    def __init__(self, fleet: Fleet, ops: FlightOps, event: EventSink) -> None:
        self.fleet, self.ops, self.event = fleet, ops, event
        self.seen = {v: fleet.state(v).boots for v in fleet.vehicle_ids}
        self.relaunches = dict.fromkeys(fleet.vehicle_ids, 0)

    def back(self, vehicles: list[int]) -> list[int]:
        """Those of ``vehicles`` that booted again since last asked and heartbeated since."""
        out = []
        for v in vehicles:
            state = self.fleet.state(v)
            fresh = (  # the heartbeat (armed, mode) is from the new boot
                state.rebooted_at is not None
                and state.last_heartbeat is not None
                and state.last_heartbeat > state.rebooted_at
            )
            if state.boots > self.seen[v] and fresh and not self.fleet.is_lost(v):
                self.seen[v] = state.boots
                out.append(v)
        return out

    async def relaunch(self, vehicles: list[int]) -> tuple[list[int], dict[int, str]]:
        """Launch restarted ``vehicles`` again.

        Returns
        -------
        rejoined : list of int
            Vehicles airborne in offboard again, ready for the partition.
        dropped : dict
            The others, each with the reason (one line).
        """
        dropped: dict[int, str] = {}
        ready = []
        for v in vehicles:
            state = self.fleet.state(v)
            if state.armed or self.fleet.telemetry(v) is None:
                dropped[v] = f"restarted but is armed or without position (mode {state.mode})"
            elif self.relaunches[v] >= MAX_RELAUNCHES:
                dropped[v] = f"restarted again after {MAX_RELAUNCHES} relaunches"
            else:
                self.relaunches[v] += 1
                ready.append(v)
                self.event(
                    "warning",
                    "vehicle_restarted",
                    "back from a restart (new boot, disarmed on the ground); launching it again",
                    v,
                )
        if ready:  # a new boot streams the autopilot's defaults again
            await self.ops.configure(ready)
        failed = await self.ops.launch(ready) if ready else []
        for v in failed:
            dropped[v] = "restarted and could not be launched again"
        rejoined = [v for v in ready if v not in failed]
        for v in rejoined:
            self.event("info", "vehicle_rejoined", "airborne in offboard again after a restart", v)
        return rejoined, dropped
