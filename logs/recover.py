"""Salvage (recover) of damaged or unfinished MCAP files: every intact record into a valid file,
past damaged records (the resynchronising walk of :mod:`ecfleet.logs.scan`)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    Schema,
    Statistics,
)
from mcap.writer import CompressionType, Writer

from ecfleet.logs.errors import LogFileError, LogInputError, LogUsageError
from ecfleet.logs.reader import NOT_MCAP, check_file
from ecfleet.logs.scan import SECOND_FILE, Found, RecordScan, Skipped


@dataclass
class RecoverResult:
    """Outcome of :func:`recover`.

    Attributes
    ----------
    out : Path
        The file written.
    messages : int
        Messages copied.
    lossy : bool
        False when every data record of the input was copied: its data section was intact
        and complete (a damaged magic, summary or index costs nothing, the output gets a
        fresh summary).
    reason : str
        What was lost or repaired, one line ("" for a whole file).
    expected : int or None
        Messages the input's Statistics record counts, if it has an intact one.
    chunks : int
        Intact chunks copied.
    skipped : list of Skipped
        Every byte range of the input that could not be read as records.
    orphans : int
        Intact messages dropped because their channel's definition was lost with damaged bytes
        and the summary does not repeat it.
    """

    out: Path
    messages: int
    lossy: bool
    reason: str
    expected: int | None = None
    chunks: int = 0
    skipped: list[Skipped] = field(default_factory=list)
    orphans: int = 0


def default_recover_path(path: Path) -> Path:
    """``NAME.mcap`` for ``NAME.mcap.part`` (if free), else ``NAME.recovered.mcap``."""
    if path.name.endswith(".mcap.part"):
        stripped = path.with_name(path.name[: -len(".part")])
        if not stripped.exists():
            return stripped
        return path.with_name(path.name[: -len(".mcap.part")] + ".recovered.mcap")
    stem = path.name[: -len(".mcap")] if path.name.endswith(".mcap") else path.name
    return path.with_name(stem + ".recovered.mcap")


class _Copy:
    """Streams the intact records of one walk into a fresh writer.

    Schemas and channels are registered the first time a message needs them, from the
    data section's records or else from the summary's copies (read first), so a message
    whose defining chunk was damaged still comes back.
    """

    def __init__(
        self, writer: Writer, schemas: dict[int, Schema], channels: dict[int, Channel]
    ) -> None:
        self.writer = writer
        self.schemas, self.channels = schemas, channels  # the summary's, replaced by the data's
        self.defined: set[tuple[str, int]] = set()
        self.schema_ids: dict[int, int] = {}
        self.channel_ids: dict[int, int] = {}
        self.messages = self.chunks = self.orphans = self.found = 0
        self.skipped: list[Skipped] = []
        self.lost: list[Skipped] = []  # skipped ranges that held (or may have held) data
        self.stats: Statistics | None = None
        self.data_end = False
        self.data_crc_failed = False

    def take(self, item: Found | Skipped, crc32: Callable[[int, int], int]) -> None:
        """Copy one intact record, or account for one skipped range."""
        if isinstance(item, Skipped):
            self.skipped.append(item)
            # Nothing of the data is lost in a damaged summary or trailing magic; a range
            # before the first record is judged by what that record is.
            if self.found and (not self.data_end or item.reason == SECOND_FILE):
                self.lost.append(item)
            return
        self.found += 1
        r = item.record
        if self.found == 1 and not isinstance(r, Header):
            self.lost += self.skipped  # the damage before it took the Header, and maybe more
        if isinstance(r, Chunk):
            self.chunks += 1
            for _, inner in item.contents:
                self._data(inner)
        elif isinstance(r, DataEnd):
            self.data_end = True
            self.data_crc_failed = bool(r.data_section_crc) and (
                crc32(0, item.offset) != r.data_section_crc
            )
        elif isinstance(r, Statistics):
            self.stats = r
        elif not self.data_end and not isinstance(r, (Header, Footer)):
            self._data(r)

    def _data(self, r: object) -> None:
        # The data section's definitions replace the summary's copies; the first one wins
        # (the spec has every record with one id identical; a later one may be a damaged record).
        if isinstance(r, Schema):
            if ("schema", r.id) not in self.defined:
                self.defined.add(("schema", r.id))
                self.schemas[r.id] = r
        elif isinstance(r, Channel):
            if ("channel", r.id) not in self.defined:
                self.defined.add(("channel", r.id))
                self.channels[r.id] = r
            self._channel(r.id)
        elif isinstance(r, Message):
            cid = self._channel(r.channel_id)
            if cid is None:
                self.orphans += 1
                return
            self.writer.add_message(cid, r.log_time, r.data, r.publish_time, r.sequence)
            self.messages += 1
        elif isinstance(r, Metadata):
            self.writer.add_metadata(r.name, dict(r.metadata))
        elif isinstance(r, Attachment):
            self.writer.add_attachment(r.create_time, r.log_time, r.name, r.media_type, r.data)

    def _channel(self, channel_id: int) -> int | None:
        """The output id of an input channel, registering it (and its schema) on first use."""
        if channel_id in self.channel_ids:
            return self.channel_ids[channel_id]
        channel = self.channels.get(channel_id)
        if channel is None:
            return None
        schema_id = 0
        schema = self.schemas.get(channel.schema_id)
        if schema is not None:
            if schema.id not in self.schema_ids:
                self.schema_ids[schema.id] = self.writer.register_schema(
                    schema.name, schema.encoding, schema.data
                )
            schema_id = self.schema_ids[schema.id]
        self.channel_ids[channel_id] = self.writer.register_channel(
            channel.topic, channel.message_encoding, schema_id, dict(channel.metadata)
        )
        return self.channel_ids[channel_id]

    def reason(self, scan: RecordScan) -> str:
        """What was lost or repaired, one line."""
        parts = []
        if self.lost:
            lost = sum(s.size for s in self.lost)
            parts.append(f"{_ranges(len(self.lost))} skipped ({lost} bytes)")
        if not self.data_end:
            cut = scan.tail if scan.tail is not None else scan.size
            parts.append(f"the log ends at offset {cut} before its DataEnd record (cut short)")
        if scan.tail is not None:
            parts.append(
                f"the last {scan.size - scan.tail} bytes are zeros (from offset {scan.tail})"
            )
        if self.orphans:
            parts.append(f"{self.orphans} messages on channels whose definition was lost")
        if self.data_crc_failed:
            parts.append("the data section fails its CRC: a record was altered undetectably")
        repaired = [s for s in self.skipped if s not in self.lost]
        if repaired:
            parts.append(f"{_ranges(len(repaired))} outside the data section (rebuilt)")
        return "; ".join(parts)

    @property
    def lossy(self) -> bool:
        return bool(self.lost or not self.data_end or self.orphans or self.data_crc_failed)


def _ranges(n: int) -> str:
    return f"{n} damaged range{'s' if n != 1 else ''}"


def recover(path: str | Path, out: str | Path | None = None) -> RecoverResult:
    """Copy every intact record of ``path`` (damaged, or a crashed ``.mcap.part``) into a valid MCAP.

    Schemas, channels, messages, metadata and attachments are streamed into a fresh
    indexed file. A damaged record is skipped and the walk carries on with the next intact
    one (see :class:`~ecfleet.logs.scan.RecordScan`), so every intact chunk comes back;
    the messages of a damaged chunk, or of a chunk cut short, are lost.

    Raises
    ------
    LogInputError
        If ``path`` is missing, unreadable, empty or not MCAP at all.
    LogUsageError
        If the output would overwrite the input or cannot be written.
    LogFileError
        If not a single message could be saved (nothing is written then).
    """
    src = Path(path)
    check_file(src)
    dst = Path(out) if out is not None else default_recover_path(src)
    if dst.resolve() == src.resolve():
        raise LogUsageError(f"{src}: recover would overwrite its input; pass -o OUT")
    tmp = dst.with_name(dst.name + ".tmp")
    try:
        stream = tmp.open("wb")
    except OSError as exc:
        raise LogUsageError(f"{tmp}: cannot be written ({exc.strerror or exc})") from None
    try:
        with stream:
            writer = Writer(stream, compression=CompressionType.ZSTD)
            writer.start(profile="", library="ecfleet log recover")
            with RecordScan(src) as scan:
                copy = _Copy(writer, *scan.summary_definitions())
                for item in scan:
                    copy.take(item, scan.crc32)
                if copy.found == 0 and not scan.starts_with_magic:
                    raise LogInputError(src, NOT_MCAP)
                reason = copy.reason(scan)
            writer.finish()
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if copy.messages == 0:
        tmp.unlink()
        raise LogFileError(
            src, f"nothing to recover: no intact message ({reason or 'no messages in the log'})"
        )
    tmp.replace(dst)
    expected = copy.stats.message_count if copy.stats is not None else None
    return RecoverResult(
        dst, copy.messages, copy.lossy, reason, expected, copy.chunks, copy.skipped, copy.orphans
    )
