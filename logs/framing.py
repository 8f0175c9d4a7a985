"""MCAP records decoded from raw bytes: fields read within their record's bounds, chunks
decompressed and checked against their CRC (the spec's records, as the ``mcap`` library reads them)."""

from __future__ import annotations

import mmap
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from io import BytesIO

import lz4.frame  # type: ignore[import-untyped]
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

MAGIC = b"\x89MCAP0\r\n"
PREFIX = 9  # opcode (1 byte) + content length (uint64)

# The shortest content of each record the MCAP spec defines: every field, strings and maps empty.
MIN_LENGTH: dict[int, int] = {
    Opcode.HEADER: 8,
    Opcode.FOOTER: 20,
    Opcode.SCHEMA: 14,
    Opcode.CHANNEL: 16,
    Opcode.MESSAGE: 22,
    Opcode.CHUNK: 40,
    Opcode.MESSAGE_INDEX: 6,
    Opcode.CHUNK_INDEX: 64,
    Opcode.ATTACHMENT: 36,
    Opcode.ATTACHMENT_INDEX: 48,
    Opcode.STATISTICS: 46,
    Opcode.METADATA: 8,
    Opcode.METADATA_INDEX: 20,
    Opcode.SUMMARY_OFFSET: 17,
    Opcode.DATA_END: 4,
}
RECORD_CLASSES: dict[int, type[McapRecord]] = {
    Opcode.HEADER: Header,
    Opcode.FOOTER: Footer,
    Opcode.SCHEMA: Schema,
    Opcode.CHANNEL: Channel,
    Opcode.MESSAGE: Message,
    Opcode.CHUNK: Chunk,
    Opcode.MESSAGE_INDEX: MessageIndex,
    Opcode.CHUNK_INDEX: ChunkIndex,
    Opcode.ATTACHMENT: Attachment,
    Opcode.ATTACHMENT_INDEX: AttachmentIndex,
    Opcode.STATISTICS: Statistics,
    Opcode.METADATA: Metadata,
    Opcode.METADATA_INDEX: MetadataIndex,
    Opcode.SUMMARY_OFFSET: SummaryOffset,
    Opcode.DATA_END: DataEnd,
}
OPCODE_OF: dict[type[McapRecord], int] = {cls: op for op, cls in RECORD_CLASSES.items()}
# Message and Chunk are read by decode() itself (a Message's length measures its data).
_READ: dict[int, Callable[[ReadDataStream], McapRecord]] = {
    op: cls.read  # type: ignore[attr-defined]
    for op, cls in RECORD_CLASSES.items()
    if op not in (Opcode.MESSAGE, Opcode.CHUNK)
}
SUMMARY_OPCODES = frozenset(
    {
        Opcode.SCHEMA,
        Opcode.CHANNEL,
        Opcode.CHUNK_INDEX,
        Opcode.ATTACHMENT_INDEX,
        Opcode.STATISTICS,
        Opcode.METADATA_INDEX,
        Opcode.SUMMARY_OFFSET,
    }
)
PREFIX_STRUCT = struct.Struct("<BQ")
_MESSAGE = struct.Struct("<HIQQ")
MAX_CHUNK = 1 << 30  # largest uncompressed chunk this reader decompresses
DECODE_ERRORS = (
    McapError,  # EndOfFile: a field runs past its record
    ValueError,  # bad UTF-8, CRC mismatch, sizes that disagree
    struct.error,
    OverflowError,
    zstandard.ZstdError,
    RuntimeError,  # lz4.frame
)


def describe_error(exc: BaseException) -> str:
    """``Type: message`` of an exception, or ``Type`` alone when it has no message (one line)."""
    text = " ".join(str(exc).split())[:200]
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def record_name(opcode: int) -> str:
    """The spec's name of a record type (``Chunk``), or ``opcode 0x..`` for an unknown one."""
    try:
        return Opcode(opcode).name.title().replace("_", "")
    except ValueError:
        return f"opcode 0x{opcode:02x}"


class _Fields(ReadDataStream):
    """Fields of a record read straight from a buffer, never past ``stop`` (a bad length raises)."""

    def __init__(self, buffer: bytes | mmap.mmap, start: int, stop: int) -> None:
        super().__init__(BytesIO())
        self._buffer, self._pos, self._stop = buffer, start, stop

    def read(self, length: int) -> bytes:
        end = self._pos + length
        if end > self._stop:
            raise EndOfFile(f"a field of {length} bytes runs past the record")
        data = self._buffer[self._pos : end]
        self._pos = end
        self._count += length
        return data


@dataclass(frozen=True, slots=True)
class Found:
    """One intact record.

    Attributes
    ----------
    offset, end : int
        Byte range of the whole record (opcode and length included).
    record : McapRecord
        The record; a :class:`Chunk` without its compressed data.
    contents : tuple of (int, McapRecord)
        For a chunk: its Schema, Channel and Message records with their offsets in the
        uncompressed data (as Message Index records give them).
    note : str
        A flaw that did not cost data, e.g. a chunk whose header states a wrong uncompressed
        size while its CRC proves the data intact.
    """

    offset: int
    end: int
    record: McapRecord
    contents: tuple[tuple[int, McapRecord], ...] = ()
    note: str = ""
    strong: bool = field(default=False, repr=False)  # a CRC (or the trailing magic) vouches for it


# (record, bytes its fields use, vouched for by a CRC, note, chunk contents)
Decoded = tuple[McapRecord, int, bool, str, tuple[tuple[int, McapRecord], ...]]


def _decompress(chunk: Chunk) -> bytes:
    """The records of ``chunk``, decompressed without trusting its sizes for an allocation."""
    if chunk.uncompressed_size > MAX_CHUNK:
        raise ValueError(f"claims {chunk.uncompressed_size} uncompressed bytes")
    if chunk.compression == "":
        return chunk.data
    if chunk.compression == "zstd":
        # Streaming: a damaged frame header cannot make it allocate what the frame claims.
        return zstandard.ZstdDecompressor().decompressobj().decompress(chunk.data)
    if chunk.compression == "lz4":
        decompressor = lz4.frame.LZ4FrameDecompressor()
        return bytes(decompressor.decompress(chunk.data, max_length=MAX_CHUNK))
    raise ValueError(f"unknown compression {chunk.compression[:20]!r}")


def chunk_records(data: bytes) -> tuple[tuple[int, McapRecord], ...]:
    """Schema, Channel and Message records of a chunk's uncompressed data, with their offsets.

    Raises
    ------
    ValueError, McapError, struct.error
        If the records do not tile the data exactly.
    """
    out: list[tuple[int, McapRecord]] = []
    pos, size = 0, len(data)
    while pos < size:
        if size - pos < PREFIX:
            raise ValueError(f"{size - pos} stray bytes at the end of the chunk")
        opcode, length = PREFIX_STRUCT.unpack_from(data, pos)
        end = pos + PREFIX + length
        if end > size:
            raise ValueError(f"a {record_name(opcode)} record runs past the end of the chunk")
        if opcode == Opcode.MESSAGE:
            if length < MIN_LENGTH[Opcode.MESSAGE]:
                raise ValueError("a Message record shorter than its fields")
            channel, sequence, log_time, publish_time = _MESSAGE.unpack_from(data, pos + PREFIX)
            body = data[pos + PREFIX + _MESSAGE.size : end]
            out.append((pos, Message(channel, log_time, body, publish_time, sequence)))
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            out.append((pos, _READ[opcode](_Fields(data, pos + PREFIX, end))))
        # Anything else inside a chunk is skipped, as the spec asks of unknown records.
        pos = end
    return tuple(out)


def _decode_chunk(fields: _Fields) -> Decoded:
    chunk = Chunk.read(fields)
    data = _decompress(chunk)
    crc_ok = False
    if chunk.uncompressed_crc:
        actual = zlib.crc32(data)
        if actual != chunk.uncompressed_crc:
            raise ValueError(
                f"CRC mismatch: stored {chunk.uncompressed_crc:08x}, the data gives {actual:08x}"
            )
        crc_ok = True
    note = ""
    if len(data) != chunk.uncompressed_size:
        if not crc_ok:
            raise ValueError(f"holds {len(data)} bytes, its header says {chunk.uncompressed_size}")
        note = (
            f"its header says {chunk.uncompressed_size} uncompressed bytes, "
            f"its data (CRC intact) holds {len(data)}"
        )
    contents = chunk_records(data)
    strong = crc_ok or chunk.compression != ""
    return replace(chunk, data=b""), fields.count, strong, note, contents


def decode(buffer: mmap.mmap, opcode: int, start: int, stop: int) -> Decoded:
    """The record of type ``opcode`` whose fields start at ``start``, read no further than ``stop``."""
    if opcode == Opcode.MESSAGE:
        channel, sequence, log_time, publish_time = _MESSAGE.unpack_from(buffer, start)
        data = buffer[start + _MESSAGE.size : stop]
        return Message(channel, log_time, data, publish_time, sequence), stop - start, False, "", ()
    fields = _Fields(buffer, start, stop)
    if opcode == Opcode.CHUNK:
        return _decode_chunk(fields)
    record = _READ[opcode](fields)
    used, strong = fields.count, False
    if opcode == Opcode.ATTACHMENT:  # its last field is a CRC of the others
        (crc,) = struct.unpack_from("<I", buffer, start + used - 4)
        if crc and zlib.crc32(buffer[start : start + used - 4]) != crc:
            raise ValueError("CRC mismatch")
        strong = crc != 0
    return record, used, strong, "", ()
