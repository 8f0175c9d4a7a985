"""Structural check (doctor) and salvage (recover) of MCAP files, complete or cut short by a crash."""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import (
    Attachment,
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
from mcap.writer import CompressionType, Writer

from ecfleet.logs.errors import LogFileError
from ecfleet.logs.reader import MissionLogReader, check_magic
from ecfleet.logs.schemas import validate

_MAX_SCHEMA_PROBLEMS = 20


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


def _scan(
    path: Path, report: DoctorReport, backwards: dict[str, list[int]]
) -> tuple[Statistics | None, Counter, int, int, int]:
    """Linear pass with CRC checks; returns statistics, per-channel counts, start, end, chunk indexes.

    ``backwards`` collects, per topic, the sequence numbers at which ``log_time`` decreased.
    """
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    counts: Counter = Counter()
    last_time: dict[int, int] = {}
    start, end, chunk_indexes = -1, -1, 0
    stats: Statistics | None = None
    seen = {"data_end": False, "footer": False}
    schema_problems = 0
    parsed: dict[int, dict] = {}
    with path.open("rb") as f:
        try:
            for rec in StreamReader(f, validate_crcs=True, emit_chunks=True).records:
                if isinstance(rec, Chunk):
                    report.chunks += 1
                    records = breakup_chunk(rec, validate_crc=True)
                else:
                    records = [rec]
                for r in records:
                    if isinstance(r, Schema):
                        schemas[r.id] = r
                        if r.encoding == "jsonschema":
                            try:
                                parsed[r.id] = json.loads(r.data)
                            except ValueError:
                                report.problems.append(
                                    f"schema {r.id} ({r.name}): data is not valid JSON"
                                )
                    elif isinstance(r, Channel):
                        channels[r.id] = r
                        if r.schema_id == 0:
                            report.problems.append(f"channel {r.topic}: no schema (schema id 0)")
                        elif r.schema_id not in schemas:
                            report.problems.append(
                                f"channel {r.topic}: references unknown schema {r.schema_id}"
                            )
                    elif isinstance(r, Message):
                        ch = channels.get(r.channel_id)
                        if ch is None:
                            report.problems.append(
                                f"message on channel {r.channel_id} before its channel record"
                            )
                            continue
                        counts[r.channel_id] += 1
                        start = r.log_time if start < 0 else min(start, r.log_time)
                        end = max(end, r.log_time)
                        if r.log_time < last_time.get(r.channel_id, r.log_time):
                            backwards.setdefault(ch.topic, []).append(r.sequence)
                        last_time[r.channel_id] = max(
                            r.log_time, last_time.get(r.channel_id, r.log_time)
                        )
                        schema = parsed.get(ch.schema_id)
                        if (
                            schema is not None
                            and ch.message_encoding == "json"
                            and schema_problems < _MAX_SCHEMA_PROBLEMS
                        ):
                            issues = _check_payload(r.data, schema)
                            for issue in issues[:3]:
                                report.problems.append(
                                    f"channel {ch.topic} sequence {r.sequence}: {issue}"
                                )
                            schema_problems += bool(issues)
                    elif isinstance(r, ChunkIndex):
                        chunk_indexes += 1
                    elif isinstance(r, Statistics):
                        stats = r
                    elif isinstance(r, DataEnd):
                        seen["data_end"] = True
                    elif isinstance(r, Footer):
                        seen["footer"] = True
        except (
            Exception
        ) as exc:  # truncation or corruption: EndOfFile, struct.error, CRC, zstd errors
            report.problems.append(
                f"file cut short or corrupt after {sum(counts.values())} messages: "
                f"{type(exc).__name__}: {exc}"
            )
    if not seen["data_end"]:
        report.problems.append("no DataEnd record")
    if not seen["footer"]:
        report.problems.append("no Footer record (unfinished file; try `ecfleet log recover`)")
    report.messages = sum(counts.values())
    return stats, counts, start, end, chunk_indexes


def _check_payload(data: bytes, schema: dict) -> list[str]:
    try:
        payload = json.loads(data)
    except ValueError:
        return ["payload is not valid JSON"]
    return validate(payload, schema)


def doctor(path: str | Path, strict_message_order: bool = False) -> DoctorReport:
    """Check the structure of an MCAP file.

    Checks: leading and trailing magic, chunk CRCs (``validate_crcs``), every channel has a
    known schema, no message before its channel, JSON payloads valid against their channel's
    schema, Statistics equal to a full scan, one chunk index per chunk, and the mission
    metadata (``config``) present. A channel whose ``log_time`` decreases is a warning (MCAP
    allows it and readers sort by log time; a reading is logged at its receive time, which
    can precede a reading logged just before it), or a problem with ``strict_message_order``.
    """
    p = Path(path)
    check_magic(p)
    report = DoctorReport(str(p))
    with p.open("rb") as f:
        f.seek(-8, 2)
        if f.read(8) != b"\x89MCAP0\r\n":
            report.problems.append("no trailing magic (file truncated or unfinished)")
    backwards: dict[str, list[int]] = {}
    stats, counts, start, end, chunk_indexes = _scan(p, report, backwards)
    for topic, seqs in backwards.items():
        line = f"channel {topic}: log_time goes backwards {len(seqs)} times (first at sequence {seqs[0]})"
        (report.problems if strict_message_order else report.warnings).append(line)
    if stats is None:
        report.problems.append("no Statistics record in the summary")
    else:
        if stats.message_count != report.messages:
            report.problems.append(
                f"statistics say {stats.message_count} messages, scan found {report.messages}"
            )
        if dict(stats.channel_message_counts) != {k: v for k, v in counts.items() if v}:
            report.problems.append("statistics per-channel counts differ from the scan")
        if report.messages and (stats.message_start_time, stats.message_end_time) != (start, end):
            report.problems.append("statistics start/end times differ from the scan")
        if stats.chunk_count != report.chunks:
            report.problems.append(
                f"statistics say {stats.chunk_count} chunks, scan found {report.chunks}"
            )
    if report.chunks and chunk_indexes != report.chunks:
        report.warnings.append(f"{report.chunks} chunks but {chunk_indexes} chunk indexes")
    if not report.problems:
        with MissionLogReader(p) as reader:
            if reader.config() is None:
                report.warnings.append(
                    "no 'config' metadata (not a mission log, or written by another tool)"
                )
    return report


@dataclass
class RecoverResult:
    """Outcome of :func:`recover`: messages saved and whether anything was lost."""

    out: Path
    messages: int
    lossy: bool
    reason: str


def default_recover_path(path: Path) -> Path:
    """``NAME.mcap`` for ``NAME.mcap.part`` (if free), else ``NAME.recovered.mcap``."""
    if path.name.endswith(".mcap.part"):
        stripped = path.with_name(path.name[: -len(".part")])
        if not stripped.exists():
            return stripped
        return path.with_name(path.name[: -len(".mcap.part")] + ".recovered.mcap")
    stem = path.name[: -len(".mcap")] if path.name.endswith(".mcap") else path.name
    return path.with_name(stem + ".recovered.mcap")


def recover(path: str | Path, out: str | Path | None = None) -> RecoverResult:
    """Copy every complete record of ``path`` (e.g. a crashed ``.mcap.part``) into a valid MCAP.

    Schemas, channels, messages, metadata and attachments are streamed into a fresh
    indexed file until the input ends or breaks. Messages of a chunk cut short are lost.

    Raises
    ------
    LogFileError
        If the file is not MCAP or not a single message could be saved (nothing is written then).
    """
    src = Path(path)
    check_magic(src)
    dst = Path(out) if out is not None else default_recover_path(src)
    if dst.resolve() == src.resolve():
        raise LogFileError(src, "recover would overwrite its input; pass -o OUT")
    tmp = dst.with_name(dst.name + ".tmp")
    writer = Writer(str(tmp), compression=CompressionType.ZSTD)
    writer.start(profile="", library="ecfleet log recover")
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    messages, complete, reason = 0, False, ""
    with src.open("rb") as f:
        try:
            for r in StreamReader(f, validate_crcs=True).records:
                if isinstance(r, Schema):
                    schema_ids[r.id] = writer.register_schema(r.name, r.encoding, r.data)
                elif isinstance(r, Channel):
                    channel_ids[r.id] = writer.register_channel(
                        r.topic, r.message_encoding, schema_ids.get(r.schema_id, 0), r.metadata
                    )
                elif isinstance(r, Message) and r.channel_id in channel_ids:
                    writer.add_message(
                        channel_ids[r.channel_id], r.log_time, r.data, r.publish_time, r.sequence
                    )
                    messages += 1
                elif isinstance(r, Metadata):
                    writer.add_metadata(r.name, dict(r.metadata))
                elif isinstance(r, Attachment):
                    writer.add_attachment(r.create_time, r.log_time, r.name, r.media_type, r.data)
                elif isinstance(r, DataEnd):
                    complete = True
        except Exception as exc:  # the end of what can be saved: EndOfFile, struct.error, CRC, zstd
            reason = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
            complete = False
    writer.finish()
    if messages == 0:
        tmp.unlink()
        raise LogFileError(
            src, f"nothing to recover: no complete message ({reason or 'empty log'})"
        )
    tmp.replace(dst)
    return RecoverResult(dst, messages, lossy=not complete, reason=reason)
