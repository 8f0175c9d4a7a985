"""Sans-I/O MAVLink 2 codec: bytes in, messages out, and messages to bytes with our own sequence.

The MAVLink 2 frames of our dialect are decoded and encoded here, with the message classes' own
struct layouts, exactly as pymavlink's ``MAVLink.decode`` and ``msg.pack`` would: same messages,
same bytes (signed ones too), same state left on the message. Everything else (MAVLink 1,
unknown message ids, stray bytes) goes through pymavlink.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from operator import attrgetter, itemgetter
from struct import Struct
from typing import Any, TypeAlias

from fastcrc.crc16 import mcrf4xx
from pymavlink.dialects.v20 import common as mavlink

from ecfleet.fleet.mavlink.signing import LinkSigning, signature

__all__ = ["CodecStats", "MavlinkCodec", "Message", "Wanted", "mavlink"]

# A decoded or to-be-encoded MAVLink message. pymavlink generates one class per message at import
# time and ships no type information, so fields are read by name: the one alias for them all.
Message: TypeAlias = Any
# Decides from a MAVLink 2 header, before any decoding, whether a frame is wanted:
# ``wanted(system_id, message_id)``.
Wanted: TypeAlias = Callable[[int, int], bool]

MAGIC_V2 = 0xFD
HEADER_V2 = 10  # magic, length, incompat and compat flags, sequence, system, component, id (3)
CRC_LEN = 2
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01
_LINK_AND_TIMESTAMP = Struct("<BQ")  # as pymavlink's sign_packet packs them, then keeps 7 bytes


def _tuple_getter(get: Callable[..., Any], keys: list[Any]) -> Callable[[Any], tuple[Any, ...]]:
    """``get(*keys)`` (an ``attrgetter`` or ``itemgetter``), always returning a tuple."""
    if len(keys) == 1:
        one = get(keys[0])
        return lambda obj: (one(obj),)
    return get(*keys)


class _Layout:
    """The wire layout of one message class of the dialect, for decoding and encoding its frames.

    Mirrors pymavlink 2.4's generated code: the payload is the class's ``unpacker`` struct over
    the fields in wire order (``ordered_fieldnames``, arrays element by element, ``char`` arrays
    as one ``bytes`` item); the constructor takes them in declaration order (``fieldnames``).

    Parameters
    ----------
    cls : type
        A message class of ``mavlink.mavlink_map``.
    """

    def __init__(self, cls: type[Message]) -> None:
        self.cls = cls
        self.crc_extra = bytes((cls.crc_extra,))
        self.id_bytes = cls.id.to_bytes(3, "little")
        self.size: int = cls.unpacker.size
        self.unpack = cls.unpacker.unpack
        self.pack = cls.unpacker.pack
        lengths, orders = cls.lengths, cls.orders
        # Decoding: the constructor's arguments from the unpacked tuple, as MAVLink.decode
        # builds them: field i is item ``tip`` (or the list of items tip..tip+L for an array)
        # for its wire position orders[i]; bytes (char arrays) lose their trailing NULs.
        texts = [isinstance(v, bytes) for v in self.unpack(bytes(self.size))]
        self.plan: list[tuple[int, int | None, bool]] = []
        for order in orders:
            tip, n = sum(lengths[:order]), lengths[order]
            self.plan.append((tip, None if n == 1 or texts[tip] else tip + n, texts[tip]))
        # Without arrays, the arguments are items of the tuple (some of them text to terminate).
        self.scalar_args = (
            _tuple_getter(itemgetter, list(orders))
            if all(stop is None for _, stop, _ in self.plan)
            else None
        )
        self.text_args = [i for i, (_, _, text) in enumerate(self.plan) if text]
        # Encoding: what the class's ``pack`` passes its struct, in wire order (``char``
        # fields from their raw bytes ``_name_raw``, arrays indexed element by element).
        types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
        names = [f"_{f}_raw" if types[f] == "char" else f for f in cls.ordered_fieldnames]
        self.values = _tuple_getter(attrgetter, names)
        self.arrays = [
            (i, _tuple_getter(itemgetter, list(range(n))))
            for i, (f, n) in enumerate(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
            if n and types[f] != "char"
        ]

    def decode(self, data: bytes, pos: int, end: int, signed: bool) -> Message:
        """The message of the frame ``data[pos:end]``, as ``MAVLink.decode`` of a keyless parser.

        Parameters
        ----------
        data : bytes
            A datagram; ``data[pos:end]`` is one whole frame, cut by its header (its length
            byte matches), whose message id is this class's.
        pos, end : int
            Where the frame starts and ends in ``data``.
        signed : bool
            Whether the frame carries a signature block (checked by the codec, not here).

        Raises
        ------
        MAVError
            If the CRC does not match (unless pymavlink's ``MAV_IGNORE_CRC`` is set).
        """
        crc_at = end - CRC_LEN - (SIGNATURE_LEN if signed else 0)
        crc = data[crc_at] | data[crc_at + 1] << 8
        good = mcrf4xx(self.crc_extra, mcrf4xx(data[pos + 1 : crc_at])) == crc
        if not good and not mavlink.MAVLINK_IGNORE_CRC:
            raise mavlink.MAVError(f"invalid MAVLink CRC in msgID {self.cls.id}")
        payload = data[pos + HEADER_V2 : crc_at]
        if len(payload) < self.size:  # MAVLink 2 trims trailing zeros
            payload += bytes(self.size - len(payload))
        t = self.unpack(payload[: self.size])
        if self.scalar_args is None:
            args: Any = []
            for tip, stop, text in self.plan:
                value: Any = t[tip] if stop is None else list(t[tip:stop])
                args.append(value.rstrip(b"\x00") if text else value)
        elif self.text_args:
            args = list(self.scalar_args(t))
            for i in self.text_args:
                args[i] = args[i].rstrip(b"\x00")
        else:
            args = self.scalar_args(t)
        msg = self.cls(*args)
        msgbuf = bytearray(data[pos:end])
        msg._msgbuf = msgbuf
        msg._payload = msgbuf[6 : crc_at - pos]  # pymavlink's slice: from byte 6 of the header
        msg._crc = crc
        header = msg._header  # the constructor's own MAVLink_header(id): fill in the rest
        header.mlen = data[pos + 1]
        header.seq = data[pos + 4]
        header.srcSystem = data[pos + 5]
        header.srcComponent = data[pos + 6]
        header.incompat_flags = data[pos + 2]
        header.compat_flags = data[pos + 3]
        return msg

    def encode(self, msg: Message, mav: mavlink.MAVLink) -> bytes:
        """The frame of ``msg`` that ``msg.pack(mav)`` gives, leaving ``msg`` as it does.

        Parameters
        ----------
        msg : Message
            An instance of this class.
        mav : MAVLink
            The sender: sequence number, system and component ids, and signing (key, link id
            and the timestamp of this frame; unlike pack, the timestamp is not advanced: the
            codec sets it for every frame).
        """
        values = self.values(msg)
        if self.arrays:  # the scalars between arrays as they are, each array element by element
            wire: list[Any] = []
            start = 0
            for at, elements in self.arrays:
                wire += values[start:at]
                wire += elements(values[at])
                start = at + 1
            wire += values[start:]
            values = tuple(wire)
        full = self.pack(*values)
        payload = full.rstrip(b"\x00") or full[:1]  # MAVLink 2 trims trailing zeros, keeps 1 byte
        sign = mav.signing.sign_outgoing
        flags = IFLAG_SIGNED if sign else 0
        seq, system, component = mav.seq, mav.srcSystem, mav.srcComponent
        frame = bytes((MAGIC_V2, len(payload), flags, 0, seq, system, component)) + self.id_bytes
        frame += payload
        crc = mcrf4xx(self.crc_extra, mcrf4xx(frame[1:]))
        frame += crc.to_bytes(2, "little")
        if sign:  # link id, 48-bit timestamp (pymavlink drops higher bits), signature
            frame += _LINK_AND_TIMESTAMP.pack(mav.signing.link_id, mav.signing.timestamp)[:7]
            frame += signature(mav.signing.secret_key, frame)
        msg._payload = payload
        msg._header = mavlink.MAVLink_header(
            self.cls.id, flags, 0, len(payload), seq, system, component
        )
        msg._msgbuf = bytearray(frame)
        msg._crc = crc
        return frame


# Keyed by class for encoding (a message of another class or dialect goes through its own pack).
_LAYOUTS: dict[type, _Layout] = {cls: _Layout(cls) for cls in mavlink.mavlink_map.values()}
_LAYOUT_OF_ID: dict[int, _Layout] = {
    msg_id: _LAYOUTS[cls] for msg_id, cls in mavlink.mavlink_map.items()
}


@dataclass
class CodecStats:
    """Counters of one codec.

    Attributes
    ----------
    messages_in : int
        Messages decoded successfully (and, on a signed link, accepted).
    ignored : int
        Whole MAVLink 2 frames of a datagram skipped undecoded (not wanted by the receiver;
        neither their CRC nor their signature is checked).
    bad_frames : int
        Frames or byte runs that failed to decode (bad prefix, CRC, length, unknown id).
    bytes_in : int
        Bytes fed in.
    messages_out : int
        Messages encoded.
    rejected : int
        Messages decoded but dropped by the signature checks (reasons counted by the signing).
    signed_unverified : int
        Signed MAVLink 2 frames decoded by a codec without a key (MAVLink lets them be read,
        but their sender signs: it will ignore what we send unsigned).
    """

    messages_in: int = 0
    ignored: int = 0
    bad_frames: int = 0
    rejected: int = 0
    bytes_in: int = 0
    messages_out: int = 0
    signed_unverified: int = 0


class MavlinkCodec:
    """MAVLink 2 parser and encoder for one peer, with no I/O at all.

    One codec serves exactly one peer address: partial frames and the outgoing
    sequence number are per peer.

    Parameters
    ----------
    src_system : int
        Our system id (1..255), stamped on every encoded message.
    src_component : int
        Our component id (0..255).
    signing : LinkSigning, optional
        With it, every encoded frame is signed, and only correctly signed frames with a fresh
        timestamp are returned by :meth:`feed` (the others are dropped and counted).
    stats : CodecStats, optional
        Counters to add to (several codecs of one endpoint may share them); default fresh ones.
    """

    def __init__(
        self,
        src_system: int,
        src_component: int,
        signing: LinkSigning | None = None,
        stats: CodecStats | None = None,
    ) -> None:
        self.src_system = src_system
        self.src_component = src_component
        self.signing = signing
        self.stats = stats if stats is not None else CodecStats()
        self._mav = self._new_parser()
        # Encoding has its own dialect object: it holds our sequence number and, on a signed
        # link, pymavlink's signer (the key, our link id, the timestamp we set per frame). The
        # parser has no key: our signing checks incoming frames (pymavlink 2.4's check lets a
        # forged frame advance a stream's timestamp before its signature is verified).
        self._tx = mavlink.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
        if signing is not None:
            self._tx.signing.secret_key = signing.signing.key
            self._tx.signing.link_id = signing.link_id
            self._tx.signing.sign_outgoing = True

    def _new_parser(self) -> mavlink.MAVLink:
        mav = mavlink.MAVLink(None, srcSystem=self.src_system, srcComponent=self.src_component)
        mav.robust_parsing = True
        return mav

    def feed(self, data: bytes) -> list[Message]:
        """Parse ``data`` and return every complete, valid message it finishes.

        Never raises on bad input: invalid bytes are skipped and counted in
        ``stats.bad_frames``. Feeding a stream byte by byte yields the same
        messages as feeding it at once.
        """
        self.stats.bytes_in += len(data)
        return self._parse(data)

    def _parse(self, data: bytes | bytearray) -> list[Message]:
        out: list[Message] = []
        try:
            for msg in self._mav.parse_buffer(data) or ():
                self._accept(msg, out)
        except Exception:  # pymavlink can raise struct or Unicode errors on fuzzed frames
            # The parser state is unknown after an unexpected decode error: drop its buffer.
            self.stats.bad_frames += 1
            self._mav = self._new_parser()
        return out

    def _accept(self, msg: Message, out: list[Message]) -> None:
        """Count ``msg`` and append it to ``out`` if it is a valid (and, if signed, accepted) one."""
        # Unknown message ids come back as MAVLink_unknown without a CRC
        # check (no CRC_EXTRA to check with): on our dialect they are noise.
        if msg.get_type() == "BAD_DATA" or isinstance(msg, mavlink.MAVLink_unknown):
            self.stats.bad_frames += 1
        elif self.signing is not None and self.signing.check(msg.get_msgbuf()):
            self.stats.rejected += 1
        else:
            self.stats.messages_in += 1
            out.append(msg)

    def feed_datagram(self, data: bytes, wanted: Wanted | None = None) -> list[Message]:
        """Parse one UDP datagram, which holds whole frames only.

        Bytes left over from an earlier datagram (a truncated or corrupted frame)
        are dropped first and counted in ``stats.bad_frames``, so a bad length byte
        cannot swallow the valid frames of the next datagrams.

        Each whole MAVLink 2 frame is cut out by its header and decoded on its own, as
        pymavlink's robust parser would (a frame failing its CRC is one bad frame);
        MAVLink 1, stray bytes and a truncated tail go to that parser. With ``wanted``,
        a MAVLink 2 frame whose ``(system id, message id)`` it refuses is skipped before
        any decoding and counted in ``stats.ignored``; what is decoded is CRC-checked and,
        on a signed link, verified as always.
        """
        if self._mav.buf_len() > 0:
            self.stats.bad_frames += 1
            self._mav = self._new_parser()
        n = len(data)
        self.stats.bytes_in += n
        out: list[Message] = []
        pos = 0
        while pos < n:
            if data[pos] != MAGIC_V2 or n - pos < HEADER_V2 + CRC_LEN:
                out += self._parse(data[pos:])
                break
            end = pos + HEADER_V2 + CRC_LEN + data[pos + 1]
            if data[pos + 2] & IFLAG_SIGNED:
                end += SIGNATURE_LEN
            if end > n:
                out += self._parse(data[pos:])
                break
            msgid = data[pos + 7] | data[pos + 8] << 8 | data[pos + 9] << 16
            if wanted is not None and not wanted(data[pos + 5], msgid):
                self.stats.ignored += 1
            elif data[pos + 2] & ~IFLAG_SIGNED:  # an incompat flag we do not know: not ours to read
                self.stats.bad_frames += 1
            else:
                if data[pos + 2] and self.signing is None:
                    self.stats.signed_unverified += 1
                layout = _LAYOUT_OF_ID.get(msgid)
                try:
                    if layout is None:  # pymavlink makes it a MAVLink_unknown: a bad frame
                        msg = self._mav.decode(bytearray(data[pos:end]))
                    else:
                        msg = layout.decode(data, pos, end, bool(data[pos + 2]))
                except Exception:  # MAVError (CRC, length) or a struct error on a fuzzed payload
                    self.stats.bad_frames += 1
                else:
                    self._accept(msg, out)
            pos = end
        return out

    def encode(self, msg: Message) -> bytes:
        """Return the MAVLink 2 frame for ``msg`` (signed on a signed link); advance our sequence.

        The bytes, and the state left on ``msg`` (``get_msgbuf()``, header, payload, CRC), are
        those of ``msg.pack``; messages of our dialect are packed here, others by pymavlink.
        """
        tx = self._tx
        if self.signing is not None:
            tx.signing.timestamp = self.signing.next_timestamp()
        layout = _LAYOUTS.get(type(msg))
        frame = msg.pack(tx) if layout is None else layout.encode(msg, tx)
        tx.seq = (tx.seq + 1) % 256
        self.stats.messages_out += 1
        return bytes(frame)

    @property
    def sequence(self) -> int:
        """The sequence number the next encoded message will carry (0..255)."""
        return self._tx.seq
