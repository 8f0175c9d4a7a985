"""The sans-I/O MAVLink codec: chunking invariance, sequence numbers, and fuzzed input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ecfleet.fleet.mavlink.codec import MavlinkCodec, mavlink


def _messages() -> list[mavlink.MAVLink_message]:
    m = mavlink
    return [
        m.MAVLink_heartbeat_message(2, 12, 157, 393216, 4, 3),
        m.MAVLink_sys_status_message(
            0x1000002F, 0x1000002F, 0x1000002F, 150, 12000, 500, 90, 0, 0, 0, 0, 0, 0
        ),
        m.MAVLink_local_position_ned_message(1234, 1.5, -2.25, -10.0, 0.5, 0.25, -0.125),
        m.MAVLink_global_position_int_message(
            1234, 454064000, 118768000, 40000, 10000, 10, -20, 5, 9000
        ),
        m.MAVLink_attitude_message(99, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0),
        m.MAVLink_command_long_message(
            1, 1, 400, 0, 1.0, math.nan, math.nan, math.nan, math.nan, math.nan, math.nan
        ),
        m.MAVLink_command_int_message(1, 1, 0, 176, 0, 0, 1.0, 6.0, 0.0, 0.0, 0, 0, 0.0),
        m.MAVLink_command_ack_message(400, 0, 0, 0, 255, 190),
        m.MAVLink_set_position_target_local_ned_message(
            5, 1, 1, 1, 0x09F8, 1.0, 2.0, -3.0, 0, 0, 0, 0, 0, 0, 0.5, 0
        ),
        m.MAVLink_named_value_float_message(4321, b"FIELD", 17.25),
        m.MAVLink_statustext_message(2, b"Failsafe: offboard control lost, hold", 0, 0),
        m.MAVLink_param_value_message(b"MIS_TAKEOFF_ALT", 2.5, 9, 13, 0),
        m.MAVLink_home_position_message(
            454064000, 118768000, 30000, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, 0
        ),
        m.MAVLink_extended_sys_state_message(0, 2),
        m.MAVLink_timesync_message(0, 123456789),
        m.MAVLink_ping_message(1, 2, 0, 0),
        m.MAVLink_mission_count_message(255, 190, 0, 0),
    ]


def _key(msg: mavlink.MAVLink_message) -> tuple:
    fields = tuple(
        "nan"
        if isinstance(v, float) and math.isnan(v)
        else (tuple(v) if isinstance(v, list) else v)
        for v in (getattr(msg, f) for f in msg.get_fieldnames())
    )
    return (msg.get_type(), msg.get_srcSystem(), msg.get_srcComponent(), msg.get_seq(), fields)


@pytest.fixture
def stream() -> tuple[bytes, list[mavlink.MAVLink_message]]:
    enc = MavlinkCodec(7, 1)
    msgs = _messages() * 3
    return b"".join(enc.encode(m) for m in msgs), msgs


def test_byte_by_byte_equals_all_at_once(stream: tuple[bytes, list]) -> None:
    data, msgs = stream
    at_once = MavlinkCodec(255, 190).feed(data)
    dec = MavlinkCodec(255, 190)
    one_by_one = [m for i in range(len(data)) for m in dec.feed(data[i : i + 1])]
    assert [_key(m) for m in at_once] == [_key(m) for m in one_by_one]
    assert [m.get_type() for m in at_once] == [m.get_type() for m in msgs]
    assert dec.stats.bad_frames == 0 and dec.stats.messages_in == len(msgs)


def test_random_chunking_is_invariant(stream: tuple[bytes, list], rng: np.random.Generator) -> None:
    data, msgs = stream
    cuts = np.sort(rng.choice(np.arange(1, len(data)), size=60, replace=False))
    dec = MavlinkCodec(255, 190)
    chunked = [
        m
        for part in np.split(np.frombuffer(data, np.uint8), cuts)
        for m in dec.feed(part.tobytes())
    ]
    assert [_key(m) for m in chunked] == [_key(m) for m in MavlinkCodec(255, 190).feed(data)]


def test_decoded_fields_round_trip() -> None:
    enc, dec = MavlinkCodec(3, 1), MavlinkCodec(255, 190)
    for msg in _messages():
        (back,) = dec.feed(enc.encode(msg))
        assert back.get_type() == msg.get_type()
        assert (back.get_srcSystem(), back.get_srcComponent()) == (3, 1)
        for name in msg.get_fieldnames():
            a, b = getattr(msg, name), getattr(back, name)
            if isinstance(a, bytes):
                a = a.decode()
            if isinstance(a, float):
                assert (math.isnan(a) and math.isnan(b)) or b == pytest.approx(a, rel=1e-6)
            elif isinstance(a, list):
                assert list(b) == pytest.approx(a)
            else:
                assert b == a


def test_sequence_advances_per_encode_and_wraps() -> None:
    enc, dec = MavlinkCodec(1, 1), MavlinkCodec(255, 190)
    hb = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)
    seqs = [dec.feed(enc.encode(hb))[0].get_seq() for _ in range(300)]
    assert seqs == [i % 256 for i in range(300)]
    assert enc.sequence == 300 % 256 and enc.stats.messages_out == 300


def test_fuzzed_datagrams_never_raise_and_count_as_bad(rng: np.random.Generator) -> None:
    enc = MavlinkCodec(1, 1)
    frames = [enc.encode(m) for m in _messages()]
    dec = MavlinkCodec(255, 190)
    n = 100_000
    decoded = 0
    kinds = rng.integers(0, 3, n)
    for i, kind in enumerate(kinds):
        frame = frames[i % len(frames)]
        if kind == 0:  # random bytes
            data = rng.integers(0, 256, int(rng.integers(1, 64)), dtype=np.uint8).tobytes()
        elif kind == 1:  # a valid frame with one byte changed
            buf = bytearray(frame)
            buf[int(rng.integers(len(buf)))] ^= int(rng.integers(1, 256))
            data = bytes(buf)
        else:  # a truncated frame
            data = frame[: int(rng.integers(1, len(frame)))]
        decoded += len(dec.feed(data))
    # CRC-16 with CRC_EXTRA makes a valid frame out of noise a ~1e-5 event per candidate.
    assert decoded <= 20
    assert dec.stats.bad_frames >= 0.3 * n
    assert dec.stats.messages_in == decoded
    # The stream parser is not wedged: it resynchronises (a bad length byte may
    # swallow up to ~280 bytes of what follows first).
    recovered = [m for f in frames * 20 for m in dec.feed(f)]
    assert [_key(m)[0] for m in recovered[-len(frames) :]] == [m.get_type() for m in _messages()]


def test_feed_datagram_drops_leftovers_of_bad_datagrams(rng: np.random.Generator) -> None:
    enc = MavlinkCodec(1, 1)
    frames = [enc.encode(m) for m in _messages()]
    dec = MavlinkCodec(255, 190)
    for i in range(2000):
        frame = frames[i % len(frames)]
        bad = bytearray(frame[: int(rng.integers(1, len(frame)))])
        bad[int(rng.integers(len(bad)))] ^= int(rng.integers(1, 256))
        dec.feed_datagram(bytes(bad))
        # Every valid datagram after a broken one decodes in full.
        assert [m.get_type() for m in dec.feed_datagram(frame)] == [
            _messages()[i % len(frames)].get_type()
        ]


def test_unknown_message_ids_are_bad_frames() -> None:
    enc = MavlinkCodec(1, 1)
    frame = bytearray(enc.encode(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)))
    frame[7:10] = (60000).to_bytes(3, "little")  # an id the dialect does not know
    dec = MavlinkCodec(255, 190)
    assert dec.feed(bytes(frame)) == []
    assert dec.stats.bad_frames == 1
