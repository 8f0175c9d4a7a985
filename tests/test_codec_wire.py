"""The codec's own MAVLink 2 decoding and encoding against pymavlink's, over the whole dialect.

pymavlink is the reference: ``MAVLink.decode`` of a keyless parser (what the codec used to call
per frame) and ``msg.pack`` (what it used to call per message). Every message class of the
dialect gets random field values (zeros often, so payloads are trimmed; NaN and infinities;
char arrays of any length and bytes; extensions), and the two sides must agree on everything a
reader sees: fields, header, frame, payload, CRC, signed flag, ``to_dict()``, ``str()``.
"""

from __future__ import annotations

import math
import struct
import time
from typing import Any

import numpy as np
import pytest
from fastcrc.crc16 import mcrf4xx

from ecfleet.fleet.mavlink.codec import MavlinkCodec, Message, mavlink
from ecfleet.fleet.mavlink.signing import KEY_BYTES, MessageSigning

CLASSES = sorted(mavlink.mavlink_map.values(), key=lambda cls: cls.id)
INTS = {
    "int8_t": (-(2**7), 2**7),
    "uint8_t": (0, 2**8),
    "int16_t": (-(2**15), 2**15),
    "uint16_t": (0, 2**16),
    "int32_t": (-(2**31), 2**31),
    "uint32_t": (0, 2**32),
    "int64_t": (-(2**63), 2**63),
    "uint64_t": (0, 2**64),
}
SPECIAL_FLOATS = (math.nan, math.inf, -math.inf, -0.0)


def _scalar(rng: np.random.Generator, ftype: str) -> Any:
    if rng.random() < 0.3:
        return 0 if ftype in INTS else 0.0
    if ftype in INTS:
        low, high = INTS[ftype]
        return int(rng.integers(low, high, dtype=np.int64 if low < 0 else np.uint64))
    if rng.random() < 0.1:
        return SPECIAL_FLOATS[int(rng.integers(len(SPECIAL_FLOATS)))]
    value = float(rng.normal(0.0, 10.0 ** rng.integers(-3, 6)))
    return value if ftype == "double" else struct.unpack("<f", struct.pack("<f", value))[0]


def _chars(rng: np.random.Generator, n: int) -> bytes:
    """Text of 0..n characters: ASCII mostly, any byte but NUL sometimes, NULs inside rarely."""
    size = int(rng.integers(0, n + 1))
    if rng.random() < 0.2:
        raw = rng.integers(1, 256, size, dtype=np.uint8).tobytes()
    else:
        raw = rng.integers(32, 127, size, dtype=np.uint8).tobytes()
    if size and rng.random() < 0.1:
        raw = raw[: size // 2] + b"\x00" + raw[size // 2 + 1 :]
    return raw


def random_message(cls: type, rng: np.random.Generator) -> Message:
    """An instance of ``cls`` with random values for every field (extensions and arrays too)."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    zero_tail = rng.random() < 0.3  # all fields after a random one zero: a short payload
    cut = int(rng.integers(len(cls.fieldnames)))
    args: list[Any] = []
    for i, (name, ftype) in enumerate(zip(cls.fieldnames, cls.fieldtypes, strict=True)):
        n = lengths[name]
        if ftype == "char":
            args.append(b"" if zero_tail and i >= cut else _chars(rng, max(n, 1)))
        elif n:
            args.append([_scalar(rng, ftype) for _ in range(n)])
        else:
            args.append(_scalar(rng, ftype))
        if zero_tail and i >= cut and ftype != "char":
            args[-1] = [0] * n if n else 0
    return cls(*args)


def _same(value: Any) -> Any:
    """A comparable form of one attribute (NaN equal to NaN, the header by its fields, types kept)."""
    if isinstance(value, mavlink.MAVLink_header):
        return ("header", tuple(vars(value).items()))
    if isinstance(value, float) and math.isnan(value):
        return ("nan",)
    if isinstance(value, list):
        return ("list", tuple(_same(v) for v in value))
    return (type(value).__name__, value)


def state(msg: Message) -> tuple[Any, ...]:
    """Everything a reader of ``msg`` can see, attribute by attribute in order, and its accessors."""
    accessors = (
        msg.get_type(),
        msg.get_msgId(),
        msg.get_srcSystem(),
        msg.get_srcComponent(),
        msg.get_seq(),
        msg.get_signed(),
        msg.get_link_id(),
        _same(bytes(msg.get_msgbuf())),
        _same(msg.get_payload()),
        msg.get_crc(),
        tuple((k, _same(v)) for k, v in msg.to_dict().items()),
        str(msg).replace("nan", "NaN"),
    )
    return type(msg), tuple((k, _same(v)) for k, v in vars(msg).items()), accessors


def pymavlink_decode(frame: bytes) -> tuple[Any, ...] | None:
    """The state of pymavlink's message for ``frame``, or None where the codec counts a bad frame."""
    try:
        msg = mavlink.MAVLink(None).decode(bytearray(frame))
    except mavlink.MAVError:
        return None
    return None if isinstance(msg, mavlink.MAVLink_unknown) else state(msg)


def codec_decode(frame: bytes) -> tuple[Any, ...] | None:
    """The state of the codec's message for one datagram ``frame``, None if counted as bad."""
    dec = MavlinkCodec(255, 190)
    out = dec.feed_datagram(frame)
    assert dec.stats.bad_frames + dec.stats.messages_in == 1
    assert len(out) == dec.stats.messages_in
    return state(out[0]) if out else None


def handmade_frame(cls: type, payload: bytes, seq: int = 7, system: int = 3) -> bytes:
    """An unsigned MAVLink 2 frame of ``cls`` with exactly ``payload`` and a correct CRC."""
    head = bytes((0xFD, len(payload), 0, 0, seq, system, 1)) + cls.id.to_bytes(3, "little")
    crc = mcrf4xx(bytes((cls.crc_extra,)), mcrf4xx(head[1:] + payload))
    return head + payload + crc.to_bytes(2, "little")


@pytest.mark.parametrize("cls", CLASSES, ids=lambda cls: cls.msgname)
def test_every_message_class_encodes_and_decodes_as_pymavlink(
    cls: type, rng: np.random.Generator
) -> None:
    codec = MavlinkCodec(int(rng.integers(1, 256)), int(rng.integers(0, 256)))
    for _ in range(4):
        seed = int(rng.integers(2**63))
        ours, theirs = (random_message(cls, np.random.default_rng(seed)) for _ in range(2))
        mav = mavlink.MAVLink(None, srcSystem=codec.src_system, srcComponent=codec.src_component)
        mav.seq = codec.sequence
        frame = codec.encode(ours)
        assert frame == theirs.pack(mav)
        assert state(ours) == state(theirs)  # pack's msgbuf, header, payload and CRC on the message
        assert pymavlink_decode(frame) is not None
        assert codec_decode(frame) == pymavlink_decode(frame)


def test_the_sequence_wraps_at_255_as_pymavlink_counts(rng: np.random.Generator) -> None:
    codec = MavlinkCodec(1, 1)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    for i in range(600):
        cls = CLASSES[int(rng.integers(len(CLASSES)))]
        seed = int(rng.integers(2**63))
        frame = codec.encode(random_message(cls, np.random.default_rng(seed)))
        assert frame == random_message(cls, np.random.default_rng(seed)).pack(mav)
        assert frame[4] == i % 256
        mav.seq = (mav.seq + 1) % 256
    assert codec.sequence == 600 % 256 and codec.stats.messages_out == 600


def test_short_long_and_untrimmed_payloads_decode_as_pymavlink(rng: np.random.Generator) -> None:
    for cls in CLASSES:
        full = random_message(cls, rng).pack(mavlink.MAVLink(None))[10:-2]
        full += bytes(cls.unpacker.size - len(full))
        longer = min(cls.unpacker.size + 5, 255)  # a length byte holds at most 255
        for size in (1, int(rng.integers(1, cls.unpacker.size + 1)), longer):
            payload = (full + rng.bytes(5))[:size]  # cut anywhere, or longer than the message
            frame = handmade_frame(cls, payload, int(rng.integers(256)))
            assert codec_decode(frame) == pymavlink_decode(frame)


def test_corrupted_frames_are_bad_exactly_when_pymavlink_rejects_them(
    rng: np.random.Generator,
) -> None:
    rejected = 0
    for _ in range(3000):
        cls = CLASSES[int(rng.integers(len(CLASSES)))]
        frame = bytearray(random_message(cls, rng).pack(mavlink.MAVLink(None, 1, 1)))
        for _ in range(int(rng.integers(1, 3))):
            at = int(rng.integers(3, len(frame)))  # not the length or the flags: same framing
            frame[at] ^= int(rng.integers(1, 256))
        expected = pymavlink_decode(bytes(frame))
        assert codec_decode(bytes(frame)) == expected
        rejected += expected is None
    assert rejected >= 2900  # a changed byte fails the CRC (or the message id is unknown)


def test_a_datagram_of_good_and_bad_frames_counts_like_pymavlink(
    rng: np.random.Generator,
) -> None:
    frames, expected = [], []
    mav = mavlink.MAVLink(None, 9, 1)
    for _ in range(200):
        cls = CLASSES[int(rng.integers(len(CLASSES)))]
        frame = bytearray(random_message(cls, rng).pack(mav))
        mav.seq = (mav.seq + 1) % 256
        if rng.random() < 0.3:
            frame[int(rng.integers(3, len(frame)))] ^= 0x5A
        frames.append(bytes(frame))
        expected.append(pymavlink_decode(bytes(frame)))
    dec = MavlinkCodec(255, 190)
    got = [state(m) for m in dec.feed_datagram(b"".join(frames))]
    assert got == [e for e in expected if e is not None]
    assert dec.stats.bad_frames == sum(e is None for e in expected)


def test_signed_encoding_is_pymavlink_signing(rng: np.random.Generator) -> None:
    key = rng.bytes(KEY_BYTES)
    signing = MessageSigning(key, lambda: 1.8e9)  # a stopped clock: timestamps step by one
    codec = MavlinkCodec(5, 1, signing.link(7))
    mav = mavlink.MAVLink(None, srcSystem=5, srcComponent=1)
    mav.signing.secret_key, mav.signing.link_id, mav.signing.sign_outgoing = key, 7, True
    stamps = []
    for _ in range(300):  # past the sequence wrap
        cls = CLASSES[int(rng.integers(len(CLASSES)))]
        seed = int(rng.integers(2**63))
        ours, theirs = (random_message(cls, np.random.default_rng(seed)) for _ in range(2))
        frame = codec.encode(ours)
        stamps.append(int.from_bytes(frame[-12:-6], "little"))
        mav.signing.timestamp = stamps[-1]
        assert frame == theirs.pack(mav)
        assert state(ours) == state(theirs)
        mav.seq = (mav.seq + 1) % 256
    assert stamps == list(range(stamps[0], stamps[0] + 300)) and stamps[-1] == signing.timestamp
    assert signing.stats.signed == 300


def test_signed_frames_decode_as_pymavlink_and_are_verified(rng: np.random.Generator) -> None:
    signing = MessageSigning(rng.bytes(KEY_BYTES), time.time)
    tx, rx = MavlinkCodec(4, 1, signing.link(3)), MavlinkCodec(255, 190, signing.link(0))
    forger = MavlinkCodec(4, 1, MessageSigning(rng.bytes(KEY_BYTES), time.time).link(3))
    for cls in CLASSES[:: max(1, len(CLASSES) // 40)]:
        frame = tx.encode(random_message(cls, rng))
        assert frame[2] == 1 and len(frame) == 10 + frame[1] + 2 + 13
        (msg,) = rx.feed_datagram(frame)
        assert state(msg) == pymavlink_decode(frame)
        assert bytes(msg.get_msgbuf()) == frame  # the signature the codec verified is in it
        forged = forger.encode(random_message(cls, rng))
        assert rx.feed_datagram(forged) == [] and pymavlink_decode(forged) is not None
    assert rx.stats.rejected == signing.stats.drops["bad_signature"] > 0


def test_a_value_out_of_range_raises_as_pymavlink_and_leaves_everything_as_it_was() -> None:
    codec = MavlinkCodec(1, 1)
    msg = mavlink.MAVLink_heartbeat_message(2, 300, 0, 0, 3, 3)  # autopilot is a uint8_t
    before = state(msg)
    with pytest.raises(struct.error):
        msg.pack(mavlink.MAVLink(None))
    with pytest.raises(struct.error):
        codec.encode(msg)
    assert state(msg) == before and codec.sequence == 0 and codec.stats.messages_out == 0


def test_a_message_class_outside_the_dialect_is_packed_by_its_own_pack() -> None:
    class Heartbeat2(mavlink.MAVLink_heartbeat_message):  # same fields, another CRC_EXTRA
        crc_extra = 1

    codec = MavlinkCodec(1, 1)
    frame = codec.encode(Heartbeat2(2, 12, 0, 0, 3, 3))
    assert frame == Heartbeat2(2, 12, 0, 0, 3, 3).pack(mavlink.MAVLink(None, 1, 1))
    assert frame != mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(
        mavlink.MAVLink(None, 1, 1)
    )
    assert codec.sequence == 1
