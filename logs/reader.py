"""Open a finished mission log safely: one clear error for missing, empty, truncated or foreign files."""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from mcap.reader import SeekingReader, make_reader
from mcap.records import Channel, Schema

from ecfleet.logs.errors import LogFileError, LogUsageError

MAGIC = b"\x89MCAP0\r\n"


@dataclass(frozen=True, slots=True)
class LogMessage:
    """One decoded message.

    Attributes
    ----------
    topic : str
    log_time, publish_time : int
        Nanoseconds (Unix epoch).
    sequence : int
        Per-channel counter (1, 2, ...).
    data : dict
        The decoded JSON payload.
    """

    topic: str
    log_time: int
    publish_time: int
    sequence: int
    data: dict[str, Any]


def check_magic(path: Path) -> None:
    """Raise :class:`LogFileError` unless ``path`` is a non-empty file starting with the MCAP magic."""
    if not path.exists():
        raise LogFileError(path, "no such file")
    if not path.is_file():
        raise LogFileError(path, "not a regular file")
    size = path.stat().st_size
    if size == 0:
        raise LogFileError(path, "empty file")
    with path.open("rb") as f:
        head = f.read(len(MAGIC))
    if head != MAGIC:
        raise LogFileError(path, "not an MCAP file (bad magic)")


class MissionLogReader:
    """Read a complete (finished) mission log.

    Parameters
    ----------
    path : str or Path

    Raises
    ------
    LogFileError
        For a missing, empty, non-MCAP, truncated or unfinished file (then it suggests
        ``ecfleet log recover``).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        check_magic(self.path)
        self._file: BinaryIO = self.path.open("rb")
        try:
            self._reader: SeekingReader = make_reader(self._file)  # type: ignore[assignment]
            summary = self._reader.get_summary()
        except Exception as exc:  # the mcap reader raises McapError, struct.error, zstd errors, ...
            self._file.close()
            raise LogFileError(
                self.path,
                f"truncated or unfinished MCAP ({type(exc).__name__}); "
                f"salvage it with `ecfleet log recover {self.path}`",
            ) from None
        if summary is None or summary.statistics is None:
            self._file.close()
            raise LogFileError(
                self.path, "MCAP file has no summary; salvage it with `ecfleet log recover`"
            )
        self.summary = summary
        self._metadata: dict[str, dict[str, str]] | None = None

    def __enter__(self) -> MissionLogReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the file."""
        self._file.close()

    # ---------------------------------------------------------------- summary data
    @property
    def channels(self) -> dict[int, Channel]:
        """Channel id -> Channel."""
        return self.summary.channels

    @property
    def schemas(self) -> dict[int, Schema]:
        """Schema id -> Schema."""
        return self.summary.schemas

    @property
    def topics(self) -> list[str]:
        """All topics, sorted."""
        return sorted(c.topic for c in self.channels.values())

    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records by name (the last one wins)."""
        if self._metadata is None:
            try:
                self._metadata = {m.name: dict(m.metadata) for m in self._reader.iter_metadata()}
            except Exception as exc:
                raise LogFileError(
                    self.path, f"unreadable metadata ({type(exc).__name__}: {exc})"
                ) from None
        return self._metadata

    def _json_metadata(self, name: str) -> dict[str, Any] | None:
        record = self.metadata().get(name)
        if record is None or "json" not in record:
            return None
        try:
            return json.loads(record["json"])
        except ValueError:
            raise LogFileError(self.path, f"metadata '{name}' is not valid JSON") from None

    def config(self) -> dict[str, Any] | None:
        """The mission configuration the log was written with, or None."""
        return self._json_metadata("config")

    def final_summary(self) -> dict[str, Any] | None:
        """The metadata ``summary`` (final metrics), or None if the run never wrote it."""
        return self._json_metadata("summary")

    @property
    def start_time_ns(self) -> int:
        """Controller time 0 in Unix ns (from metadata ``log``; else the first message time)."""
        record = self.metadata().get("log", {})
        if "start_time_ns" in record:
            return int(record["start_time_ns"])
        return int(self.summary.statistics.message_start_time)

    def seconds(self, ns: int) -> float:
        """Controller time (s) of a log time in ns."""
        return (ns - self.start_time_ns) / 1e9

    # ---------------------------------------------------------------- messages
    def require_topic(self, topic: str) -> None:
        """Raise :class:`LogUsageError` unless the log has ``topic``."""
        if topic not in self.topics:
            raise LogUsageError(
                f"{self.path}: no topic {topic!r}; topics: {', '.join(self.topics) or 'none'}"
            )

    def messages(
        self, topics: str | list[str] | None = None, log_time_order: bool = True
    ) -> Iterator[LogMessage]:
        """Decoded messages of ``topics`` (all when None)."""
        try:
            for _, channel, message in self._reader.iter_messages(
                topics=topics, log_time_order=log_time_order
            ):
                yield LogMessage(
                    channel.topic,
                    message.log_time,
                    message.publish_time,
                    message.sequence,
                    json.loads(message.data),
                )
        except LogFileError:
            raise
        except Exception as exc:
            raise LogFileError(self.path, f"corrupt data ({type(exc).__name__}: {exc})") from None
