"""Salvage (recover) of MCAP files cut short by a crash: every complete record into a valid file."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mcap.records import Attachment, Channel, DataEnd, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from ecfleet.logs.errors import LogFileError
from ecfleet.logs.integrity import _describe, _records, _tail_note
from ecfleet.logs.reader import check_magic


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
    with _records(src, emit_chunks=False) as (stream, tail):
        try:
            for r in stream.records:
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
            reason = _describe(exc)
            complete = False
        if tail is not None:
            reason = f"{reason}; {_tail_note(src, tail)}" if reason else _tail_note(src, tail)
    writer.finish()
    if messages == 0:
        tmp.unlink()
        raise LogFileError(
            src, f"nothing to recover: no complete message ({reason or 'empty log'})"
        )
    tmp.replace(dst)
    return RecoverResult(dst, messages, lossy=not complete, reason=reason)
