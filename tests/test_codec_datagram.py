"""Datagram decoding: frames cut by their header, frames nobody wants skipped before decoding."""

from __future__ import annotations

import math
import time

import numpy as np

from ecfleet.fleet.gcs.router import Router
from ecfleet.fleet.mavlink.codec import MavlinkCodec, Message, mavlink
from ecfleet.fleet.mavlink.signing import KEY_BYTES, MessageSigning

M = mavlink
WANTED = {M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED}


def _messages() -> list[Message]:
    return [
        M.MAVLink_heartbeat_message(2, 12, 157, 393216, 4, 3),
        M.MAVLink_local_position_ned_message(1234, 1.5, -2.25, -10.0, 0.5, 0.25, -0.125),
        M.MAVLink_attitude_message(99, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0),
        M.MAVLink_vfr_hud_message(1.0, 2.0, 90, 50, 12.0, -0.5),
        M.MAVLink_named_value_float_message(4321, b"FIELD", 17.25),
        M.MAVLink_statustext_message(2, b"Failsafe: offboard control lost, hold", 0, 0),
    ]


def _key(msg: Message) -> tuple:
    values = (getattr(msg, f) for f in msg.get_fieldnames())
    fields = tuple("nan" if isinstance(v, float) and math.isnan(v) else v for v in values)
    return msg.get_type(), msg.get_srcSystem(), msg.get_seq(), fields


def _wanted(system_id: int, msg_id: int) -> bool:
    return msg_id in WANTED


def test_a_datagram_gives_what_the_stream_parser_gives(rng: np.random.Generator) -> None:
    enc = MavlinkCodec(7, 1)
    msgs = [_messages()[int(i)] for i in rng.integers(0, 6, 40)]
    parts = [enc.encode(m) for m in msgs]
    # A MAVLink 1 frame and stray bytes in the middle go to pymavlink's robust parser.
    parts.insert(int(rng.integers(len(parts))), b"\x00\x13\x37")
    v1 = M.MAVLink(None, srcSystem=7, srcComponent=1)
    parts.insert(int(rng.integers(len(parts))), _messages()[1].pack(v1, force_mavlink1=True))
    data = b"".join(parts)
    as_datagram = MavlinkCodec(255, 190)
    got = [_key(m) for m in as_datagram.feed_datagram(data)]
    assert got == [_key(m) for m in MavlinkCodec(255, 190).feed(data)]
    assert len(got) == len(msgs) + 1 and as_datagram.stats.ignored == 0


def test_unwanted_frames_are_skipped_and_counted(rng: np.random.Generator) -> None:
    enc = MavlinkCodec(7, 1)
    msgs = [_messages()[int(i)] for i in rng.integers(0, 6, 60)]
    dec = MavlinkCodec(255, 190)
    out = dec.feed_datagram(b"".join(enc.encode(m) for m in msgs), _wanted)
    expected = [m.get_type() for m in msgs if m.get_msgId() in WANTED]
    assert [m.get_type() for m in out] == expected
    assert dec.stats.ignored == len(msgs) - len(expected)
    assert dec.stats.messages_in == len(expected) and dec.stats.bad_frames == 0


def test_a_wanted_frame_with_a_bad_crc_is_bad_an_unwanted_one_is_not_read() -> None:
    enc = MavlinkCodec(7, 1)
    position, attitude, heartbeat = (enc.encode(_messages()[i]) for i in (1, 2, 0))
    broken = [bytearray(position), bytearray(attitude)]
    for frame in broken:
        frame[-1] ^= 0xFF  # the CRC's second byte
    dec = MavlinkCodec(255, 190)
    out = dec.feed_datagram(bytes(broken[0] + broken[1]) + heartbeat, _wanted)
    assert [m.get_type() for m in out] == ["HEARTBEAT"]
    assert dec.stats.bad_frames == 1 and dec.stats.ignored == 1


def test_on_a_signed_link_only_decoded_frames_are_verified(rng: np.random.Generator) -> None:
    ours = MessageSigning(rng.bytes(KEY_BYTES), time.time)
    forger = MessageSigning(rng.bytes(KEY_BYTES), time.time)
    good = MavlinkCodec(7, 1, ours.link(0))
    bad = MavlinkCodec(7, 1, forger.link(0))
    msgs = _messages()
    data = b"".join(good.encode(m) for m in msgs) + b"".join(bad.encode(m) for m in msgs)
    dec = MavlinkCodec(255, 190, ours.link(1))
    out = dec.feed_datagram(data, _wanted)
    assert [m.get_type() for m in out] == ["HEARTBEAT", "LOCAL_POSITION_NED"]
    assert dec.stats.rejected == 2 and dec.stats.ignored == 2 * (len(msgs) - 2)
    assert ours.stats.accepted == 2 and ours.stats.drops["bad_signature"] == 2


def test_the_router_wants_subscribed_types_and_every_heartbeat() -> None:
    router = Router()
    router.subscribe(3, "LOCAL_POSITION_NED", lambda msg, now: None)
    router.subscribe(4, None, lambda msg, now: None)
    assert router.wants(3, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    assert not router.wants(3, M.MAVLINK_MSG_ID_ATTITUDE)
    assert not router.wants(5, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    assert all(router.wants(s, M.MAVLINK_MSG_ID_HEARTBEAT) for s in (3, 4, 5))
    assert router.wants(4, M.MAVLINK_MSG_ID_ATTITUDE) and router.wants(4, 60000)
