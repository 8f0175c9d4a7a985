"""Open a finished mission log safely: one clear error for missing, empty, truncated or foreign files."""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.reader import SeekingReader, make_reader
from mcap.records import Channel, Schema, Statistics

from ecfleet.logs import metadata as md
from ecfleet.logs import scenes as sc
from ecfleet.logs import topics as tp
from ecfleet.logs.errors import LogError, LogFileError, LogInputError, LogUsageError
from ecfleet.logs.framing import MAGIC
from ecfleet.logs.scan import Found, RecordScan
from ecfleet.logs.schemas import MESSAGE_ENCODING, SCHEMAS, validate


def _no_constant(name: str) -> float:
    raise ValueError(f"{name} is not JSON")


def _finite(text: str) -> float:
    value = float(text)
    if not np.isfinite(value):
        raise ValueError(f"{text[:20]} overflows a float")
    return value


def loads(data: bytes | str) -> Any:
    """Strict JSON: no NaN or Infinity (the writer never emits them), no overflowing numbers.

    Raises
    ------
    ValueError
        For invalid, non-UTF-8, non-finite or too deeply nested JSON.
    """
    try:
        return json.loads(data, parse_constant=_no_constant, parse_float=_finite)
    except RecursionError:
        raise ValueError("JSON nested too deeply") from None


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


NOT_MCAP = "not an MCAP file (neither the MCAP magic nor an MCAP record in it): check the path"


def check_file(path: Path) -> None:
    """Raise :class:`LogInputError` unless ``path`` is a readable, non-empty regular file."""
    if not path.exists():
        raise LogInputError(path, "no such file")
    if not path.is_file():
        raise LogInputError(path, "not a regular file")
    try:
        size = path.stat().st_size
        with path.open("rb"):
            pass
    except OSError as exc:
        raise LogInputError(path, f"cannot be read ({exc.strerror or exc})") from None
    if size == 0:
        raise LogInputError(path, "empty file")


def check_magic(path: Path) -> None:
    """Raise unless ``path`` is a non-empty file starting with the MCAP magic.

    Raises
    ------
    LogInputError
        Missing, unreadable, empty, or not MCAP at all (exit code 2).
    LogFileError
        An MCAP file whose leading magic is damaged: ``ecfleet log recover`` salvages it.
    """
    check_file(path)
    with path.open("rb") as f:
        head = f.read(len(MAGIC))
    if head == MAGIC:
        return
    with RecordScan(path) as scan:
        first = next((item for item in scan if isinstance(item, Found)), None)
    if first is None:
        raise LogInputError(path, NOT_MCAP)
    raise LogFileError(
        path,
        f"damaged MCAP file: no MCAP magic at the start (its records start at offset "
        f"{first.offset}); salvage it with `ecfleet log recover {path}`",
    )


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
        self.statistics: Statistics = summary.statistics
        self._metadata: dict[str, dict[str, str]] | None = None
        self._checked: set[int] = set()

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
            except Exception as exc:  # the mcap reader raises McapError, struct.error, ...
                raise LogFileError(
                    self.path, f"unreadable metadata ({type(exc).__name__}: {exc})"
                ) from None
        return self._metadata

    def _json_metadata(self, name: str) -> dict[str, Any] | None:
        record = self.metadata().get(name)
        if record is None or "json" not in record:
            return None
        try:
            value = loads(record["json"])
        except ValueError as exc:
            raise LogFileError(self.path, f"metadata '{name}' is not valid JSON ({exc})") from None
        if not isinstance(value, dict):
            raise LogFileError(
                self.path, f"metadata '{name}' must be a JSON object, got {type(value).__name__}"
            )
        return value

    def config(self) -> dict[str, Any] | None:
        """The mission configuration the log was written with, or None.

        Raises
        ------
        LogFileError
            If the ``config`` record fails its checksum (see :func:`metadata.config_problem`).
        """
        record = self.metadata().get(md.CONFIG)
        if record is None:
            return None
        problem = md.config_problem(record, self.metadata().get(md.LOG))
        if problem is not None:
            raise LogFileError(self.path, problem)
        return self._json_metadata(md.CONFIG)

    def final_summary(self) -> dict[str, Any] | None:
        """The metadata ``summary`` (final metrics), or None if the run never wrote it."""
        return self._json_metadata("summary")

    def autopilots(self) -> dict[int, str]:
        """Each vehicle's autopilot from the metadata ``autopilots`` (empty if the log has none)."""
        record = self.metadata().get("autopilots", {})
        return {int(v): name for v, name in record.items() if v.isdigit() and len(v) < 10}

    def writer_count(self, key: str) -> int | None:
        """An integer of the ``writer`` metadata (``dropped``, ``failed``), None if absent or not one."""
        value = self.metadata().get("writer", {}).get(key, "")
        return int(value) if value.isdigit() and len(value) < 20 else None

    @property
    def start_time_ns(self) -> int:
        """Controller time 0 in Unix ns (from metadata ``log``; else the first message time)."""
        record = self.metadata().get(md.LOG, {})
        problem = md.start_time_problem(record)
        if problem is not None:
            raise LogFileError(self.path, problem)
        if "start_time_ns" in record:
            return int(record["start_time_ns"])
        return int(self.statistics.message_start_time)

    def seconds(self, ns: int) -> float:
        """Controller time (s) of a log time in ns."""
        return (ns - self.start_time_ns) / 1e9

    # ---------------------------------------------------------------- messages
    def require_topic(self, topic: str) -> None:
        """Raise :class:`LogUsageError` unless the log has ``topic``."""
        if topic not in self.topics:
            raise LogUsageError(
                f"{self.path}: no topic {topic!r}; topics: {', '.join(self.topics[:20]) or 'none'}"
            )

    def _check_channel(self, channel: Channel, validated: bool) -> None:
        """Refuse a channel that is not JSON, or a mission topic under another schema."""
        if channel.id in self._checked:
            return
        if channel.message_encoding != MESSAGE_ENCODING:
            raise LogFileError(
                self.path,
                f"topic {channel.topic} has message encoding {channel.message_encoding[:40]!r}; "
                f"ecfleet reads {MESSAGE_ENCODING!r} mission logs only",
            )
        expected = tp.expected_schema(channel.topic)
        schema = self.schemas.get(channel.schema_id)
        if validated and expected is not None and (schema is None or schema.name != expected):
            got = schema.name[:40] if schema is not None else "none"
            raise LogFileError(
                self.path,
                f"topic {channel.topic} has schema {got!r}, a mission log uses {expected!r}",
            )
        self._checked.add(channel.id)

    def _decode(self, channel: Channel, data: bytes, sequence: int, validated: bool) -> dict:
        where = f"topic {channel.topic} message {sequence}"
        try:
            payload = loads(data)
        except ValueError as exc:
            raise LogFileError(self.path, f"{where}: payload is not valid JSON ({exc})") from None
        if not isinstance(payload, dict):
            raise LogFileError(
                self.path, f"{where}: payload must be a JSON object, got {type(payload).__name__}"
            )
        expected = tp.expected_schema(channel.topic) if validated else None
        if expected is not None:
            problems = validate(payload, SCHEMAS[expected])
            if problems:
                raise LogFileError(self.path, f"{where}: {problems[0][:200]}")
        return payload

    def messages(
        self,
        topics: str | list[str] | None = None,
        log_time_order: bool = True,
        validated: bool = True,
    ) -> Iterator[LogMessage]:
        """Decoded messages of ``topics`` (all when None).

        Every payload must be a JSON object; with ``validated``, a mission topic must use its
        schema and every payload must satisfy it, so callers may index the documented fields.

        Raises
        ------
        LogFileError
            One line naming the topic and message, for corrupt data or a foreign payload.
        """
        try:
            for _, channel, message in self._reader.iter_messages(
                topics=topics, log_time_order=log_time_order
            ):
                self._check_channel(channel, validated)
                yield LogMessage(
                    channel.topic,
                    message.log_time,
                    message.publish_time,
                    message.sequence,
                    self._decode(channel, message.data, message.sequence, validated),
                )
        except LogError:
            raise
        except Exception as exc:  # the mcap reader raises McapError, struct.error, zstd errors, ...
            raise LogFileError(self.path, f"corrupt data ({type(exc).__name__}: {exc})") from None

    def stamps(self, log_time_order: bool = False) -> Iterator[tuple[str, int, int]]:
        """``(topic, log_time, sequence)`` of every message, payloads not decoded."""
        try:
            for _, channel, message in self._reader.iter_messages(log_time_order=log_time_order):
                yield channel.topic, message.log_time, message.sequence
        except Exception as exc:  # the mcap reader raises McapError, struct.error, zstd errors, ...
            raise LogFileError(self.path, f"corrupt data ({type(exc).__name__}: {exc})") from None

    def grid(self, m: LogMessage) -> tuple[np.ndarray, np.ndarray]:
        """Mean and variance lattices (rows, cols) of an ``/ec/estimate`` message (see :func:`scenes.decode_grid`)."""
        try:
            return sc.decode_grid(m.data)
        except ValueError as exc:
            raise LogFileError(self.path, f"topic {m.topic} message {m.sequence}: {exc}") from None

    def cells(self, m: LogMessage) -> dict[int, np.ndarray]:
        """Voronoi cells of an ``/ec/partition`` message (see :func:`scenes.partition_cells`)."""
        try:
            return sc.partition_cells(m.data)
        except ValueError as exc:
            raise LogFileError(self.path, f"topic {m.topic} message {m.sequence}: {exc}") from None
