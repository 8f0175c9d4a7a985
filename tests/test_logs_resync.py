"""`log recover` and `log doctor` resynchronise after damage: a damaged record costs only itself.

The logs are real mission logs written by :class:`MissionLog` (flushed on size only, so their
chunking does not depend on the machine) and every check reads them back with the ``mcap``
library, independently of the scan under test.
"""

from __future__ import annotations

import io
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.logs.integrity import doctor
from ecfleet.logs.recover import recover
from ecfleet.logs.writer import MissionLog
from ecfleet.records import FleetEvent, IterationRecord, Reading, Setpoint, Telemetry

from support.cli import run_cli

START = 1_700_000_000_000_000_000
VEHICLES = (1, 2, 3, 4, 5, 6, 7, 8)
Key = tuple[str, int, int, bytes]  # topic, sequence, log_time, payload


def _write_mission(path: Path, ticks: int, name: str = "resync") -> Path:
    """A mission's worth of records at 10 Hz for 8 vehicles: telemetry, fixes, readings,
    setpoints, measurements, iterations, posterior grids and events."""
    grid = QuadratureGrid.from_domain(Domain.square(100.0), 5.0)
    config = {"mission": {"name": name}}
    # Flushed on size only (512 KiB chunks), so the chunks are the same on any machine.
    with MissionLog(path, config, START, flush_interval=1e9, queue_size=10**7) as log:
        for tick in range(ticks):
            t = 0.1 * tick
            for v in VEHICLES:
                n, e = 10.0 * v + 0.01 * tick, 5.0 + 0.02 * tick
                lat, lon = 45.4 + 1e-6 * n, 11.8 + 1e-6 * e
                log.telemetry(
                    Telemetry(v, t, 100 * tick, n, e, -10.0, 0.5, 0.25, 0.0, lat, lon, 40.0,
                              "OFFBOARD", True, "IN_AIR", True)
                )  # fmt: skip
                log.reading(Reading(v, 1.0 + 0.001 * tick, 100 * tick, t, n, e, -10.0))
            if tick % 10:
                continue
            k = tick // 10 + 1
            pos = np.array([[10.0 * v, 5.0] for v in VEHICLES])
            for v in VEHICLES:
                log.setpoint(t, Setpoint(v, 10.0 * v + 1, 6.0, -10.0), False)
                log.measurement(t, k, v, pos[v - 1], 1.0 + 0.01 * v)
            record = IterationRecord(
                k, 1, False, 0.5, 0.3, 0.2, 0.1, 1.5, VEHICLES, pos, pos + 1.0, 8 * k
            )
            log.iteration(t, record)
            if k % 5 == 0:
                mean, var = np.linspace(0, 1, len(grid)), np.linspace(1, 0, len(grid))
                log.estimate(t, k, grid, mean, var)
                log.event(FleetEvent(t, "info", "progress", f"iteration {k}"))
    return path


def _chunks(path: Path) -> list[tuple[int, int, set[Key]]]:
    """(start, end, messages) of every chunk, in file order, read by the mcap library."""
    data = path.read_bytes()
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    topics = {c.id: c.topic for c in summary.channels.values()}
    out = []
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        start, end = ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length
        chunk = Chunk.read(ReadDataStream(io.BytesIO(data[start + 9 : end])))
        records = breakup_chunk(chunk, validate_crc=True)
        keys = {
            (topics[r.channel_id], r.sequence, r.log_time, r.data)
            for r in records
            if isinstance(r, Message)
        }
        out.append((start, end, keys))
    return out


def _messages(path: Path) -> list[Key]:
    """Every message of a finished file, read through its index by the mcap library."""
    with path.open("rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None
        return [
            (ch.topic, m.sequence, m.log_time, m.data)
            for _, ch, m in reader.iter_messages(log_time_order=False)
        ]


@pytest.fixture(scope="module")
def seven(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished mission log of seven chunks."""
    path = _write_mission(tmp_path_factory.mktemp("seven") / "mission.mcap", 500)
    assert len(_chunks(path)) == 7
    return path


@pytest.fixture(scope="module")
def small(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished mission log of three chunks (for the fuzz: doctor reads every payload)."""
    path = _write_mission(tmp_path_factory.mktemp("small") / "mission.mcap", 170)
    assert len(_chunks(path)) == 3
    return path


def _footer(data: bytes) -> tuple[int, int, int]:
    """Offset of the Footer record, its summary_start and summary_offset_start."""
    at = len(data) - 8 - 29
    opcode, length, summary_start, offsets_start = struct.unpack_from("<BQQQ", data, at)
    assert (opcode, length) == (0x02, 20)
    return at, summary_start, offsets_start


def _summary_groups(data: bytes) -> dict[int, tuple[int, int]]:
    """Summary Offset records: opcode of a group -> (start, length)."""
    footer_at, _, pos = _footer(data)
    groups = {}
    while pos < footer_at:
        opcode, length, group, start, size = struct.unpack_from("<BQBQQ", data, pos)
        assert (opcode, length) == (0x0E, 17)
        groups[group] = (start, size)
        pos += 9 + length
    return groups


def _flip(data: bytes, at: int, bit: int) -> bytes:
    out = bytearray(data)
    out[at] ^= 1 << bit
    return bytes(out)


def _check_recovered(out: Path, chunks: list[tuple[int, int, set[Key]]], spared: set[int]) -> int:
    """The recovered file holds only original messages, once each, and all of the ``spared``
    chunks' (their indices); returns its message count."""
    got = _messages(out)
    originals = set().union(*(keys for _, _, keys in chunks))
    assert len(set(got)) == len(got), "a message recovered twice"
    assert set(got) <= originals, "a recovered message is not one of the originals"
    for i in spared:
        missing = chunks[i][2] - set(got)
        assert not missing, f"{len(missing)} messages of intact chunk {i} not recovered"
    return len(got)


# ------------------------------------------------------------------------------- acceptance
def test_a_flipped_bit_in_the_second_of_seven_chunks_costs_that_chunk_only(
    seven: Path, tmp_path: Path, rng: np.random.Generator
) -> None:
    chunks = _chunks(seven)
    total = sum(len(k) for _, _, k in chunks)
    start, end, _ = chunks[1]
    at = int(rng.integers(start + 64, end))  # inside the second chunk's compressed records
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(_flip(seven.read_bytes(), at, int(rng.integers(8))))

    rc, out, err = run_cli("log", "recover", str(bad), "-o", str(tmp_path / "out.mcap"))
    assert rc in (0, 3) and not err, err
    got = _check_recovered(tmp_path / "out.mcap", chunks, {0, 2, 3, 4, 5, 6})
    assert got >= 0.8 * total
    if got < total:
        assert rc == 3 and f"of {total} messages" in out
        assert f"skipped bytes {start}-{end} ({end - start} B)" in out

    rc, out, err = run_cli("log", "doctor", str(bad))
    assert "cut short" not in out and not err
    report = doctor(bad)
    assert all(start <= s.start < s.end <= end for s in report.skipped)
    if got < total:
        assert rc == 1 and not report.ok and report.skipped
        assert report.messages == got and report.chunks == 6


# -------------------------------------------------------------------- headers and magic
@pytest.mark.parametrize("length", ["huge", "past_end", "short", "long", "zero"])
def test_bad_length_in_the_first_chunk_loses_nothing(
    small: Path, tmp_path: Path, length: str
) -> None:
    """The chunk is read by its own fields (its CRC vouches for them), and so is the rest."""
    chunks = _chunks(small)
    start, end, _ = chunks[0]
    data = small.read_bytes()
    true = end - start - 9
    value = {
        "huge": 2**62,
        "past_end": len(data),
        "short": true - 5,
        "long": true + 3,
        "zero": 0,
    }[length]
    bad = tmp_path / "length.mcap"
    bad.write_bytes(data[: start + 1] + struct.pack("<Q", value) + data[start + 9 :])
    result = recover(bad, tmp_path / "out.mcap")
    assert _check_recovered(result.out, chunks, set(range(3))) == result.messages
    assert not result.lossy
    report = doctor(bad)
    assert not report.ok and any("length field" in p for p in report.problems)
    assert not any("cut short" in p for p in report.problems)


@pytest.mark.parametrize("damage", ["zeroed", "one_bit", "removed"])
def test_missing_or_damaged_magic_loses_nothing(small: Path, tmp_path: Path, damage: str) -> None:
    data = small.read_bytes()
    bad = tmp_path / f"{damage}.mcap"
    bad.write_bytes(
        {"zeroed": bytes(8) + data[8:], "one_bit": _flip(data, 3, 2), "removed": data[8:]}[damage]
    )
    result = recover(bad, tmp_path / "out.mcap")
    assert not result.lossy and result.messages == result.expected
    assert _check_recovered(result.out, _chunks(small), set(range(3))) == result.expected
    report = doctor(bad)
    assert not report.ok and any("MCAP magic" in p for p in report.problems)
    rc, _, err = run_cli("log", "info", str(bad))
    assert rc == 1 and err.count("\n") == 1 and "log recover" in err, err


def test_damaged_summary_section_is_reported_and_rebuilt(
    small: Path, tmp_path: Path, rng: np.random.Generator
) -> None:
    """Any flip after the DataEnd record (summary, Footer, trailing magic) costs no message."""
    data = small.read_bytes()
    _, summary_start, _ = _footer(data)
    data_end = summary_start - 13  # DataEnd: opcode, length, a uint32 CRC
    assert data[data_end] == 0x0F
    chunks = _chunks(small)
    total = sum(len(k) for _, _, k in chunks)
    for i, at in enumerate(rng.integers(summary_start, len(data), size=6)):
        bad = tmp_path / f"summary{i}.mcap"
        bad.write_bytes(_flip(data, int(at), int(rng.integers(8))))
        result = recover(bad, tmp_path / f"out{i}.mcap")
        assert not result.lossy, (int(at), result.reason)
        assert _check_recovered(result.out, chunks, set(range(3))) == total
        report = doctor(bad)
        assert not report.ok, int(at)
        assert not any("cut short" in p for p in report.problems), report.problems


# ------------------------------------------------------------------------ random damage
def _fuzz(path: Path, tmp_path: Path, rng: np.random.Generator, cases: int) -> None:
    data = path.read_bytes()
    chunks = _chunks(path)
    for i in range(cases):
        at, bit = int(rng.integers(len(data))), int(rng.integers(8))
        bad = tmp_path / f"flip{i}.mcap"
        bad.write_bytes(_flip(data, at, bit))
        spared = {j for j, (s, e, _) in enumerate(chunks) if not s <= at < e}
        result = recover(bad, tmp_path / f"out{i}.mcap")
        got = _check_recovered(result.out, chunks, spared)
        assert got == result.messages, (at, bit)
        report = doctor(bad)
        assert not any("cut short" in p for p in report.problems), (at, bit, report.problems)
        if result.lossy:
            assert not report.ok, (at, bit)


# A few flips in the fast loop, the full fuzz among the slow tests.
@pytest.mark.parametrize("cases", [4, pytest.param(40, marks=pytest.mark.slow)])
def test_random_bit_flips_never_cost_an_intact_chunk(
    small: Path, tmp_path: Path, rng: np.random.Generator, cases: int
) -> None:
    """One flipped bit anywhere: no traceback, only original messages, every intact chunk back."""
    _fuzz(small, tmp_path, rng, cases=cases)


def test_several_damaged_ranges_are_each_skipped(
    small: Path, tmp_path: Path, rng: np.random.Generator
) -> None:
    """Zeroed runs in every chunk but the second: that chunk comes back, and nothing made up."""
    data = bytearray(small.read_bytes())
    chunks = _chunks(small)
    for i, (start, end, _) in enumerate(chunks):
        if i != 1:
            at, n = int(rng.integers(start, end - 64)), int(rng.integers(1, 64))
            data[at : at + n] = bytes(n)
    bad = tmp_path / "zeroed.mcap"
    bad.write_bytes(bytes(data))
    result = recover(bad, tmp_path / "out.mcap")
    assert result.lossy and len(result.skipped) >= 1
    _check_recovered(result.out, chunks, {1})


# ------------------------------------------------------------------- logs that don't fit
def test_two_concatenated_logs_fail_doctor(seven: Path, small: Path, tmp_path: Path) -> None:
    first = seven.read_bytes()
    both = tmp_path / "both.mcap"
    both.write_bytes(first + small.read_bytes())
    rc, _, _ = run_cli("log", "info", str(both))
    assert rc == 1  # what doctor must catch: an indexed reader cannot read the pair
    report = doctor(both)
    assert not report.ok
    assert any(f"second MCAP file starts at offset {len(first)}" in p for p in report.problems)
    result = recover(both, tmp_path / "out.mcap")
    assert result.lossy and "second MCAP file" in result.skipped[-1].reason
    chunks = _chunks(seven)
    assert _check_recovered(result.out, chunks, set(range(7))) == sum(len(k) for _, _, k in chunks)


def test_unfinished_log_with_another_appended_fails_doctor(
    seven: Path, small: Path, tmp_path: Path
) -> None:
    chunks = _chunks(seven)
    cut = seven.read_bytes()[: chunks[3][1] + 100]  # three chunks, a fourth cut short
    both = tmp_path / "both.mcap"
    both.write_bytes(cut + small.read_bytes())
    report = doctor(both)
    assert any(f"second MCAP file starts at offset {len(cut)}" in p for p in report.problems)
    result = recover(both, tmp_path / "out.mcap")
    assert result.lossy
    assert _check_recovered(result.out, chunks, {0, 1, 2, 3}) == sum(
        len(k) for _, _, k in chunks[:4]
    )


@pytest.mark.parametrize("crc", ["recomputed", "stale"])
def test_shifted_chunk_index_fails_doctor(seven: Path, tmp_path: Path, crc: str) -> None:
    data = bytearray(seven.read_bytes())
    footer_at, summary_start, _ = _footer(bytes(data))
    first_index = _summary_groups(bytes(data))[0x08][0]  # the first Chunk Index record
    field = first_index + 9 + 16  # its chunk_start_offset, after two timestamps
    (offset,) = struct.unpack_from("<Q", data, field)
    struct.pack_into("<Q", data, field, offset + 17)
    if crc == "recomputed":  # a consistent summary pointing at the wrong place
        struct.pack_into(
            "<I", data, footer_at + 25, zlib.crc32(data[summary_start : footer_at + 25])
        )
    bad = tmp_path / "shifted.mcap"
    bad.write_bytes(bytes(data))
    rc, _, _ = run_cli("log", "info", str(bad))
    assert rc == 1  # what doctor must catch
    report = doctor(bad)
    assert not report.ok
    assert any(f"chunk index points at offset {offset + 17}" in p for p in report.problems)
    assert any("fails its CRC" in p for p in report.problems) == (crc == "stale")
    result = recover(bad, tmp_path / "out.mcap")
    assert not result.lossy and result.messages == result.expected
    assert run_cli("log", "info", str(result.out))[0] == 0
