"""One simulated vehicle on a hand-driven sim clock, with a ground station's codec in front of it.

The bench the sans-I/O vehicle tests share: frames go through a real MAVLink codec pair
(ground station 255/190 to the vehicle's 1/1), the vehicle's own ``handle`` and ``tick`` run
at the bench's ``now``, and everything the vehicle sent is kept in ``heard``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from ecfleet.fleet.mavlink.codec import MavlinkCodec, mavlink
from ecfleet.fleet.mavlink.frames import Geodetic
from ecfleet.fleet.sim.physics import Limits
from ecfleet.fleet.sim.vehicle import Vehicle

M = mavlink
GCS = (255, 190)
HOME = Geodetic(45.4064, 11.8768, 30.0)


class VehicleBench:
    """A PX4-like vehicle at ``HOME``, a GCS codec (255/190) and a sim clock advanced by hand.

    Parameters
    ----------
    limit : float
        Sim seconds :meth:`fly_until` waits before it fails.
    """

    def __init__(self, limit: float = 300.0) -> None:
        self.now = 100.0
        self.limit = limit
        self.v = Vehicle(1, (0.0, 0.0), HOME, Limits(), self.now)
        self.gcs = MavlinkCodec(*GCS)
        self.rx = MavlinkCodec(1, 1)
        self.heard: list[mavlink.MAVLink_message] = []  # everything the vehicle sent

    def handle(self, msg: mavlink.MAVLink_message) -> list[mavlink.MAVLink_message]:
        """Deliver one decoded message; return the vehicle's direct replies (also in ``heard``)."""
        out = self.v.handle(msg, self.now)
        self.heard.extend(m for m, _ in out)
        return [m for m, where in out if where == "reply"]

    def send(self, msg: mavlink.MAVLink_message) -> list[mavlink.MAVLink_message]:
        """Deliver one GCS frame through the codecs; return the vehicle's direct replies."""
        (decoded,) = self.rx.feed(self.gcs.encode(msg))
        return self.handle(decoded)

    def advance(self, seconds: float) -> list[mavlink.MAVLink_message]:
        """Run the vehicle for ``seconds`` of sim time in 0.1 s ticks; return what it sent."""
        out = []
        end = self.now + seconds
        while self.now < end - 1e-9:
            self.now = min(end, self.now + 0.1)
            out.extend(self.v.tick(self.now))
        self.heard.extend(out)
        return out

    def fly_until(self, predicate: Callable[[], bool], limit: float | None = None) -> None:
        """Advance until ``predicate()``; fail after ``limit`` (default :attr:`limit`) sim seconds."""
        bound = self.limit if limit is None else limit
        start = self.now
        while not predicate():
            assert self.now - start < bound, "condition not reached"
            self.advance(0.1)

    def command(self, cmd: int, *params: float) -> int:
        """COMMAND_LONG ``cmd`` (missing parameters NaN); the COMMAND_ACK's result."""
        p = [*params, *([math.nan] * (7 - len(params)))]
        replies = self.send(M.MAVLink_command_long_message(1, 1, cmd, 0, *p))
        (ack,) = [m for m in replies if m.get_type() == "COMMAND_ACK"]
        return ack.result

    def heard_of(self, kind: str) -> list[mavlink.MAVLink_message]:
        """Every message of type ``kind`` the vehicle sent so far."""
        return [m for m in self.heard if m.get_type() == kind]
