"""Vehicles back from a restart or a lost link: re-adopted into the mission, or dropped."""

from __future__ import annotations

from ecfleet.fleet.gcs.autopilot import is_homing, is_position_control
from ecfleet.fleet.gcs.link import Fleet
from ecfleet.missions.run.flight import EventSink, FlightOps

__all__ = ["MAX_READOPTIONS", "MAX_RELAUNCHES", "Restarts", "Returns"]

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

    async def relaunch(
        self, vehicles: list[int], restarted: bool = True
    ) -> tuple[list[int], dict[int, str]]:
        """Launch ``vehicles`` again: restarted ones, or (``restarted=False``) ones that landed.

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
                dropped[v] = f"back on the ground again after {MAX_RELAUNCHES} relaunches"
            else:
                self.relaunches[v] += 1
                ready.append(v)
                why = (
                    "back from a restart (new boot, disarmed on the ground)"
                    if restarted
                    else "back on the ground, disarmed, after it was lost"
                )
                self.event("warning", "vehicle_restarted", f"{why}; launching it again", v)
        if ready:  # a new boot streams the autopilot's defaults again
            await self.ops.configure(ready)
        failed = await self.ops.launch(ready) if ready else []
        for v in failed:
            dropped[v] = "could not be launched again"
        rejoined = [v for v in ready if v not in failed]
        for v in rejoined:
            self.event("info", "vehicle_rejoined", "airborne in offboard again", v)
        return rejoined, dropped


# Times one vehicle lost and heard again is taken back into the partition; then it goes home.
MAX_READOPTIONS = 3
# Modes of a vehicle coming back by itself (its own failsafe, or an operator): left to it.
HOMING_MODES = ("RTL", "LAND")


class Returns:
    """Vehicles dropped because nothing was heard from them, taken back when they are heard again.

    A vehicle lost for longer than the loss timeout (a link outage, a paused or restarted
    simulator) is dropped from the partition and remembered here. Once it is heard again and
    its state is read afresh (a heartbeat, a position and a landed state, all newer than the
    link's return), it is re-adopted by what that state says:

    - a new boot: left to :class:`Restarts` (launched again or dropped);
    - in the air, armed, in OFFBOARD: back into the partition at once;
    - in the air, armed, in another mode but RTL or LAND (HOLD after the offboard-loss
      failsafe): put back into OFFBOARD, then into the partition;
    - in the air in RTL or LAND: left to come home by itself (the mission waits for it);
    - on the ground, disarmed (it landed by itself): launched again.

    Each vehicle is re-adopted at most :data:`MAX_READOPTIONS` times; after that, and when
    re-engaging or launching fails, it is sent home.

    Parameters
    ----------
    fleet : Fleet
    ops : FlightOps
    restarts : Restarts
        Relaunches vehicles from the ground (and knows which ones rebooted).
    event : callable
        ``event(level, kind, message, vehicle=None)`` sink for the mission log.
    """

    def __init__(self, fleet: Fleet, ops: FlightOps, restarts: Restarts, event: EventSink) -> None:
        self.fleet, self.ops, self.restarts, self.event = fleet, ops, restarts, event
        self.lost: set[int] = set()
        self.readoptions = dict.fromkeys(fleet.vehicle_ids, 0)

    def note(self, vehicles: list[int]) -> None:
        """Remember ``vehicles`` as dropped for silence."""
        self.lost.update(vehicles)

    def back(self) -> list[int]:
        """The lost vehicles heard again with a fresh state (forgotten here from now on)."""
        out = []
        for v in sorted(self.lost):
            state = self.fleet.state(v)
            since = state.recovered_at
            if since is not None and state.fresh_since(since):
                out.append(v)
        self.lost.difference_update(out)
        return out

    async def readopt(self, vehicles: list[int]) -> tuple[list[int], dict[int, str]]:
        """Re-adopt ``vehicles`` (see the class docstring).

        Returns
        -------
        rejoined : list of int
            Vehicles airborne in OFFBOARD again, ready for the partition.
        out : dict
            The others that stay out, each with the reason (one line); those a mission should
            send home are the ones :meth:`sent_home` was not told about.
        """
        rejoined: list[int] = []
        out: dict[int, str] = {}
        reengage: list[int] = []
        relaunch: list[int] = []
        for v in vehicles:
            state, t = self.fleet.state(v), self.fleet.telemetry(v)
            if state.boots > self.restarts.seen[v] or t is None:
                continue  # a new boot: Restarts launches it again (or drops it)
            where = "on the ground" if t.landed_state == "ON_GROUND" else "in the air"
            self.event(
                "warning",
                "vehicle_back",
                f"heard again after it was lost: {where}, {'armed' if t.armed else 'disarmed'}, "
                f"mode {t.mode}",
                v,
            )
            if self.readoptions[v] >= MAX_READOPTIONS:
                out[v] = f"back after it was lost for the {MAX_READOPTIONS + 1}th time"
            elif t.armed and t.landed_state != "ON_GROUND":
                if is_homing(t.mode):
                    out[v] = f"back after it was lost, coming home by itself ({t.mode})"
                elif is_position_control(t.mode):
                    rejoined.append(v)
                else:
                    reengage.append(v)
            elif not t.armed and t.landed:
                relaunch.append(v)
            else:
                out[v] = f"back after it was lost, {where} and armed={t.armed}: left alone"
        failed = await self.ops.reengage(reengage)
        rejoined += [v for v in reengage if v not in failed]
        out |= dict.fromkeys(failed, "back after it was lost, could not re-enter OFFBOARD")
        if relaunch:
            again, refused = await self.restarts.relaunch(relaunch, restarted=False)
            rejoined += again
            out |= refused
        for v in rejoined:
            self.readoptions[v] += 1
        return sorted(rejoined), out
