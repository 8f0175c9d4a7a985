"""Sans-I/O MAVLink 2 codec: bytes in, messages out, and messages to bytes with our own sequence."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeAlias

from pymavlink.dialects.v20 import common as mavlink

from ecfleet.fleet.mavlink.signing import LinkSigning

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
    """

    messages_in: int = 0
    ignored: int = 0
    bad_frames: int = 0
    rejected: int = 0
    bytes_in: int = 0
    messages_out: int = 0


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
                try:
                    msg = self._mav.decode(bytearray(data[pos:end]))
                except Exception:  # MAVError (CRC, length) or a struct error on a fuzzed payload
                    self.stats.bad_frames += 1
                else:
                    self._accept(msg, out)
            pos = end
        return out

    def encode(self, msg: Message) -> bytes:
        """Return the MAVLink 2 frame for ``msg`` (signed on a signed link); advance our sequence."""
        if self.signing is not None:
            self._tx.signing.timestamp = self.signing.next_timestamp()
        frame = msg.pack(self._tx)
        self._tx.seq = (self._tx.seq + 1) % 256
        self.stats.messages_out += 1
        return bytes(frame)

    @property
    def sequence(self) -> int:
        """The sequence number the next encoded message will carry (0..255)."""
        return self._tx.seq
