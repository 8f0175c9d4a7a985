"""What the mission log keeps of the fleet link's setpoint stream."""

from __future__ import annotations

from typing import Any

from ecfleet.missions.run.fleetlog import SETPOINT_KEEPALIVE, LoggingObserver
from ecfleet.records import Setpoint


class _Sink:
    def __init__(self) -> None:
        self.setpoints: list[tuple[float, Setpoint, bool]] = []

    def setpoint(self, time: float, setpoint: Setpoint, late: bool) -> None:
        self.setpoints.append((time, setpoint, late))

    def __getattr__(self, name: str) -> Any:  # the other record kinds are not under test
        return lambda *args: None


def test_repeated_setpoints_are_logged_on_change_when_late_and_once_a_second() -> None:
    sink = _Sink()
    observer = LoggingObserver(sink)  # type: ignore[arg-type]
    a, b = Setpoint(1, 10.0, 20.0, -5.0), Setpoint(1, 30.0, 20.0, -5.0)
    other = Setpoint(2, 0.0, 0.0, -6.0)
    period = 0.05
    for k in range(200):  # 10 s of a 20 Hz stream per vehicle; the target changes at 4 s
        t = k * period
        observer.on_setpoint(t, a if t < 4.0 else b, late=(k == 150))
        observer.on_setpoint(t, other, late=False)
    logged = [(round(t, 3), sp.vehicle, sp.north, late) for t, sp, late in sink.setpoints]
    first_b = round(80 * period, 3)
    assert (0.0, 1, 10.0, False) in logged and (first_b, 1, 30.0, False) in logged
    assert (round(150 * period, 3), 1, 30.0, True) in logged  # every late send
    times_2 = [t for t, v, _, _ in logged if v == 2]
    assert times_2[0] == 0.0 and len(times_2) == round(200 * period / SETPOINT_KEEPALIVE)
    assert all(
        0.99 <= b - a <= SETPOINT_KEEPALIVE + period
        for a, b in zip(times_2[:-1], times_2[1:], strict=True)
    )
    assert len(logged) < 30  # of 400 sent
