"""Linear walk over the records of an MCAP file that resynchronises after damage: every intact
record in file order, and every damaged byte range it skipped (found by opcode, length and CRC)."""

from __future__ import annotations

import mmap
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import BinaryIO

import numpy as np
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    Schema,
)

from ecfleet.logs.framing import (
    DECODE_ERRORS,
    MAGIC,
    MIN_LENGTH,
    OPCODE_OF,
    PREFIX,
    PREFIX_STRUCT,
    SUMMARY_OPCODES,
    Found,
    decode,
    describe_error,
    record_name,
)

FOOTER_SIZE = PREFIX + 20
_OPCODE_OK = np.zeros(256, dtype=bool)
_OPCODE_OK[list(MIN_LENGTH)] = True
_MIN_LENGTH = np.zeros(256, dtype=np.uint64)
_MIN_LENGTH[list(MIN_LENGTH)] = list(MIN_LENGTH.values())

# A record found after damage is trusted once it and the records after it (up to this many) parse,
# or one of them carries a CRC that matches: a false start inside damaged bytes then needs several
# consistent lengths in a row, which random or compressed bytes do not give.
CHAIN = 3
WINDOW = 1 << 20  # bytes searched per step for the next record after damage
RECORD_LIMIT = 1 << 32  # longest record believed (the mcap library's default record_size_limit)
ZERO_BLOCK = 1 << 20  # bytes read per step when looking for the end of a zero-filled tail
_ZEROS = bytes(ZERO_BLOCK)
ZERO_SLACK = 4096  # zeros kept after the last non-zero byte (a record may end in zero bytes)
SECOND_FILE = "a second MCAP file starts here"  # reason of the range after a log's end
STRAY_MESSAGE = "a Message record outside the chunks of a chunked file (a damaged record?)"


@dataclass(frozen=True, slots=True)
class Skipped:
    """A byte range the walk could not read as records: ``[start, end)`` and why."""

    start: int
    end: int
    reason: str

    @property
    def size(self) -> int:
        """Bytes skipped."""
        return self.end - self.start

    def describe(self) -> str:
        """``bytes A-B (N B): reason`` (one line)."""
        if not self.size:
            return f"at offset {self.start}: {self.reason}"
        return f"bytes {self.start}-{self.end} ({self.size} B): {self.reason}"

    def as_dict(self) -> dict[str, object]:
        """JSON-able form."""
        return {"start": self.start, "end": self.end, "reason": self.reason}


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


class RecordScan:
    """Every intact record of an MCAP file in file order, and every byte range skipped.

    Use as a context manager (the file is memory-mapped), then iterate. After a damaged
    record the walk moves to the next offset where a record parses and either a CRC
    vouches for it or :data:`CHAIN` records in a row parse: a chunk whose CRC fails is
    skipped whole (its length is checked against the record after it), a bad length or
    opcode costs the bytes up to the next valid record. The walk is linear in the file
    size: records are read once, and damaged bytes are searched a window at a time.

    A zero-filled tail (a crash after the file grew but before its data reached the disk)
    is found by :func:`zero_tail` and not walked; the log ends at its Footer and trailing
    magic, and at a second Header (another MCAP file appended).

    Parameters
    ----------
    path : Path
        A non-empty regular file.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file: BinaryIO | None = None
        self._mm: mmap.mmap | None = None
        self._cache: dict[tuple[int, int, bool], tuple[Found | None, str]] = {}
        self.size = 0
        self.limit = 0
        self.tail: int | None = None
        self._summary: list[McapRecord] | None = None
        self._chunked = False

    def __enter__(self) -> RecordScan:
        self._file = self.path.open("rb")
        self.size = self.path.stat().st_size
        self._mm = mmap.mmap(self._file.fileno(), 0, access=mmap.ACCESS_READ)
        end = zero_tail(self.path)
        self.limit = min(self.size, end + ZERO_SLACK)
        self.tail = end if self.limit < self.size else None
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._cache.clear()
        if self._mm is not None:
            self._mm.close()
        if self._file is not None:
            self._file.close()

    @property
    def mm(self) -> mmap.mmap:
        """The mapped file."""
        if self._mm is None:
            raise RuntimeError("RecordScan is not open; use it as a context manager")
        return self._mm

    @property
    def starts_with_magic(self) -> bool:
        """The file begins with the MCAP magic."""
        return self.mm[: len(MAGIC)] == MAGIC

    @property
    def ends_with_magic(self) -> bool:
        """The file ends with the MCAP magic (it was finished, whatever happened to it since)."""
        return self.size >= 2 * len(MAGIC) and self.mm[-len(MAGIC) :] == MAGIC

    # ------------------------------------------------------------------------- the walk
    def __iter__(self) -> Iterator[Found | Skipped]:
        pos = len(MAGIC) if self.starts_with_magic else 0
        if pos == 0:
            nxt = self._resync(0, self.limit)
            yield Skipped(0, nxt, "no MCAP magic at the start")
            pos = nxt
        header = False
        while pos < self.limit:
            found, why = self._parse(pos, self.limit, exact=False)
            if found is None:
                nxt = self._next_valid(pos, self.limit)
                if header and self._is_header(nxt):  # another file appended to this one
                    second = self._file_start(nxt)
                    if second > pos:
                        yield Skipped(pos, second, why)
                    yield Skipped(second, self.limit, SECOND_FILE)
                    return
                yield Skipped(pos, nxt, why)
                pos = nxt
                continue
            if isinstance(found.record, Header):
                if header:
                    yield Skipped(self._file_start(pos), self.limit, SECOND_FILE)
                    return
                header = True
            elif isinstance(found.record, Chunk):
                self._chunked = True
            elif isinstance(found.record, Message) and self.chunked:
                yield Skipped(pos, found.end, STRAY_MESSAGE)
                pos = found.end
                continue
            yield found
            pos = found.end
            if isinstance(found.record, Footer):
                yield from self._after_footer(pos)
                return

    def _after_footer(self, pos: int) -> Iterator[Skipped]:
        end = min(pos + len(MAGIC), self.limit)
        if self.mm[pos:end] != MAGIC:
            yield Skipped(pos, end, "the trailing magic after the Footer is damaged")
        pos = end
        if pos < self.limit:
            second = self.mm[pos : pos + len(MAGIC)] == MAGIC
            what = SECOND_FILE if second else "data after the end of the log"
            yield Skipped(pos, self.limit, what)

    def _is_header(self, pos: int) -> bool:
        found, _ = self._parse(pos, self.limit, exact=False)
        return found is not None and isinstance(found.record, Header)

    def _file_start(self, header: int) -> int:
        """Where the file whose Header is at ``header`` starts (its magic, if present)."""
        start = header - len(MAGIC)
        return start if start >= 0 and self.mm[start:header] == MAGIC else header

    def _next_valid(self, pos: int, stop: int) -> int:
        """Offset of the first trusted record after the damaged one at ``pos`` (``stop`` if none)."""
        if stop - pos >= PREFIX:
            opcode, length = PREFIX_STRUCT.unpack_from(self.mm, pos)
            end = pos + PREFIX + length
            if opcode in MIN_LENGTH and end <= stop and (end == stop or self._trusted(end, stop)):
                return end  # the length held: skip just this record
        return self._resync(pos + 1, stop)

    def _resync(self, start: int, stop: int) -> int:
        """The first offset in ``[start, stop)`` where a trusted record starts, else ``stop``."""
        for lo in range(start, stop - PREFIX + 1, WINDOW):
            hi = min(lo + WINDOW, stop - PREFIX + 1)
            for pos in self._candidates(lo, hi, stop):
                if self._trusted(pos, stop):
                    return pos
        return stop

    def _candidates(self, lo: int, hi: int, stop: int) -> list[int]:
        """Offsets in ``[lo, hi)`` with a known opcode and a length that fits before ``stop``."""
        window = np.frombuffer(self.mm, dtype=np.uint8, count=hi - lo + PREFIX - 1, offset=lo)
        at = np.flatnonzero(_OPCODE_OK[window[: hi - lo]])
        if at.size == 0:
            return []
        length = np.zeros(at.size, dtype=np.uint64)
        for k in range(8):  # the little-endian uint64 after each opcode
            length |= window[at + 1 + k].astype(np.uint64) << np.uint64(8 * k)
        room = (stop - lo - PREFIX - at).astype(np.uint64)
        fits = (length <= room) & (length >= _MIN_LENGTH[window[at]])
        return [lo + int(a) for a in at[fits]]

    def _trusted(self, pos: int, stop: int) -> bool:
        """A record parses at ``pos``, and a CRC vouches for it or the next few parse too."""
        for _hop in range(CHAIN):
            found, _why = self._parse(pos, stop, exact=True)
            if found is None or (isinstance(found.record, Message) and self.chunked):
                return False
            if found.strong:
                return True
            pos = found.end
            if pos >= stop:
                return True
        return True

    def _parse(self, pos: int, stop: int, exact: bool) -> tuple[Found | None, str]:
        """The record at ``pos`` if it is intact, else None and why (one line).

        ``exact``: its fields must use its whole length (a candidate after damage).
        Otherwise a record longer than its fields is read as the spec asks (fields added
        at the end) when a trusted record follows it; if instead a trusted record follows
        its fields, or its length runs past ``stop``, the length is taken as damaged and
        the record is read by its fields (a chunk's CRC still vouches for its data).
        """
        for key in ((pos, stop, True), (pos, stop, exact)):
            if key in self._cache and (self._cache[key][0] is not None or key[2] == exact):
                return self._cache[key]
        if len(self._cache) > 256:
            self._cache.clear()
        result = self._parse_uncached(pos, stop, exact)
        self._cache[(pos, stop, exact)] = result
        return result

    def _parse_uncached(self, pos: int, stop: int, exact: bool) -> tuple[Found | None, str]:
        mm = self.mm
        if stop - pos < PREFIX:
            return None, f"{stop - pos} bytes, too few for a record"
        opcode, length = PREFIX_STRUCT.unpack_from(mm, pos)
        name = record_name(opcode)
        if opcode not in MIN_LENGTH:
            return None, f"{name} is not an MCAP record"
        start, end = pos + PREFIX, pos + PREFIX + length
        if end > stop:
            why = f"a {name} record of {length} bytes runs past the end ({stop - start} left)"
        elif length < MIN_LENGTH[opcode]:
            why = f"a {name} record of {length} bytes is shorter than its fields"
        else:
            try:
                record, used, strong, note, contents = decode(mm, opcode, start, end)
            except DECODE_ERRORS as exc:
                why = f"{name} record damaged ({describe_error(exc)})"
            else:
                if used == length:
                    if strong or exact or self._plausible(end, stop):
                        return self._found(pos, end, record, contents, note, strong), ""
                    why = f"a {name} record of {length} bytes followed by no record"
                else:
                    why = f"a {name} record of {length} bytes whose fields use {used}"
                    if not exact and (end == stop or self._trusted(end, stop)):
                        return self._found(pos, end, record, contents, note, strong), ""
        if exact or opcode == Opcode.MESSAGE:  # a Message has no fields to measure it by
            return None, why
        try:
            record, used, strong, note, contents = decode(mm, opcode, start, stop)
        except DECODE_ERRORS:
            return None, why
        end = start + used
        if end != stop and not self._trusted(end, stop):
            return None, why
        note = f"its length field ({length}) is damaged, read by its fields ({used} bytes)"
        return self._found(pos, end, record, contents, note, strong), ""

    def _plausible(self, pos: int, stop: int) -> bool:
        """A record header could start at ``pos``: a weak record (no CRC) must be followed by one.

        Cheap (no parse); a record that runs past ``stop`` still counts (a file cut short),
        unless it claims more than :data:`RECORD_LIMIT` bytes, as random bytes do.
        """
        if stop - pos < PREFIX:
            return True
        opcode, length = PREFIX_STRUCT.unpack_from(self.mm, pos)
        return opcode in MIN_LENGTH and MIN_LENGTH[opcode] <= length <= RECORD_LIMIT

    def _found(
        self,
        pos: int,
        end: int,
        record: McapRecord,
        contents: tuple[tuple[int, McapRecord], ...],
        note: str,
        strong: bool,
    ) -> Found:
        if isinstance(record, Footer):  # vouched for by the trailing magic
            strong = self.mm[end : end + len(MAGIC)] == MAGIC
        return Found(pos, end, record, contents, note, strong)

    # ------------------------------------------------------------------------- the summary
    def summary_definitions(self) -> tuple[dict[int, Schema], dict[int, Channel]]:
        """Schemas and channels of the summary section, read through the Footer before the walk.

        A chunk that defined a channel may be damaged while later chunks still hold its
        messages; the summary repeats every definition.
        """
        records = self._summary_records()
        schemas = {r.id: r for r in records if isinstance(r, Schema)}
        channels = {r.id: r for r in records if isinstance(r, Channel)}
        return schemas, channels

    def _summary_records(self) -> list[McapRecord]:
        """The summary section's intact records, found through the Footer (empty if none).

        The range from the Footer's ``summary_start`` to the Footer is walked as the file
        is, past damaged records; it is believed only if a DataEnd record ends where it
        starts and it holds summary records only (so the Footer of another file appended
        to this one, whose offsets point into this one, is not believed).
        """
        if self._summary is not None:
            return self._summary
        self._summary = []
        footer_at = self.size - len(MAGIC) - FOOTER_SIZE
        if not self.ends_with_magic or footer_at < len(MAGIC):
            return self._summary
        footer, _ = self._parse(footer_at, footer_at + FOOTER_SIZE, exact=True)
        if footer is None or not isinstance(footer.record, Footer):
            return self._summary
        pos = footer.record.summary_start
        data_end = pos - PREFIX - MIN_LENGTH[Opcode.DATA_END]
        if not len(MAGIC) <= data_end < pos < footer_at:
            return self._summary
        end, _ = self._parse(data_end, pos, exact=True)
        if end is None or not isinstance(end.record, DataEnd):
            return self._summary
        found: list[McapRecord] = []
        while pos < footer_at:
            rec, _ = self._parse(pos, footer_at, exact=False)
            if rec is None:
                pos = self._next_valid(pos, footer_at)
                continue
            if OPCODE_OF[type(rec.record)] not in SUMMARY_OPCODES:
                return self._summary
            found.append(rec.record)
            pos = rec.end
        self._summary = found
        return found

    @property
    def chunked(self) -> bool:
        """The file keeps its messages in chunks (its summary indexes chunks, or a chunk was read).

        Then a Message record outside a chunk is taken for damage: a record whose opcode
        was hit (a Message Index, 0x07, with one bit flipped is a Message, 0x05) would
        otherwise read as a message that was never logged.
        """
        if not self._chunked:
            self._chunked = any(isinstance(r, ChunkIndex) for r in self._summary_records())
        return self._chunked

    def crc32(self, start: int, end: int) -> int:
        """CRC32 of the bytes ``[start, end)`` (a DataEnd's or a Footer's CRC covers such a range)."""
        view = memoryview(self.mm)[start:end]
        try:
            return zlib.crc32(view)
        finally:
            view.release()
