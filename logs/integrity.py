"""Structural check (doctor) of MCAP files, complete, cut short by a crash or damaged anywhere:
every record the resynchronising walk (:mod:`ecfleet.logs.scan`) finds, and every byte it skips."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.records import (
    Channel,
    Chunk,
    DataEnd,
    Footer,
    Header,
    Message,
    MessageIndex,
    Metadata,
    Schema,
    Statistics,
)

from ecfleet.logs import metadata as md
from ecfleet.logs import topics as tp
from ecfleet.logs.errors import LogInputError
from ecfleet.logs.index_check import Layout, check_indexes
from ecfleet.logs.reader import NOT_MCAP, check_file, loads
from ecfleet.logs.scan import SECOND_FILE, Found, RecordScan, Skipped
from ecfleet.logs.schemas import MESSAGE_ENCODING, SCHEMA_ENCODING, validate

_MAX_SCHEMA_PROBLEMS = 20
MAX_SKIPPED_LINES = 20  # damaged ranges listed one per line before the rest are summed up


@dataclass
class DoctorReport:
    """Result of :func:`doctor`: ``problems`` make the file fail, ``warnings`` do not."""

    path: str
    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    messages: int = 0
    chunks: int = 0
    skipped: list[Skipped] = field(default_factory=list)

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
            "skipped": [s.as_dict() for s in self.skipped],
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
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    fallback_schemas: dict[int, Schema] = field(default_factory=dict)  # from the summary
    fallback_channels: dict[int, Channel] = field(default_factory=dict)
    early: Counter[int] = field(default_factory=Counter)  # channel -> messages before its record
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    backwards: dict[str, list[int]] = field(default_factory=dict)  # topic -> sequences
    latest: dict[int, int] = field(default_factory=dict)  # channel -> latest log_time so far
    layout: Layout = field(default_factory=Layout)
    chunk_messages: dict[int, list[tuple[int, int]]] = field(default_factory=dict)  # last chunk's
    found: int = 0
    header: bool = False
    data_end: bool = False
    footer: bool = False
    last_end: int = 0  # end of the last intact record
    last_chunk: int = -1  # offset of the last intact chunk


def _scan(scan: RecordScan, report: DoctorReport) -> _Scan:
    """One linear pass: records, counts, statistics, metadata, layout, out-of-order times."""
    state = _Scan()
    state.fallback_schemas, state.fallback_channels = scan.summary_definitions()
    parsed: dict[int, Any] = {}
    budget = [_MAX_SCHEMA_PROBLEMS]
    for item in scan:
        if isinstance(item, Skipped):
            report.skipped.append(item)
            state.layout.skip(item)
            state.chunk_messages = {}  # Message Indexes after the damage are not the last chunk's
            continue
        state.found += 1
        state.last_end = item.end
        _visit_top(item, scan, state, parsed, report, budget)
    report.messages = sum(state.counts.values())
    return state


def _visit_top(
    item: Found,
    scan: RecordScan,
    state: _Scan,
    parsed: dict[int, Any],
    report: DoctorReport,
    budget: list[int],
) -> None:
    """Account for one record outside chunks (and for the records of a chunk)."""
    r = item.record
    state.layout.add(item, in_summary=state.data_end)
    if item.note:
        report.problems.append(f"{type(r).__name__} record at offset {item.offset}: {item.note}")
    if isinstance(r, Chunk):
        report.chunks += 1
        _check_chunk(item, state, report)
        for _, inner in item.contents:
            _visit(inner, state, parsed, report, budget)
        return
    if isinstance(r, MessageIndex):
        expected = state.chunk_messages.get(r.channel_id)
        if expected is not None and sorted(r.records) != expected:
            report.problems.append(
                f"the message index of channel {r.channel_id} after the chunk at offset "
                f"{state.last_chunk} does not match the chunk's messages"
            )
        return
    state.chunk_messages = {}
    if isinstance(r, Header):
        state.header = True
    elif isinstance(r, DataEnd):
        state.data_end = True
        if r.data_section_crc and scan.crc32(0, item.offset) != r.data_section_crc:
            report.problems.append(
                "the data section fails its CRC (DataEnd): a record was altered where no "
                "chunk CRC shows which"
            )
    elif isinstance(r, Footer):
        state.footer = True
    elif not state.data_end or not isinstance(r, (Schema, Channel)):  # summary copies: skip
        _visit(r, state, parsed, report, budget)


def _check_chunk(item: Found, state: _Scan, report: DoctorReport) -> None:
    """The chunk's times against its messages; remember its messages for its Message Indexes."""
    chunk = item.record
    assert isinstance(chunk, Chunk)
    messages = [(at, m) for at, m in item.contents if isinstance(m, Message)]
    per_channel: dict[int, list[tuple[int, int]]] = {}
    for at, m in messages:
        per_channel.setdefault(m.channel_id, []).append((m.log_time, at))
    state.chunk_messages = {c: sorted(v) for c, v in per_channel.items()}
    state.last_chunk = item.offset
    if messages:
        times = (min(m.log_time for _, m in messages), max(m.log_time for _, m in messages))
        if times != (chunk.message_start_time, chunk.message_end_time):
            report.problems.append(
                f"the chunk at offset {item.offset}: its message_start_time/end_time "
                f"differ from its messages' log times"
            )


def _visit(
    r: Any, state: _Scan, parsed: dict[int, Any], report: DoctorReport, budget: list[int]
) -> None:
    """Account for one data record (inside a chunk or outside), or a Statistics record."""
    if isinstance(r, Schema):
        state.schemas[r.id] = r
        _parse_schema(r, parsed, report)
    elif isinstance(r, Channel):
        state.channels[r.id] = r
        if r.schema_id == 0:
            report.problems.append(f"channel {r.topic}: no schema (schema id 0)")
        elif r.schema_id not in state.schemas:
            report.problems.append(f"channel {r.topic}: references unknown schema {r.schema_id}")
    elif isinstance(r, Message):
        _visit_message(r, state, parsed, report, budget)
    elif isinstance(r, Metadata):
        state.metadata[r.name] = dict(r.metadata)
    elif isinstance(r, Statistics):
        state.stats = r


def _parse_schema(r: Schema, parsed: dict[int, Any], report: DoctorReport) -> None:
    if r.encoding == SCHEMA_ENCODING and r.id not in parsed:
        try:
            parsed[r.id] = loads(r.data)
        except ValueError:
            report.problems.append(f"schema {r.id} ({r.name[:40]}): data is not valid JSON")


def _visit_message(
    r: Message, state: _Scan, parsed: dict[int, Any], report: DoctorReport, budget: list[int]
) -> None:
    ch = state.channels.get(r.channel_id)
    if ch is None:
        # Its Channel record was lost in damaged bytes, or never came first: counted, and
        # checked against the summary's copy of the channel if there is one.
        state.early[r.channel_id] += 1
        ch = state.fallback_channels.get(r.channel_id)
        if ch is None:
            return
        schema = state.fallback_schemas.get(ch.schema_id)
        if schema is not None and schema.id not in state.schemas:
            _parse_schema(schema, parsed, report)
    state.counts[r.channel_id] += 1
    state.start = r.log_time if state.start < 0 else min(state.start, r.log_time)
    state.end = max(state.end, r.log_time)
    latest = state.latest.get(r.channel_id, r.log_time)
    if r.log_time < latest:
        state.backwards.setdefault(ch.topic, []).append(r.sequence)
    state.latest[r.channel_id] = max(r.log_time, latest)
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


def _check_statistics(state: _Scan, report: DoctorReport) -> None:
    stats = state.stats
    if stats is None:
        report.problems.append("no Statistics record in the summary")
        return
    if stats.message_count != report.messages:
        report.problems.append(
            f"statistics say {stats.message_count} messages, scan found {report.messages}"
        )
    if dict(stats.channel_message_counts) != {k: v for k, v in state.counts.items() if v}:
        report.problems.append("statistics per-channel counts differ from the scan")
    if report.messages and (stats.message_start_time, stats.message_end_time) != (
        state.start,
        state.end,
    ):
        report.problems.append("statistics start/end times differ from the scan")
    if stats.chunk_count != report.chunks:
        report.problems.append(
            f"statistics say {stats.chunk_count} chunks, scan found {report.chunks}"
        )


def _check_mission_metadata(state: _Scan, report: DoctorReport) -> None:
    """The ``log`` and ``config`` records, and (in a mission log) every mission topic's schema."""
    log = state.metadata.get(md.LOG)
    if log is not None and (problem := md.start_time_problem(log)) is not None:
        report.problems.append(problem)
    config = state.metadata.get(md.CONFIG)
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
    for ch in state.channels.values():
        expected = tp.expected_schema(ch.topic)
        schema = state.schemas.get(ch.schema_id)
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


def _check_structure(scan: RecordScan, state: _Scan, report: DoctorReport) -> None:
    """Damaged ranges, a file cut short, magic, Header, DataEnd and Footer, orphan messages."""
    lines = [_skipped_problem(s) for s in report.skipped]
    report.problems += lines[:MAX_SKIPPED_LINES]
    if len(lines) > MAX_SKIPPED_LINES:
        rest = report.skipped[MAX_SKIPPED_LINES:]
        report.problems.append(
            f"... and {len(rest)} more damaged ranges ({sum(s.size for s in rest)} bytes)"
        )
    if not scan.ends_with_magic and not state.footer:
        report.problems.append(
            f"file cut short: it ends at offset {scan.size} with no Footer and no trailing "
            f"magic (the last intact record ends at {state.last_end}); `ecfleet log recover` "
            "salvages every intact record"
        )
    else:
        if not state.data_end:
            report.problems.append("no DataEnd record")
        if not state.footer:
            report.problems.append("no Footer record")
    if not state.header:
        report.problems.append("no Header record")
    if scan.tail is not None:
        report.problems.append(
            f"zero-filled tail: the last {scan.size - scan.tail} bytes are zeros "
            f"(from offset {scan.tail})"
        )
    for channel, n in sorted(state.early.items()):
        known = "" if channel in state.fallback_channels else ", not even in the summary"
        lost = " (lost in the damaged bytes?)" if report.skipped else ""
        report.problems.append(
            f"{n} messages on channel {channel} before its Channel record{lost}{known}"
        )


def _skipped_problem(s: Skipped) -> str:
    if s.reason == SECOND_FILE:
        return (
            f"two logs concatenated: a second MCAP file starts at offset {s.start} "
            f"({s.size} bytes); keep the first with `head -c {s.start}`"
        )
    return f"damaged bytes skipped: {s.describe()}"


def doctor(path: str | Path, strict_message_order: bool = False) -> DoctorReport:
    """Check the structure of an MCAP file.

    The file is walked once by :class:`~ecfleet.logs.scan.RecordScan`, which skips a
    damaged record and carries on with the next intact one; every skipped byte range is a
    problem (``skipped``), and a file is called cut short only when it has neither its
    Footer nor its trailing magic. Checks: leading and trailing magic, chunk CRCs and
    sizes, chunk times, Message Index records against their chunk's messages, every
    channel has a known schema, no message before its channel, JSON payloads valid against
    their channel's schema, Statistics equal to the scan, the summary (chunk, metadata and
    attachment indexes, summary offsets, the Footer and its CRC) against where the records
    are (:mod:`ecfleet.logs.index_check`), nothing after the end of the log (another log
    appended), the mission metadata (``config`` present and matching its SHA-256, an
    integer ``start_time_ns``) and, in a mission log, the schema of every mission topic.
    A zero-filled tail (a crash after the file grew but before its data reached the disk)
    is reported, and read in linear time. A channel whose ``log_time`` decreases is a
    warning (MCAP allows it and readers sort by log time; a reading is logged at its
    receive time, which can precede a reading logged just before it), or a problem with
    ``strict_message_order``.

    Raises
    ------
    LogInputError
        If ``path`` is missing, not a regular file, unreadable, empty or not MCAP at all.
    """
    p = Path(path)
    check_file(p)
    report = DoctorReport(str(p))
    with RecordScan(p) as scan:
        state = _scan(scan, report)
        if state.found == 0 and not scan.starts_with_magic:
            raise LogInputError(p, NOT_MCAP)
        _check_structure(scan, state, report)
        report.problems += check_indexes(state.layout, scan.crc32)
    for topic, seqs in state.backwards.items():
        line = f"channel {topic}: log_time goes backwards {len(seqs)} times (first at sequence {seqs[0]})"
        (report.problems if strict_message_order else report.warnings).append(line)
    _check_statistics(state, report)
    _check_mission_metadata(state, report)
    return report
