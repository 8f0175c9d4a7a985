"""Cross-check of an MCAP file's summary (chunk, metadata and attachment indexes, summary offsets,
Footer and its CRC) against where a linear walk found the records: what indexed readers rely on."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Chunk,
    ChunkIndex,
    Footer,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    SummaryOffset,
)

from ecfleet.logs.framing import OPCODE_OF, PREFIX
from ecfleet.logs.scan import Found, Skipped

MAX_PER_CHECK = 10  # problem lines per kind of index before they are summed up
_RECOVER = "`ecfleet log recover` rewrites the file with a fresh index"
_CHUNK_FIXED = 8 + 8 + 8 + 4 + 4 + 8  # a Chunk's fields besides its compression name and records


@dataclass
class ChunkAt:
    """An intact chunk as the walk found it, and the Message Index records right after it."""

    end: int
    chunk: Chunk
    compressed_size: int
    channels: set[int]
    message_indexes: dict[int, int] = field(default_factory=dict)  # channel -> offset
    indexes_end: int = 0  # end of the last Message Index record after the chunk


@dataclass
class Layout:
    """Where a linear walk found every record the summary points at."""

    chunks: dict[int, ChunkAt] = field(default_factory=dict)
    metadata: dict[int, tuple[int, str]] = field(default_factory=dict)  # offset -> (end, name)
    attachments: dict[int, tuple[int, Attachment]] = field(default_factory=dict)
    summary: list[tuple[int, int, int]] = field(default_factory=list)  # (offset, end, opcode)
    chunk_indexes: list[ChunkIndex] = field(default_factory=list)
    metadata_indexes: list[MetadataIndex] = field(default_factory=list)
    attachment_indexes: list[AttachmentIndex] = field(default_factory=list)
    summary_offsets: list[SummaryOffset] = field(default_factory=list)
    footer: tuple[int, Footer] | None = None
    data_end: int | None = None
    skipped: list[Skipped] = field(default_factory=list)
    _last: ChunkAt | None = None

    def add(self, found: Found, in_summary: bool) -> None:
        """Account for one intact record (``in_summary``: after the DataEnd record)."""
        r, at = found.record, found.offset
        if in_summary:
            self.summary.append((at, found.end, OPCODE_OF[type(r)]))
        if isinstance(r, Chunk):
            size = found.end - at - PREFIX - _CHUNK_FIXED - len(r.compression.encode())
            channels = {m.channel_id for _, m in found.contents if isinstance(m, Message)}
            self._last = self.chunks[at] = ChunkAt(found.end, r, size, channels)
            self._last.indexes_end = found.end
            return
        if isinstance(r, MessageIndex) and self._last is not None:
            if self._last.indexes_end == at:
                self._last.message_indexes[r.channel_id] = at
                self._last.indexes_end = found.end
            return
        self._last = None
        if isinstance(r, Metadata):
            self.metadata[at] = (found.end, r.name)
        elif isinstance(r, Attachment):
            self.attachments[at] = (found.end, r)
        elif isinstance(r, ChunkIndex):
            self.chunk_indexes.append(r)
        elif isinstance(r, MetadataIndex):
            self.metadata_indexes.append(r)
        elif isinstance(r, AttachmentIndex):
            self.attachment_indexes.append(r)
        elif isinstance(r, SummaryOffset):
            self.summary_offsets.append(r)
        elif isinstance(r, Footer):
            self.footer = (at, r)

    def skip(self, skipped: Skipped) -> None:
        """Account for a damaged range (what follows it is not the last chunk's index)."""
        self.skipped.append(skipped)
        self._last = None

    def damaged_at(self, offset: int) -> Skipped | None:
        """The skipped range that holds ``offset``, if any."""
        return next((s for s in self.skipped if s.start <= offset < s.end), None)


def check_indexes(layout: Layout, crc32: Callable[[int, int], int]) -> list[str]:
    """Problems of the summary against the layout, at most :data:`MAX_PER_CHECK` lines per kind.

    Parameters
    ----------
    layout : Layout
        What the walk found.
    crc32 : callable
        ``crc32(start, end)`` of the file's bytes (for the Footer's summary CRC).
    """
    problems: list[str] = []
    for check in (_chunk_indexes, _metadata_indexes, _attachment_indexes, _summary_offsets):
        lines = check(layout)
        problems += lines[:MAX_PER_CHECK]
        if len(lines) > MAX_PER_CHECK:
            problems.append(f"... and {len(lines) - MAX_PER_CHECK} more such problems")
    problems += _footer(layout, crc32)
    return problems


def _where(layout: Layout, offset: int, what: str) -> str:
    damage = layout.damaged_at(offset)
    if damage is not None:
        return f"{what} points at offset {offset}, in the damaged bytes {damage.start}-{damage.end}"
    return f"{what} points at offset {offset}, where no such record starts (shifted or stale index; {_RECOVER})"


def _chunk_indexes(layout: Layout) -> list[str]:
    out: list[str] = []
    indexed: set[int] = set()
    for ci in layout.chunk_indexes:
        indexed.add(ci.chunk_start_offset)
        at = layout.chunks.get(ci.chunk_start_offset)
        if at is None:
            out.append(_where(layout, ci.chunk_start_offset, "a chunk index"))
            continue
        c = at.chunk
        differ = [
            name
            for name, indexed_value, actual in (
                ("chunk_length", ci.chunk_length, at.end - ci.chunk_start_offset),
                ("compression", ci.compression, c.compression),
                ("compressed_size", ci.compressed_size, at.compressed_size),
                ("uncompressed_size", ci.uncompressed_size, c.uncompressed_size),
                ("message_start_time", ci.message_start_time, c.message_start_time),
                ("message_end_time", ci.message_end_time, c.message_end_time),
            )
            if indexed_value != actual
        ]
        if ci.message_index_offsets and dict(ci.message_index_offsets) != at.message_indexes:
            differ.append("message_index_offsets")
        if ci.message_index_offsets and ci.message_index_length != at.indexes_end - at.end:
            differ.append("message_index_length")
        if differ:
            fields = ", ".join(differ)
            out.append(f"the chunk index of the chunk at {ci.chunk_start_offset}: {fields} wrong")
    if layout.chunk_indexes:
        missing = sorted(set(layout.chunks) - indexed)
        if missing:
            out.append(
                f"{len(missing)} chunks have no chunk index (first at offset {missing[0]}): "
                f"indexed readers do not see their messages; {_RECOVER}"
            )
    return out


def _metadata_indexes(layout: Layout) -> list[str]:
    out: list[str] = []
    for mi in layout.metadata_indexes:
        found = layout.metadata.get(mi.offset)
        if found is None:
            out.append(_where(layout, mi.offset, f"the index of metadata {mi.name[:40]!r}"))
        elif (found[0] - mi.offset, found[1]) != (mi.length, mi.name):
            out.append(f"the index of metadata {mi.name[:40]!r} disagrees with the record")
    return out


def _attachment_indexes(layout: Layout) -> list[str]:
    out: list[str] = []
    for ai in layout.attachment_indexes:
        found = layout.attachments.get(ai.offset)
        if found is None:
            out.append(_where(layout, ai.offset, f"the index of attachment {ai.name[:40]!r}"))
            continue
        end, a = found
        if (end - ai.offset, ai.name, ai.media_type, ai.data_size, ai.log_time) != (
            ai.length,
            a.name,
            a.media_type,
            len(a.data),
            a.log_time,
        ):
            out.append(f"the index of attachment {ai.name[:40]!r} disagrees with the record")
    return out


def _summary_offsets(layout: Layout) -> list[str]:
    out: list[str] = []
    starts = {at: (end, op) for at, end, op in layout.summary}
    for so in layout.summary_offsets:
        pos, stop = so.group_start, so.group_start + so.group_length
        while pos < stop and pos in starts and starts[pos][1] == so.group_opcode:
            pos = starts[pos][0]
        if pos != stop:
            name = f"0x{so.group_opcode:02x}"
            out.append(
                f"the summary offset of the records of opcode {name} ({so.group_start}, "
                f"{so.group_length} bytes) does not match them"
            )
    return out


def _footer(layout: Layout, crc32: Callable[[int, int], int]) -> list[str]:
    if layout.footer is None:
        return []
    at, footer = layout.footer
    out: list[str] = []
    records = [(start, op) for start, _, op in layout.summary]
    first = records[0][0] if records else 0
    if footer.summary_start != first:
        out.append(
            f"the Footer says the summary starts at {footer.summary_start}, it starts at {first}"
        )
    offsets = [start for start, op in records if op == Opcode.SUMMARY_OFFSET]
    if footer.summary_offset_start != (offsets[0] if offsets else 0):
        out.append("the Footer's summary_offset_start does not point at the summary offsets")
    if footer.summary_crc:
        start = footer.summary_start or at
        actual = crc32(start, at + PREFIX + 16)  # through the Footer's summary_offset_start
        if actual != footer.summary_crc:
            out.append(
                f"the summary section (bytes {start}-{at}) fails its CRC "
                f"(stored {footer.summary_crc:08x}, the bytes give {actual:08x})"
            )
    return out
