"""Structural check (doctor) of MCAP files, complete or cut short by a crash; the record stream both
doctor and recover (:mod:`ecfleet.logs.recover`) read, zero-filled tails skipped."""

from __future__ import annotations

import io
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Message,
    Metadata,
    Schema,
    Statistics,
)
from mcap.stream_reader import StreamReader, breakup_chunk

from ecfleet.logs import metadata as md
from ecfleet.logs import topics as tp
from ecfleet.logs.reader import MAGIC, check_magic, loads
from ecfleet.logs.schemas import MESSAGE_ENCODING, SCHEMA_ENCODING, validate

_MAX_SCHEMA_PROBLEMS = 20
ZERO_BLOCK = 1 << 20  # bytes read per step when looking for the end of a zero-filled tail
_ZEROS = bytes(ZERO_BLOCK)
ZERO_SLACK = 4096  # zeros kept after the last non-zero byte (a record may end in zero bytes)


@dataclass
class DoctorReport:
    """Result of :func:`doctor`: ``problems`` make the file fail, ``warnings`` do not."""

    path: str
    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    messages: int = 0
    chunks: int = 0

    @property
    def ok(self) -> bool:
        """True when no problem was found."""
        return not self.problems

    def as_dict(self) -> dict[str, object]:
        """JSON-able form."""
        return {
            "path": self.path,
            "ok": self.ok,
            "messages": self.messages,
            "chunks": self.chunks,
            "problems": self.problems,
            "warnings": self.warnings,
        }


@dataclass
class _Scan:
    """What one linear pass over a file found."""

    stats: Statistics | None = None
    counts: Counter[int] = field(default_factory=Counter)
    start: int = -1
    end: int = -1
    chunk_indexes: int = 0
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    backwards: dict[str, list[int]] = field(default_factory=dict)  # topic -> sequences
    latest: dict[int, int] = field(default_factory=dict)  # channel -> latest log_time so far
    data_end: bool = False
    footer: bool = False


def zero_tail(path: Path) -> int:
    """Offset just past the last non-zero byte of ``path`` (its size if it does not end in zeros).

    Reads backwards in blocks of :data:`ZERO_BLOCK` bytes, so a crash that left the file
    extended with zeros costs one linear read of the tail, not a record per 9 zero bytes.
    """
    with path.open("rb") as f:
        end = f.seek(0, 2)
        while end > 0:
            start = max(0, end - ZERO_BLOCK)
            f.seek(start)
            block = f.read(end - start)
            if block != _ZEROS[: len(block)]:  # a memcmp; the rare mixed block is searched
                return start + int(np.flatnonzero(np.frombuffer(block, dtype=np.uint8))[-1]) + 1
            end = start
    return 0


class _Prefix(io.RawIOBase):
    """The first ``limit`` bytes of an open binary file, as a raw stream."""

    def __init__(self, f: BinaryIO, limit: int) -> None:
        super().__init__()
        self._f, self._left = f, limit

    def readable(self) -> bool:
        return True

    def readinto(self, buffer: Any) -> int:
        view = memoryview(buffer).cast("B")
        data = self._f.read(min(len(view), self._left))
        view[: len(data)] = data
        self._left -= len(data)
        return len(data)


@contextmanager
def _records(path: Path, emit_chunks: bool) -> Iterator[tuple[StreamReader, int | None]]:
    """A CRC-checking stream reader of ``path`` and the offset of its zero-filled tail (or None).

    The reader stops :data:`ZERO_SLACK` bytes into a zero tail longer than that (a record of
    the data may end in a few zero bytes); no record may be longer than the file.
    """
    size = path.stat().st_size
    end = zero_tail(path)
    limit = min(size, end + ZERO_SLACK)
    with path.open("rb") as f:
        reader = StreamReader(
            _Prefix(f, limit),
            validate_crcs=True,
            emit_chunks=emit_chunks,
            record_size_limit=max(size, 1),
        )
        yield reader, (end if limit < size else None)


def _describe(exc: Exception) -> str:
    """``Type: message`` of an exception, or ``Type`` alone when it has no message (one line)."""
    text = " ".join(str(exc).split())[:200]
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _tail_note(path: Path, tail: int | None) -> str:
    size = path.stat().st_size
    return "" if tail is None else f"the last {size - tail} bytes are zeros (from offset {tail})"


def _scan(path: Path, report: DoctorReport) -> _Scan:
    """Linear pass with CRC checks: records, counts, statistics, metadata and out-of-order times."""
    scan = _Scan()
    parsed: dict[int, Any] = {}
    budget = [_MAX_SCHEMA_PROBLEMS]
    with _records(path, emit_chunks=True) as (stream, tail):
        try:
            for rec in stream.records:
                if isinstance(rec, Chunk):
                    report.chunks += 1
                    records = breakup_chunk(rec, validate_crc=True)
                else:
                    records = [rec]
                for r in records:
                    _visit(r, scan, parsed, report, budget)
        except (
            Exception
        ) as exc:  # truncation or corruption: EndOfFile, struct.error, CRC, zstd errors
            report.problems.append(
                f"file cut short or corrupt after {sum(scan.counts.values())} messages: "
                f"{_describe(exc)}"
            )
        if tail is not None:
            report.problems.append(f"zero-filled tail: {_tail_note(path, tail)}")
    if not scan.data_end:
        report.problems.append("no DataEnd record")
    if not scan.footer:
        report.problems.append("no Footer record (unfinished file; try `ecfleet log recover`)")
    report.messages = sum(scan.counts.values())
    return scan


def _visit(
    r: Any, scan: _Scan, parsed: dict[int, Any], report: DoctorReport, budget: list[int]
) -> None:
    """Account for one record of the scan."""
    if isinstance(r, Schema):
        scan.schemas[r.id] = r
        if r.encoding == SCHEMA_ENCODING:
            try:
                parsed[r.id] = loads(r.data)
            except ValueError:
                report.problems.append(f"schema {r.id} ({r.name[:40]}): data is not valid JSON")
    elif isinstance(r, Channel):
        scan.channels[r.id] = r
        if r.schema_id == 0:
            report.problems.append(f"channel {r.topic}: no schema (schema id 0)")
        elif r.schema_id not in scan.schemas:
            report.problems.append(f"channel {r.topic}: references unknown schema {r.schema_id}")
    elif isinstance(r, Message):
        _visit_message(r, scan, parsed, report, budget)
    elif isinstance(r, Metadata):
        scan.metadata[r.name] = dict(r.metadata)
    elif isinstance(r, ChunkIndex):
        scan.chunk_indexes += 1
    elif isinstance(r, Statistics):
        scan.stats = r
    elif isinstance(r, DataEnd):
        scan.data_end = True
    elif isinstance(r, Footer):
        scan.footer = True


def _visit_message(
    r: Message, scan: _Scan, parsed: dict[int, Any], report: DoctorReport, budget: list[int]
) -> None:
    ch = scan.channels.get(r.channel_id)
    if ch is None:
        report.problems.append(f"message on channel {r.channel_id} before its channel record")
        return
    scan.counts[r.channel_id] += 1
    scan.start = r.log_time if scan.start < 0 else min(scan.start, r.log_time)
    scan.end = max(scan.end, r.log_time)
    latest = scan.latest.get(r.channel_id, r.log_time)
    if r.log_time < latest:
        scan.backwards.setdefault(ch.topic, []).append(r.sequence)
    scan.latest[r.channel_id] = max(r.log_time, latest)
    schema = parsed.get(ch.schema_id)
    if schema is not None and ch.message_encoding == MESSAGE_ENCODING and budget[0] > 0:
        issues = _check_payload(r.data, schema)
        for issue in issues[:3]:
            report.problems.append(f"channel {ch.topic} sequence {r.sequence}: {issue}")
        budget[0] -= bool(issues)


def _check_payload(data: bytes, schema: Any) -> list[str]:
    try:
        payload = loads(data)
    except ValueError:
        return ["payload is not valid JSON"]
    try:
        return validate(payload, schema)
    except RecursionError:
        return ["payload nested too deeply to check"]


def _check_statistics(scan: _Scan, report: DoctorReport) -> None:
    stats = scan.stats
    if stats is None:
        report.problems.append("no Statistics record in the summary")
        return
    if stats.message_count != report.messages:
        report.problems.append(
            f"statistics say {stats.message_count} messages, scan found {report.messages}"
        )
    if dict(stats.channel_message_counts) != {k: v for k, v in scan.counts.items() if v}:
        report.problems.append("statistics per-channel counts differ from the scan")
    if report.messages and (stats.message_start_time, stats.message_end_time) != (
        scan.start,
        scan.end,
    ):
        report.problems.append("statistics start/end times differ from the scan")
    if stats.chunk_count != report.chunks:
        report.problems.append(
            f"statistics say {stats.chunk_count} chunks, scan found {report.chunks}"
        )


def _check_mission_metadata(scan: _Scan, report: DoctorReport) -> None:
    """The ``log`` and ``config`` records, and (in a mission log) every mission topic's schema."""
    log = scan.metadata.get(md.LOG)
    if log is not None and (problem := md.start_time_problem(log)) is not None:
        report.problems.append(problem)
    config = scan.metadata.get(md.CONFIG)
    if config is None:
        report.warnings.append(
            "no 'config' metadata (not a mission log, or written by another tool)"
        )
    elif (problem := md.config_problem(config, log)) is not None:
        report.problems.append(problem)
    elif "sha256" not in config:
        report.warnings.append("the 'config' metadata has no checksum (a log of format version 1)")
    if not md.is_mission_log(log):
        return
    for ch in scan.channels.values():
        expected = tp.expected_schema(ch.topic)
        schema = scan.schemas.get(ch.schema_id)
        if expected is not None and (schema is None or schema.name != expected):
            got = schema.name[:40] if schema is not None else "none"
            report.problems.append(
                f"channel {ch.topic}: schema {got!r}, a mission log uses {expected!r}"
            )
        if ch.message_encoding != MESSAGE_ENCODING:
            report.problems.append(
                f"channel {ch.topic}: message encoding {ch.message_encoding[:40]!r}, "
                f"a mission log uses {MESSAGE_ENCODING!r}"
            )


def doctor(path: str | Path, strict_message_order: bool = False) -> DoctorReport:
    """Check the structure of an MCAP file.

    Checks: leading and trailing magic, chunk CRCs (``validate_crcs``), every channel has a
    known schema, no message before its channel, JSON payloads valid against their channel's
    schema, Statistics equal to a full scan, one chunk index per chunk, the mission metadata
    (``config`` present and matching its SHA-256, an integer ``start_time_ns``) and, in a
    mission log, the schema of every mission topic. A zero-filled tail (a crash after the
    file grew but before its data reached the disk) is reported, and read in linear time.
    A channel whose ``log_time`` decreases is a warning (MCAP allows it and readers sort by
    log time; a reading is logged at its receive time, which can precede a reading logged
    just before it), or a problem with ``strict_message_order``.
    """
    p = Path(path)
    check_magic(p)
    report = DoctorReport(str(p))
    with p.open("rb") as f:
        f.seek(-min(8, p.stat().st_size), 2)
        if f.read(8) != MAGIC:
            report.problems.append("no trailing magic (file truncated or unfinished)")
    scan = _scan(p, report)
    for topic, seqs in scan.backwards.items():
        line = f"channel {topic}: log_time goes backwards {len(seqs)} times (first at sequence {seqs[0]})"
        (report.problems if strict_message_order else report.warnings).append(line)
    _check_statistics(scan, report)
    if report.chunks and scan.chunk_indexes != report.chunks:
        report.warnings.append(f"{report.chunks} chunks but {scan.chunk_indexes} chunk indexes")
    _check_mission_metadata(scan, report)
    return report
