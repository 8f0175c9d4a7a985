"""The ground station's fence upload against the sans-I/O mission server, and against silence."""

from __future__ import annotations

import pytest

from ecfleet.fleet.gcs.fence import FenceUploader, inclusion_polygon_items
from ecfleet.fleet.mavlink import virtual_time
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.codec import MavlinkCodec, Message, mavlink
from ecfleet.fleet.mavlink.errors import LinkTimeout
from ecfleet.fleet.sim.mission import MissionServer

M = mavlink
SQUARE = [(45.0, 11.0), (45.0, 11.001), (45.001, 11.001), (45.001, 11.0)]


class Wire:
    """The uploader's send and subscribe, wired to a mission server through two codecs."""

    def __init__(self, server: MissionServer | None, drop_first: int = 0) -> None:
        self.server, self.drop_first = server, drop_first
        self.gcs, self.rx = MavlinkCodec(255, 190), MavlinkCodec(1, 1)
        self.handlers: dict[str, list] = {}
        self.sent: list[str] = []

    def subscribe(self, vehicle: int, kind: str, handler) -> None:
        self.handlers.setdefault(kind, []).append(handler)

    def send(self, vehicle: int, msg: Message) -> bool:
        self.sent.append(msg.get_type())
        if self.server is None or len(self.sent) <= self.drop_first:
            return True
        (decoded,) = self.rx.feed(self.gcs.encode(msg))
        for reply in self.server.handle(decoded, 0.0):
            for handler in self.handlers.get(reply.get_type(), []):
                handler(reply, 0.0)
        return True


def _upload(wire: Wire) -> int:
    async def main() -> int:
        uploader = FenceUploader(ScaledClock(1.0), wire.send, wire.subscribe)
        return await uploader.upload(1, inclusion_polygon_items(1, SQUARE))

    return virtual_time.run(main())


def test_the_uploader_stores_a_polygon_the_server_returns() -> None:
    server = MissionServer()
    assert _upload(Wire(server)) == M.MAV_MISSION_ACCEPTED
    got = [c for i in server.fence for c in (i.latitude, i.longitude)]
    assert got == pytest.approx([c for corner in SQUARE for c in corner], abs=1e-7)
    assert {i.param1 for i in server.fence} == {4.0}


def test_a_lost_count_is_announced_again() -> None:
    wire = Wire(MissionServer(), drop_first=1)
    assert _upload(wire) == M.MAV_MISSION_ACCEPTED
    assert wire.sent[:2] == ["MISSION_COUNT", "MISSION_COUNT"]


def test_a_silent_vehicle_is_a_link_timeout() -> None:
    wire = Wire(None)
    with pytest.raises(LinkTimeout):
        _upload(wire)
    assert wire.sent == ["MISSION_COUNT"] * 4  # the first and three retries
