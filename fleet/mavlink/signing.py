"""MAVLink 2 message signing: key files, signatures, 48-bit timestamps and replay protection.

A signed frame has incompat flag ``0x01`` and a 13-byte block after the CRC: link id (1 byte),
timestamp (6 bytes, little-endian, 10 us units since 2015-01-01 00:00 UTC) and signature (the
first 6 bytes of ``SHA-256(key + header + payload + CRC + link id + timestamp)``). A frame is
accepted if its signature matches and its timestamp is newer than the last accepted one of its
(system id, component id, link id) stream; a stream never seen must be at most one minute behind
the receiver's own timestamp, which never falls behind the newest timestamp accepted.

The state that makes this work (the streams' last timestamps and the local timestamp) belongs
to one MAVLink *system*: every link of a vehicle shares one :class:`MessageSigning`, so a frame
obeyed on one socket is a replay on every other. A :class:`SigningStore` keeps it across
restarts, as the MAVLink signing spec asks (stored regularly and at exit; on start the local
timestamp is the later of the stored one and the clock): see :class:`MessageSigning` and
:mod:`ecfleet.fleet.mavlink.signing_state` for the file.

Frames are signed by the codec (byte for byte as pymavlink's packer signs them, tested) with the
key, the link id and the timestamp from here; they are verified here. Sans-I/O apart from reading
key files: the wall clock and the store are injected.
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
from typing import Protocol

from ecfleet.errors import InputError
from ecfleet.fleet.mavlink.errors import FleetError, ProtocolViolation

__all__ = [
    "EPOCH_2015",
    "KEY_BYTES",
    "NEW_STREAM_WINDOW",
    "RESERVATION",
    "SIGNING_DROP_REASONS",
    "LinkSigning",
    "MessageSigning",
    "SigningKeyError",
    "SigningSnapshot",
    "SigningStats",
    "SigningStore",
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
# A stored state covers every timestamp up to the local one plus this: the store is written
# again only once the local timestamp passes it (at most every 2 s of signing time per system).
RESERVATION = 2 * TICKS_PER_SECOND
_KEY_FILE_LIMIT = 4096  # bytes read from a key file: a key is 64 characters

#: Why a frame is dropped on a signed link: ``unsigned`` (no signature, or MAVLink 1),
#: ``bad_signature`` (wrong key or altered bytes), ``replayed`` (timestamp not newer than the
#: last one accepted on its stream, or than what a store says was accepted before a restart),
#: ``stale_stream`` (a new stream over a minute behind us).
SIGNING_DROP_REASONS = ("unsigned", "bad_signature", "replayed", "stale_stream")


class SigningKeyError(FleetError, InputError):
    """A signing key file is missing, unsafe or malformed (one line naming the file and the fix)."""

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
        if info.st_size > _KEY_FILE_LIMIT:  # not a key file: say how big, read none of it
            raise SigningKeyError(
                path,
                f"is {info.st_size} bytes; a key file holds 64 hex characters (a 32-byte key) "
                "on one line: check the path",
            )
        raw = os.read(fd, _KEY_FILE_LIMIT + 1)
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


@dataclass(frozen=True)
class SigningSnapshot:
    """The signing state of one system as a store keeps it.

    Attributes
    ----------
    timestamp : int
        Clean: the local timestamp at exit. Otherwise a reservation: no frame stamped later
        than this was sent or accepted before the next snapshot is stored.
    floor : int
        Frames stamped at or before this are refused on every stream (0: none).
    streams : dict[tuple[int, int, int], int]
        Last accepted timestamp per (system id, component id, link id) stream (clean only).
    clean : bool
        Written at a clean exit (exact) rather than while running (a reservation).
    """

    timestamp: int
    floor: int = 0
    streams: dict[tuple[int, int, int], int] = field(default_factory=dict)
    clean: bool = False


class SigningStore(Protocol):
    """Where one system's :class:`SigningSnapshot` survives a restart (a file in production)."""

    def load(self) -> SigningSnapshot | None:
        """The stored state; None if there is none."""
        ...

    def save(self, snapshot: SigningSnapshot) -> None:
        """Store ``snapshot`` (atomically: a crash leaves the previous or the new one)."""
        ...


class MessageSigning:
    """The signing state of one MAVLink system: key, local timestamp, replay table, counters.

    Every link of the system (:meth:`link`) shares the replay table, so a frame accepted on one
    socket is refused as replayed on every other. The local timestamp is the later of the wall
    clock and one tick after the last timestamp sent or accepted, so it is strictly increasing
    on every link of this system.

    With a ``store`` the state survives restarts. On start the stored state is read: after a
    clean exit the replay table and the local timestamp are restored exactly (the local
    timestamp is then the later of the stored one and the clock); after a crash, every frame
    stamped at or before the stored reservation is refused. While running, the store is written
    whenever the local timestamp (which follows every timestamp sent or accepted) passes the
    reservation, before the frame is sent or accepted, with a new reservation
    :data:`RESERVATION` ahead; :meth:`close` writes the exact state.

    Parameters
    ----------
    key : bytes
        The 32-byte secret key.
    wall_clock : callable
        Unix time in seconds (``time.time`` in production).
    stats : SigningStats, optional
        Counters to add to (several systems, e.g. a simulator's vehicles, may share them).
    store : SigningStore, optional
        Keeps the state across restarts (read now, written as described); default none.
    """

    def __init__(
        self,
        key: bytes,
        wall_clock: Callable[[], float],
        *,
        stats: SigningStats | None = None,
        store: SigningStore | None = None,
    ) -> None:
        self._key = _check_key(key)
        self._wall_clock = wall_clock
        self._timestamp = 0
        self._floor = 0
        self._streams: dict[tuple[int, int, int], int] = {}
        self.stats = stats if stats is not None else SigningStats()
        self._store = store
        self._reserved = 0
        if store is not None:
            self.restore(store.load())
            self._reserve()

    @property
    def key(self) -> bytes:
        """The secret key (for the encoder that signs with it)."""
        return self._key

    @property
    def timestamp(self) -> int:
        """The local timestamp now (10 us units since 2015), without advancing it."""
        return max(self._timestamp, timestamp_of(self._wall_clock()))

    @property
    def floor(self) -> int:
        """Frames stamped at or before this are refused on every stream (0: none)."""
        return self._floor

    def next_timestamp(self) -> int:
        """Advance the local timestamp and return it (strictly greater than any before)."""
        self._timestamp = max(self._timestamp + 1, timestamp_of(self._wall_clock()))
        if self._timestamp > self._reserved:
            self._reserve()
        return self._timestamp

    def observe(self, timestamp: int) -> None:
        """Never fall behind an accepted ``timestamp``."""
        self._timestamp = max(self._timestamp, timestamp)
        if self._timestamp > self._reserved:
            self._reserve()

    def link(self, link_id: int) -> LinkSigning:
        """The signer and verifier of one link of this system, sending with ``link_id`` (0..255)."""
        return LinkSigning(self, link_id)

    def matches(self, frame: bytes) -> bool:
        """True if the last 6 bytes of a signed ``frame`` are its signature under our key."""
        return hmac.compare_digest(signature(self._key, frame[:-6]), frame[-6:])

    def verdict(self, frame: bytes) -> str | None:
        """Check a frame's signature and freshness: None (accepted, recorded) or why it is refused."""
        if len(frame) < HEADER_V2 + 2 + SIGNATURE_BLOCK or frame[0] != MAGIC_V2:
            return "unsigned"
        if not frame[2] & IFLAG_SIGNED:
            return "unsigned"
        if not self.matches(frame):
            return "bad_signature"
        stream = (frame[5], frame[6], frame[-13])  # system id, component id, link id
        timestamp = int.from_bytes(frame[-12:-6], "little")
        last = self._streams.get(stream)
        if timestamp <= self._floor:
            return "replayed"
        if last is not None:
            if timestamp <= last:
                return "replayed"
        elif timestamp + NEW_STREAM_WINDOW < self.timestamp:
            return "stale_stream"
        self._streams[stream] = timestamp
        self.observe(timestamp)  # stored before the frame is obeyed, when past the reservation
        return None

    # ------------------------------------------------------------- persistence
    def snapshot(self, clean: bool) -> SigningSnapshot:
        """The state to store: exact (``clean``, at exit) or the current reservation."""
        now = self.timestamp
        # A stream over a minute behind us is refused as stale when new: it need not be kept.
        streams = {s: t for s, t in self._streams.items() if t + NEW_STREAM_WINDOW >= now}
        floor = self._floor if self._floor + NEW_STREAM_WINDOW >= now else 0
        if clean:
            return SigningSnapshot(now, floor, streams, clean=True)
        return SigningSnapshot(self._reserved, floor)

    def restore(self, snapshot: SigningSnapshot | None) -> None:
        """Take over a stored state (see the class docstring); None leaves a fresh state."""
        if snapshot is None:
            return
        self._timestamp = max(self._timestamp, snapshot.timestamp)
        if snapshot.clean:
            self._streams = dict(snapshot.streams)
            self._floor = max(self._floor, snapshot.floor)
        else:  # whatever was accepted after the last store is stamped at most its reservation
            self._floor = max(self._floor, snapshot.floor, snapshot.timestamp)

    def _reserve(self) -> None:
        self._reserved = self.timestamp + RESERVATION
        if self._store is not None:
            self._store.save(self.snapshot(clean=False))

    def close(self) -> None:
        """Store the exact state (a clean exit) and stop storing; harmless without a store."""
        store, self._store = self._store, None
        if store is not None:
            store.save(self.snapshot(clean=True))


class LinkSigning:
    """Signing and replay protection of one link of a system: its link id, the system's state.

    Create with :meth:`MessageSigning.link`. Only frames with a valid signature create or
    advance a stream, so forged frames cannot block a real stream with a future timestamp;
    the streams are the system's, shared by all its links.
    """

    def __init__(self, signing: MessageSigning, link_id: int) -> None:
        if isinstance(link_id, bool) or not isinstance(link_id, int) or not 0 <= link_id <= 255:
            raise ProtocolViolation(f"a signing link id is in 0..255, got {link_id!r}")
        self.signing = signing
        self.link_id = link_id

    def next_timestamp(self) -> int:
        """The timestamp of the next frame sent on this link (counted as signed)."""
        self.signing.stats.signed += 1
        return self.signing.next_timestamp()

    def check(self, frame: bytes) -> str | None:
        """Verify one received frame: None to accept it, else the reason it is dropped (counted)."""
        reason = self.signing.verdict(frame)
        stats = self.signing.stats
        if reason is None:
            stats.accepted += 1
        else:
            stats.drops[reason] += 1
        return reason
