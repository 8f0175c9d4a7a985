"""Signing state that survives a restart: one small JSON file per signing key and system id.

The MAVLink signing spec asks a system to store its timestamp in non-volatile storage
regularly and at exit, and to start from the later of the stored timestamp and its clock.
:class:`SigningStateFile` is that storage for :class:`~ecfleet.fleet.mavlink.signing.MessageSigning`:
``DIR/<fingerprint>-<system id>.json``, where the fingerprint is a hash of the key (the key is
never written). Files are replaced atomically (a crash leaves the old or the new one, whole)
and created with mode 0600 in a folder of mode 0700. A file that cannot be read is taken as a
crash at the moment it was read: every frame stamped before then is refused. A file that
cannot be written is logged (at most once a minute) and the system carries on: its replay
protection across the next restart is then only the spec's one-minute window.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from pathlib import Path
from typing import Any

from ecfleet.errors import InputError
from ecfleet.fleet.mavlink.errors import FleetError
from ecfleet.fleet.mavlink.signing import MAX_TIMESTAMP, SigningSnapshot, timestamp_of

__all__ = ["SigningStateError", "SigningStateFile", "key_fingerprint"]

log = logging.getLogger(__name__)

_VERSION = 1
WRITE_WARNING_INTERVAL = 60.0  # real seconds between two warnings about a file not written


class SigningStateError(FleetError, InputError):
    """The folder of the signing state cannot be used (one line naming it and the fix)."""

    def __init__(self, path: str | Path, problem: str) -> None:
        self.path = str(path)
        self.problem = problem
        super().__init__(f"signing state folder {self.path} {problem}")


def key_fingerprint(key: bytes) -> str:
    """16 hex characters naming a key's state files (a hash: the key cannot be recovered)."""
    return hashlib.sha256(b"ecfleet signing state\x00" + key).hexdigest()[:16]


def _timestamp(value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_TIMESTAMP:
        raise ValueError(f"not a 48-bit timestamp: {value!r:.40}")
    return value


def _byte(value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 255:
        raise ValueError(f"not a byte: {value!r:.40}")
    return value


def _decode(data: Any) -> SigningSnapshot:
    if not isinstance(data, dict) or data.get("version") != _VERSION:
        raise ValueError("not a version-1 signing state")
    streams = {}
    for row in data["streams"]:
        system, component, link, last = row
        streams[_byte(system), _byte(component), _byte(link)] = _timestamp(last)
    clean = data["clean"]
    if not isinstance(clean, bool):
        raise ValueError("'clean' is not a boolean")
    return SigningSnapshot(_timestamp(data["timestamp"]), _timestamp(data["floor"]), streams, clean)


class SigningStateFile:
    """The :class:`~ecfleet.fleet.mavlink.signing.SigningStore` of one system in ``directory``.

    Parameters
    ----------
    directory : Path
        Folder of the state files (created with mode 0700 if missing).
    key : bytes
        The signing key (only its fingerprint names the file).
    system_id : int
        The system whose state this is.

    Raises
    ------
    SigningStateError
        If the folder cannot be created or written.
    """

    def __init__(self, directory: str | Path, key: bytes, system_id: int) -> None:
        self.directory = Path(directory)
        self.path = self.directory / f"{key_fingerprint(key)}-{system_id}.json"
        self.damaged: str | None = None  # why the stored file could not be read, if it could not
        self.write_failures = 0
        self._warned = -float("inf")
        try:
            self.directory.mkdir(mode=0o700, parents=True, exist_ok=True)
        except OSError as exc:
            raise SigningStateError(
                self.directory,
                f"cannot be created ({exc.strerror}); choose another with --signing-state DIR",
            ) from None
        if not os.access(self.directory, os.W_OK | os.X_OK):
            raise SigningStateError(
                self.directory, "is not writable; choose another with --signing-state DIR"
            )

    def load(self) -> SigningSnapshot | None:
        """The stored state; None if there is none.

        A file that cannot be read gives the state of a crash now (:attr:`damaged` says why).
        """
        try:
            with open(self.path, "rb") as f:
                raw = f.read(1 << 20)
        except FileNotFoundError:
            return None
        except OSError as exc:
            self.damaged = f"cannot be read ({exc.strerror})"
        else:
            try:
                return _decode(json.loads(raw))
            except (ValueError, KeyError, TypeError) as exc:  # JSONDecodeError is a ValueError
                self.damaged = f"is damaged ({exc})"
        log.warning(
            "signing state %s %s: refusing every frame stamped before now", self.path, self.damaged
        )
        return SigningSnapshot(timestamp_of(time.time()))

    def save(self, snapshot: SigningSnapshot) -> None:
        """Replace the file with ``snapshot`` (write a temporary file, then rename it over)."""
        data = {
            "version": _VERSION,
            "timestamp": snapshot.timestamp,
            "floor": snapshot.floor,
            "clean": snapshot.clean,
            "streams": [[*stream, last] for stream, last in sorted(snapshot.streams.items())],
        }
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            with os.fdopen(fd, "w") as f:
                json.dump(data, f)
            os.replace(tmp, self.path)
        except (
            OSError
        ) as exc:  # a full disk must not stop the vehicle; say so, at most once a minute
            self.write_failures += 1
            now = time.monotonic()
            if now - self._warned >= WRITE_WARNING_INTERVAL:
                self._warned = now
                log.warning(
                    "signing state %s cannot be written (%s): after a restart, frames of the "
                    "last minute may be accepted again",
                    self.path,
                    exc.strerror,
                )
