"""MAVLink 2 message signing: key files, signatures, 48-bit timestamps and replay protection.

A signed frame has incompat flag ``0x01`` and a 13-byte block after the CRC: link id (1 byte),
timestamp (6 bytes, little-endian, 10 us units since 2015-01-01 00:00 UTC) and signature (the
first 6 bytes of ``SHA-256(key + header + payload + CRC + link id + timestamp)``). A frame is
accepted if its signature matches and its timestamp is newer than the last accepted one of its
(system id, component id, link id) stream; a stream never seen must be at most one minute behind
the receiver's own timestamp, which never falls behind the newest timestamp accepted.

Frames are signed by the codec (byte for byte as pymavlink's packer signs them, tested) with the
key, the link id and the timestamp from here; they are verified here. Sans-I/O apart from reading and writing key files:
the wall clock is injected.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import stat
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from ecfleet.fleet.mavlink.errors import FleetError, ProtocolViolation

__all__ = [
    "EPOCH_2015",
    "KEY_BYTES",
    "NEW_STREAM_WINDOW",
    "SIGNING_DROP_REASONS",
    "LinkSigning",
    "MessageSigning",
    "SigningKeyError",
    "SigningStats",
    "create_key_file",
    "load_signing_key",
    "signature",
    "timestamp_of",
]

EPOCH_2015 = 1420070400  # Unix seconds of 2015-01-01 00:00 UTC
TICKS_PER_SECOND = 100_000  # the timestamp counts 10 us units
NEW_STREAM_WINDOW = 60 * TICKS_PER_SECOND  # a new stream may be this far behind us (one minute)
KEY_BYTES = 32
SIGNATURE_BLOCK = 13  # link id (1) + timestamp (6) + signature (6)
IFLAG_SIGNED = 0x01
MAGIC_V2 = 0xFD
HEADER_V2 = 10
MAX_TIMESTAMP = 2**48 - 1
_KEY_FILE_LIMIT = 4096  # bytes read from a key file: a key is 64 characters

#: Why a frame is dropped on a signed link: ``unsigned`` (no signature, or MAVLink 1),
#: ``bad_signature`` (wrong key or altered bytes), ``replayed`` (timestamp not newer than the
#: last one accepted on its stream), ``stale_stream`` (a new stream over a minute behind us).
SIGNING_DROP_REASONS = ("unsigned", "bad_signature", "replayed", "stale_stream")


class SigningKeyError(FleetError):
    """A signing key file is missing, unsafe or malformed (one line naming the file and the fix)."""

    exit_code = 2

    def __init__(self, path: str | Path, problem: str) -> None:
        self.path = str(path)
        self.problem = problem
        super().__init__(f"signing key file {self.path} {problem}")


def load_signing_key(path: str | Path) -> bytes:
    """Read a 32-byte signing key from a file of 64 hex characters (one trailing newline allowed).

    Raises
    ------
    SigningKeyError
        If the file is missing or unreadable, readable by group or others
        (``mode & 0o077``), or does not hold exactly 64 hex characters.
    """
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        raise SigningKeyError(path, "does not exist; check the path") from None
    except OSError as exc:
        raise SigningKeyError(path, f"cannot be read ({exc.strerror})") from None
    try:
        # The mode of the file opened, not of whatever the path names a moment later.
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise SigningKeyError(path, "is not a regular file; give the path of the key file")
        if info.st_mode & 0o077:
            mode = stat.S_IMODE(info.st_mode)
            raise SigningKeyError(
                path, f"is readable by group or others (mode {mode:04o}); run `chmod 600 {path}`"
            )
        raw = os.read(fd, _KEY_FILE_LIMIT)
    finally:
        os.close(fd)
    text = raw.removesuffix(b"\n").removesuffix(b"\r")
    if len(text) != 2 * KEY_BYTES:
        raise SigningKeyError(
            path,
            f"must hold 64 hex characters (a 32-byte key), found {len(text)} characters; "
            "write the key as one line of hex",
        )
    bad = next((i for i, c in enumerate(text) if chr(c) not in "0123456789abcdefABCDEF"), None)
    if bad is not None:
        raise SigningKeyError(
            path,
            f"has a character that is not hex at position {bad + 1}; the key is 64 characters "
            "from 0-9 and a-f",
        )
    return bytes.fromhex(text.decode("ascii"))


def create_key_file(path: str | Path) -> bytes:
    """Write a fresh random key to a new file ``path`` created with mode 0600; return the key.

    Raises
    ------
    FileExistsError
        If ``path`` exists (a key is never overwritten).
    """
    key = secrets.token_bytes(KEY_BYTES)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(key.hex() + "\n")
    return key


def timestamp_of(unix_seconds: float) -> int:
    """The signing timestamp of a Unix time: 10 us units since 2015-01-01 00:00 UTC (>= 0)."""
    return min(MAX_TIMESTAMP, max(0, int((unix_seconds - EPOCH_2015) * TICKS_PER_SECOND)))


def signature(key: bytes, signed: bytes) -> bytes:
    """The 6-byte signature of ``signed`` (frame through the timestamp) under ``key``."""
    return hashlib.sha256(key + signed).digest()[:6]


def _check_key(key: object) -> bytes:
    if not isinstance(key, bytes) or len(key) != KEY_BYTES:
        raise ProtocolViolation(f"a signing key is {KEY_BYTES} bytes, got {key!r:.20}")
    return key


@dataclass
class SigningStats:
    """Counters of one signing side.

    Attributes
    ----------
    signed : int
        Frames signed and sent.
    accepted : int
        Frames whose signature and timestamp were accepted.
    drops : dict[str, int]
        Frames dropped, per reason of :data:`SIGNING_DROP_REASONS`.
    """

    signed: int = 0
    accepted: int = 0
    drops: dict[str, int] = field(default_factory=lambda: dict.fromkeys(SIGNING_DROP_REASONS, 0))

    @property
    def dropped(self) -> int:
        """All frames dropped, whatever the reason."""
        return sum(self.drops.values())


class MessageSigning:
    """The signing state of one side (a fleet link or a simulator): key, local timestamp, counters.

    The local timestamp is the later of the wall clock and one tick after the last timestamp
    sent or accepted, so it is strictly increasing on every link of this side. Replay
    protection is per receiving link (:meth:`link`), so that frames reordered between two
    sockets are not taken for replays.

    Parameters
    ----------
    key : bytes
        The 32-byte secret key.
    wall_clock : callable
        Unix time in seconds (``time.time`` in production).
    """

    def __init__(self, key: bytes, wall_clock: Callable[[], float]) -> None:
        self._key = _check_key(key)
        self._wall_clock = wall_clock
        self._timestamp = 0
        self.stats = SigningStats()

    @property
    def key(self) -> bytes:
        """The secret key (for the encoder that signs with it)."""
        return self._key

    @property
    def timestamp(self) -> int:
        """The local timestamp now (10 us units since 2015), without advancing it."""
        return max(self._timestamp, timestamp_of(self._wall_clock()))

    def next_timestamp(self) -> int:
        """Advance the local timestamp and return it (strictly greater than any before)."""
        self._timestamp = max(self._timestamp + 1, timestamp_of(self._wall_clock()))
        return self._timestamp

    def observe(self, timestamp: int) -> None:
        """Never fall behind an accepted ``timestamp``."""
        self._timestamp = max(self._timestamp, timestamp)

    def link(self, link_id: int) -> LinkSigning:
        """The signer and verifier of one link of this side, sending with ``link_id`` (0..255)."""
        return LinkSigning(self, link_id)

    def matches(self, frame: bytes) -> bool:
        """True if the last 6 bytes of a signed ``frame`` are its signature under our key."""
        return hmac.compare_digest(signature(self._key, frame[:-6]), frame[-6:])


class LinkSigning:
    """Signing and replay protection of one link: its link id and its streams' last timestamps.

    Create with :meth:`MessageSigning.link`. Only frames with a valid signature create or
    advance a stream, so forged frames cannot block a real stream with a future timestamp.
    """

    def __init__(self, signing: MessageSigning, link_id: int) -> None:
        if isinstance(link_id, bool) or not isinstance(link_id, int) or not 0 <= link_id <= 255:
            raise ProtocolViolation(f"a signing link id is in 0..255, got {link_id!r}")
        self.signing = signing
        self.link_id = link_id
        self._streams: dict[tuple[int, int, int], int] = {}

    def next_timestamp(self) -> int:
        """The timestamp of the next frame sent on this link (counted as signed)."""
        self.signing.stats.signed += 1
        return self.signing.next_timestamp()

    def check(self, frame: bytes) -> str | None:
        """Verify one received frame: None to accept it, else the reason it is dropped (counted)."""
        reason = self._verdict(frame)
        stats = self.signing.stats
        if reason is None:
            stats.accepted += 1
        else:
            stats.drops[reason] += 1
        return reason

    def _verdict(self, frame: bytes) -> str | None:
        if len(frame) < HEADER_V2 + 2 + SIGNATURE_BLOCK or frame[0] != MAGIC_V2:
            return "unsigned"
        if not frame[2] & IFLAG_SIGNED:
            return "unsigned"
        if not self.signing.matches(frame):
            return "bad_signature"
        stream = (frame[5], frame[6], frame[-13])  # system id, component id, link id
        timestamp = int.from_bytes(frame[-12:-6], "little")
        last = self._streams.get(stream)
        if last is not None:
            if timestamp <= last:
                return "replayed"
        elif timestamp + NEW_STREAM_WINDOW < self.signing.timestamp:
            return "stale_stream"
        self._streams[stream] = timestamp
        self.signing.observe(timestamp)
        return None
