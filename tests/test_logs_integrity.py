"""Damaged logs are reported as damaged: zero-filled tails (read in linear time) and config checksums."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from ecfleet.logs import metadata as md
from ecfleet.logs.integrity import doctor
from ecfleet.logs.recover import recover
from ecfleet.logs.scan import zero_tail
from ecfleet.logs.writer import MissionLog
from ecfleet.records import Reading

from support.cli import run_cli

START = 1_700_000_000_000_000_000


@pytest.fixture
def crashed(tmp_path: Path, rng: np.random.Generator) -> Path:
    """A log cut inside its summary (the footer never written), as a crash leaves it."""
    whole = tmp_path / "whole.mcap"
    with MissionLog(whole, {"mission": {"name": "tail"}}, START) as log:
        for i in range(int(rng.integers(200, 2000))):
            log.reading(Reading(1, float(i), i, 0.001 * i, 0.0, 0.0, -10.0))
    with whole.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.chunk_indexes
    end = max(c.chunk_start_offset + c.chunk_length for c in summary.chunk_indexes)
    cut = tmp_path / "cut.mcap.part"
    cut.write_bytes(whole.read_bytes()[: end + 1])
    return cut


def test_zero_tail_is_skipped_and_reported(crashed: Path, tmp_path: Path) -> None:
    tailed = tmp_path / "tailed.mcap.part"
    tailed.write_bytes(crashed.read_bytes())
    with tailed.open("r+b") as f:
        f.truncate(crashed.stat().st_size + 8 * 2**20 + 123)
    assert zero_tail(tailed) == zero_tail(crashed) <= crashed.stat().st_size
    plain, tail = doctor(crashed), doctor(tailed)
    assert tail.messages == plain.messages > 0
    assert any("zero-filled tail" in p for p in tail.problems)
    assert not any("zero-filled tail" in p for p in plain.problems)
    saved = recover(tailed, tmp_path / "out.mcap")
    assert saved.lossy and "zeros" in saved.reason
    assert saved.messages == recover(crashed, tmp_path / "ref.mcap").messages
    assert doctor(tmp_path / "out.mcap").ok


def test_all_zero_file_after_the_magic(tmp_path: Path) -> None:
    path = tmp_path / "zeros.mcap"
    path.write_bytes(b"\x89MCAP0\r\n" + bytes(3 * 2**20))
    rc, out, err = run_cli("log", "recover", str(path))
    assert rc == 1 and err.startswith("ecfleet: error: ") and "nothing to recover" in err
    assert not doctor(path).ok


def _flip_config(src: Path, dst: Path, old: bytes, new: bytes) -> None:
    data = src.read_bytes()
    at = data.find(old)  # the config metadata comes before its attachment copy
    assert at > 0 and len(old) == len(new)
    dst.write_bytes(data[:at] + new + data[at + len(old) :])


@pytest.fixture(scope="module")
def mission(tmp_path_factory: pytest.TempPathFactory, request: pytest.FixtureRequest) -> Path:
    path = tmp_path_factory.mktemp("log") / "mission.mcap"
    seed = str(request.config.ecfleet_seed)  # type: ignore[attr-defined]
    argv = ["simulate", "--planner", "maxvar", "--no-reference", "--seed", seed, "--log", str(path)]
    assert run_cli(*argv)[0] == 0
    return path


def test_config_bit_flip_is_a_damaged_log(mission: Path, tmp_path: Path) -> None:
    assert doctor(mission).ok
    bad = tmp_path / "flipped.mcap"
    _flip_config(mission, bad, b'"grid_step": 0.05', b'"grid_step": 0.15')  # 0x30 -> 0x31
    report = doctor(bad)
    assert not report.ok and any("SHA-256" in p for p in report.problems)
    for cmd in ("replay", "plot"):
        extra = ["--out", str(tmp_path / "fig")] if cmd == "plot" else []
        rc, _, err = run_cli("log", cmd, str(bad), *extra)
        assert rc == 1 and err.count("\n") == 1, err
        assert "damaged log" in err and str(bad) in err


def test_config_without_its_checksum_in_a_version_2_log(mission: Path, tmp_path: Path) -> None:
    bad = tmp_path / "nosum.mcap"
    _flip_config(mission, bad, b"sha256", b"sha25X")
    assert any("lost its 'sha256'" in p for p in doctor(bad).problems)
    rc, _, err = run_cli("log", "replay", str(bad))
    assert rc == 1 and "damaged log" in err


def test_version_1_log_without_checksum_is_read(mission: Path, tmp_path: Path) -> None:
    """Logs written before the checksum still replay; doctor only warns."""
    with mission.open("rb") as f:
        reader = make_reader(f)
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        old = tmp_path / "v1.mcap"
        with old.open("wb") as out:
            w = Writer(out)
            w.start()
            w.add_metadata(md.LOG, meta[md.LOG] | {"version": "1"})
            w.add_metadata(md.CONFIG, {"json": meta[md.CONFIG]["json"]})
            channels: dict[int, int] = {}
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                assert schema is not None
                if channel.id not in channels:
                    sid = w.register_schema(schema.name, schema.encoding, schema.data)
                    channels[channel.id] = w.register_channel(
                        channel.topic, channel.message_encoding, sid
                    )
                w.add_message(
                    channels[channel.id],
                    message.log_time,
                    message.data,
                    message.publish_time,
                    message.sequence,
                )
            w.finish()
    report = doctor(old)
    assert report.ok and any("no checksum" in w for w in report.warnings)
    rc, out, err = run_cli("log", "replay", str(old), "--json")
    assert rc == 0, err
    assert json.loads(out)["max_rel_mean_diff"] < 1e-5
