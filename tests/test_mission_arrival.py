"""Arrival on a stop-and-go leg: a vehicle has arrived when it is at rest within the tolerance.

A vehicle that leads its reference in the braking (or overshoots a position setpoint) passes
through its target at speed. With 10 Hz telemetry a pass at 3 m/s puts a sample inside a 5 cm
tolerance about one time in three; counted as an arrival, the reading taken next is a metre
beyond the target.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ecfleet.fleet.mavlink import virtual_time
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.missions.run.flight import FlightOps
from ecfleet.records import Telemetry

TARGET = 25.0  # m north of the origin
TOLERANCE = 0.05  # m
ALTITUDE = 10.0  # m
TELEMETRY_PERIOD = 0.1  # s: LOCAL_POSITION_NED at 10 Hz

Script = Callable[[float], tuple[float, float]]  # time -> north position, north velocity


def passing_through(t: float) -> tuple[float, float]:
    """North position and velocity of a vehicle that overshoots its target, then settles on it.

    It crosses the target at 3 m/s (a telemetry sample at t = 0.5 s lands 1 cm short of it),
    brakes at 4 m/s^2 to rest 1.1 m beyond, and comes back on a position loop (1.5 1/s).
    """
    if t <= 0.5:
        return TARGET - 0.01 - 3.0 * (0.5 - t), 3.0
    if t <= 1.25:
        s = t - 0.5
        return TARGET - 0.01 + 3.0 * s - 2.0 * s * s, 3.0 - 4.0 * s
    over = (1.125 - 0.01) * math.exp(-1.5 * (t - 1.25))
    return TARGET + over, -1.5 * over


def on_target(t: float) -> tuple[float, float]:
    """A vehicle hovering on its target."""
    return TARGET, 0.0


class ScriptedFleet:
    """The part of :class:`~ecfleet.fleet.gcs.link.Fleet` that ``wait_arrival`` reads.

    Each vehicle's telemetry is its script sampled at the latest 10 Hz tick.
    """

    def __init__(self, clock: ScaledClock, scripts: dict[int, Script]) -> None:
        self.clock, self.scripts = clock, scripts

    def is_lost(self, vehicle: int) -> bool:
        return False

    def telemetry(self, vehicle: int) -> Telemetry:
        now = self.clock.now()
        t = math.floor(now / TELEMETRY_PERIOD + 1e-9) * TELEMETRY_PERIOD
        north, v_north = self.scripts[vehicle](t)
        return Telemetry(
            vehicle, now, int(t * 1000), north, 0.0, -ALTITUDE, v_north, 0.0, 0.0,
            0.0, 0.0, ALTITUDE, "OFFBOARD", True, "IN_AIR", True,
        )  # fmt: skip


def test_a_vehicle_passing_through_its_target_has_not_arrived() -> None:
    async def main() -> tuple[dict[int, float], dict[int, Telemetry]]:
        clock = ScaledClock(1.0)
        clock.now()
        fleet = ScriptedFleet(clock, {1: passing_through, 2: on_target})
        events: list[tuple[object, ...]] = []
        ops = FlightOps(
            fleet,  # type: ignore[arg-type]
            clock,
            {1: ALTITUDE, 2: ALTITUDE},
            TOLERANCE,
            lambda *args: events.append(args),
        )
        targets = np.array([[TARGET, 0.0], [TARGET, 0.0]])
        arrived = await ops.wait_arrival([1, 2], targets, timeout=30.0)
        assert not events  # no step timeout
        return arrived, {v: fleet.telemetry(v) for v in (1, 2)}

    arrived, last = virtual_time.run(main())
    assert arrived[2] == 0.0  # at rest on its target: arrived at once
    # Not at the sample 1 cm short of the target at 3 m/s (t = 0.5 s), nor on the way back,
    # but once it has settled: at rest within the tolerance, where its reading is taken.
    assert arrived[1] > 1.25
    assert abs(last[1].north - TARGET) <= TOLERANCE and abs(last[1].v_north) <= TOLERANCE
