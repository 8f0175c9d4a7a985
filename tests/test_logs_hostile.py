"""Damaged and foreign MCAP files through every `ecfleet log` command: one error line, never a traceback."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from ecfleet.logs import metadata as md
from ecfleet.logs import topics as tp

from support.cli import run_cli

COMMANDS = ("info", "plot", "export", "replay", "doctor", "recover")
# `plot` reads and checks every topic it draws before the first figure; drawing costs about a
# second per figure, so most files ask for an iteration that is never logged (the command
# then stops after reading) and these few draw all four figures.
DRAWN = {"no_config", "no_log_metadata", "measurement_nan", "summary_list"}
NEVER_LOGGED = str(2**31 - 1)

Meta = dict[str, dict[str, str]]
Payload = Callable[[str, int, bytes], bytes]


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory, request: pytest.FixtureRequest) -> Path:
    path = tmp_path_factory.mktemp("base") / "mission.mcap"
    seed = str(request.config.ecfleet_seed)  # type: ignore[attr-defined]
    argv = ["simulate", "--planner", "maxvar", "--no-reference", "--seed", seed, "--log", str(path)]
    assert run_cli(*argv)[0] == 0
    return path


def _rewrite(
    base: Path,
    out: Path,
    *,
    payload: Payload | None = None,
    schema_name: dict[str, str] | None = None,
    encoding: dict[str, str] | None = None,
    metadata: Callable[[Meta], Meta] | None = None,
    keep: Callable[[str], bool] = lambda topic: True,
) -> None:
    """Copy ``base`` with the mcap library's writer, changing one aspect of it."""
    with base.open("rb") as f:
        reader = make_reader(f)
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        messages = list(reader.iter_messages(log_time_order=False))
    writer = Writer(str(out))
    writer.start()
    for name, record in (metadata(meta) if metadata else meta).items():
        writer.add_metadata(name, record)
    ids: dict[str, int] = {}
    for schema, channel, message in messages:
        topic = channel.topic
        if not keep(topic):
            continue
        if topic not in ids:
            assert schema is not None
            name = (schema_name or {}).get(topic, schema.name)
            sid = writer.register_schema(name, schema.encoding, schema.data)
            enc = (encoding or {}).get(topic, channel.message_encoding)
            ids[topic] = writer.register_channel(topic, enc, sid)
        data = payload(topic, message.sequence, message.data) if payload else message.data
        writer.add_message(
            ids[topic], message.log_time, data, message.publish_time, message.sequence
        )
    writer.finish()


def _first(topic: str, data: bytes) -> Payload:
    """Replace the first message of ``topic`` by ``data``."""
    return lambda t, seq, old: data if (t, seq) == (topic, 1) else old


def _edit(topic: str, change: Callable[[dict], object]) -> Payload:
    """Apply ``change`` to the decoded first message of ``topic`` (it returns the new payload)."""

    def apply(t: str, seq: int, old: bytes) -> bytes:
        if (t, seq) != (topic, 1):
            return old
        return json.dumps(change(json.loads(old))).encode()

    return apply


def _set(key: str, value: object) -> Callable[[dict], object]:
    return lambda d: d | {key: value}


def _drop(key: str) -> Callable[[dict], object]:
    return lambda d: {k: v for k, v in d.items() if k != key}


def _config(change: Callable[[dict], object]) -> Callable[[Meta], Meta]:
    """Replace the config by ``change(config)`` with a matching checksum (a crafted, not damaged, log)."""

    def apply(meta: Meta) -> Meta:
        text = json.dumps(change(json.loads(meta[md.CONFIG]["json"])), sort_keys=True)
        return meta | {md.CONFIG: md.config_record(text)}

    return apply


def _log_meta(**fields: str) -> Callable[[Meta], Meta]:
    return lambda meta: meta | {md.LOG: meta[md.LOG] | fields}


def _foreign_cases() -> dict[str, dict]:
    """Foreign or crafted logs written with the mcap library: keyword arguments of :func:`_rewrite`."""
    cases: dict[str, dict] = {}
    for topic in (tp.ESTIMATE, tp.ITERATION, tp.MEASUREMENTS, tp.PARTITION):
        short = topic.strip("/").replace("/", "_")
        for label, data in (
            ("list", b"[1, 2]"),
            ("number", b"7"),
            ("null", b"null"),
            ("text", b'"x"'),
        ):
            cases[f"{short}_payload_{label}"] = {"payload": _first(topic, data)}
        cases[f"{short}_not_json"] = {"payload": _first(topic, b"\xff\xfe{")}
        cases[f"{short}_schema_name"] = {"schema_name": {topic: "acme.Other"}}
        cases[f"{short}_protobuf"] = {"encoding": {topic: "protobuf"}}
    cases |= {
        "measurement_k_text": {"payload": _edit(tp.MEASUREMENTS, _set("k", "abc"))},
        "measurement_k_fraction": {"payload": _edit(tp.MEASUREMENTS, _set("k", 1.5))},
        "measurement_no_value": {"payload": _edit(tp.MEASUREMENTS, _drop("value"))},
        "measurement_nan": {
            "payload": lambda t, s, d: (
                d.replace(b'"value":', b'"value":NaN,"x":') if t == tp.MEASUREMENTS else d
            )
        },
        "measurement_overflow": {
            "payload": lambda t, s, d: (
                d.replace(b'"north":', b'"north":1e999,"y":') if t == tp.MEASUREMENTS else d
            )
        },
        "iteration_no_k": {"payload": _edit(tp.ITERATION, _drop("k"))},
        "iteration_positions_text": {"payload": _edit(tp.ITERATION, _set("positions", "here"))},
        "grid_columns_zero": {"payload": _edit(tp.ESTIMATE, _set("column_count", 0))},
        "grid_columns_text": {"payload": _edit(tp.ESTIMATE, _set("column_count", "8"))},
        "grid_columns_prime": {"payload": _edit(tp.ESTIMATE, _set("column_count", 7919))},
        "grid_data_not_base64": {"payload": _edit(tp.ESTIMATE, _set("data", "***"))},
        "grid_cell_size_zero": {"payload": _edit(tp.ESTIMATE, _set("cell_size", {"x": 0, "y": 0}))},
        "grid_one_field": {
            "payload": _edit(tp.ESTIMATE, lambda d: d | {"fields": d["fields"][:1]})
        },
        "partition_bad_id": {
            "payload": _edit(
                tp.PARTITION,
                lambda d: d | {"entities": [e | {"id": "cell-x"} for e in d["entities"]]},
            )
        },
        "deeply_nested": {"payload": _first(tp.ITERATION, b"[" * 100_000 + b"]" * 100_000)},
        "start_time_text": {"metadata": _log_meta(start_time_ns="abc")},
        "start_time_fraction": {"metadata": _log_meta(start_time_ns="1.5")},
        "start_time_negative": {"metadata": _log_meta(start_time_ns="-3")},
        "no_log_metadata": {"metadata": lambda m: {k: v for k, v in m.items() if k != md.LOG}},
        "no_config": {"metadata": lambda m: {k: v for k, v in m.items() if k != md.CONFIG}},
        "config_list": {"metadata": lambda m: m | {md.CONFIG: md.config_record("[1, 2]")}},
        "config_not_json": {"metadata": lambda m: m | {md.CONFIG: md.config_record("{nope")}},
        "config_huge_estimator": {
            "metadata": _config(lambda c: c | {"estimator": c["estimator"] | {"grid_step": 6e-4}})
        },
        "config_huge_grid": {
            "metadata": _config(lambda c: c | {"estimator": c["estimator"] | {"grid_step": 1e-7}})
        },
        "config_unknown_table": {"metadata": _config(lambda c: c | {"acme": {}})},
        "config_other_grid": {
            "metadata": _config(lambda c: c | {"estimator": c["estimator"] | {"grid_step": 0.1}})
        },
        "summary_list": {"metadata": lambda m: m | {"summary": {"json": "[1]"}}},
        "writer_counts_text": {"metadata": lambda m: m | {"writer": {"dropped": "many"}}},
        "only_events": {"keep": lambda t: t == tp.EVENTS},
        "no_estimate": {"keep": lambda t: t != tp.ESTIMATE},
        "no_channels": {"keep": lambda t: False},
    }
    return cases


FOREIGN = _foreign_cases()


def _damaged(base: bytes, rng: np.random.Generator) -> dict[str, bytes]:
    """Truncations, bit flips and zero-filled regions of a finished log."""
    n = len(base)
    cases = {f"cut_{i}": base[: int(at)] for i, at in enumerate(rng.integers(9, n, size=16))}
    cases |= {f"cut_frac_{f}": base[: int(n * f)] for f in (0.001, 0.5, 0.999)}
    for i, at in enumerate(rng.integers(8, n, size=16)):
        flipped = bytearray(base)
        flipped[int(at)] ^= 1 << int(rng.integers(8))
        cases[f"flip_{i}"] = bytes(flipped)
    cut = int(rng.integers(n // 4, n))
    cases["zero_tail"] = base[:cut] + bytes(2 * 2**20)
    cases["zeroed_end"] = base[:cut] + bytes(n - cut)
    cases["zeroed_middle"] = base[: n // 3] + bytes(n // 3) + base[2 * (n // 3) :]
    cases["magic_only"] = base[:8]
    return cases


def _check_all_commands(path: Path, tmp: Path, draw: bool = False) -> None:
    # A command that hangs on a hostile file is caught by pytest-timeout (pyproject), not by a
    # timed assertion: durations are measured by benchmarks, never asserted.
    for cmd in COMMANDS:
        extra = {
            "plot": ["--out", str(tmp / "fig")] + ([] if draw else ["--iteration", NEVER_LOGGED]),
            "export": ["--topic", tp.ESTIMATE, "--out", str(tmp / "est.csv")],
            "recover": ["-o", str(tmp / "recovered.mcap")],
        }.get(cmd, [])
        rc, out, err = run_cli("log", cmd, str(path), *extra)
        assert "Traceback" not in err and "Traceback" not in out, (cmd, err)
        report = (cmd == "doctor" and rc == 1) or (cmd == "recover" and rc == 3)  # on stdout
        if rc != 0 and not (report and not err):
            assert err.startswith("ecfleet: error: ") and err.count("\n") == 1, (cmd, rc, err)


# The fast loop runs one case of each kind (a payload, a schema, an encoding, the metadata, the
# channels, one drawn); the slow tests all of them.
QUICK = {
    "ec_iteration_payload_list",
    "ec_estimate_not_json",
    "ec_measurements_schema_name",
    "ec_partition_protobuf",
    "grid_columns_prime",
    "deeply_nested",
    "start_time_text",
    "config_huge_grid",
    "no_channels",
    "no_config",
}


@pytest.mark.parametrize(
    "case", [c if c in QUICK else pytest.param(c, marks=pytest.mark.slow) for c in sorted(FOREIGN)]
)
def test_foreign_log(base: Path, tmp_path: Path, case: str) -> None:
    path = tmp_path / f"{case}.mcap"
    _rewrite(base, path, **FOREIGN[case])
    _check_all_commands(path, tmp_path, draw=case in DRAWN)


@pytest.mark.parametrize("sample", [6, pytest.param(None, marks=pytest.mark.slow)])
def test_damaged_logs(
    base: Path, tmp_path: Path, rng: np.random.Generator, sample: int | None
) -> None:
    """Every damaged case (slow), or ``sample`` of them drawn at random (the fast loop)."""
    cases = _damaged(base.read_bytes(), rng)
    assert len(cases) + len(FOREIGN) >= 70
    if sample is not None:
        cases = {k: cases[k] for k in rng.choice(sorted(cases), size=sample, replace=False)}
    for name, data in cases.items():
        path = tmp_path / f"{name}.mcap"
        path.write_bytes(data)
        _check_all_commands(path, tmp_path)


def test_the_fuzz_sees_errors(base: Path, tmp_path: Path) -> None:
    """The crafted cases do fail where they should: a foreign schema, a huge estimator, a bad k."""
    expect = {
        "ec_estimate_schema_name": ("replay", "acme.Other"),
        "config_huge_estimator": ("replay", "estimator"),
        "measurement_k_text": ("replay", "$.k"),
        "grid_columns_zero": ("plot", "column_count"),
        "start_time_text": ("info", "start_time_ns"),
        "ec_estimate_protobuf": ("export", "protobuf"),
    }
    for case, (cmd, needle) in expect.items():
        path = tmp_path / f"{case}.mcap"
        _rewrite(base, path, **FOREIGN[case])
        extra = ["--out", str(tmp_path / "f")] if cmd == "plot" else []
        extra += ["--topic", tp.ESTIMATE] if cmd == "export" else []
        rc, _, err = run_cli("log", cmd, str(path), *extra)
        assert rc != 0 and needle in err, (case, err)
