"""Mission-log throughput, end to end (method call to bytes on disk): readings/s and grids/s.

``--fsync`` times ``[log] fsync = true`` against the default side by side instead.
``--sdk`` times today's MCAP writer against foxglove-sdk's, side by side, and crashes each.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from functools import partial
from pathlib import Path

import numpy as np

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.logs.writer import MissionLog
from ecfleet.records import Reading

START = 1_700_000_000_000_000_000


def bench_readings(path: Path, n: int) -> dict[str, float]:
    """Log ``n`` readings (8 vehicles) and close; rate over the whole call-to-disk time."""
    readings = [
        Reading(1 + i % 8, 0.5 * i, 10 * i, 0.01 * i, 1.0 + i % 97, 2.0, -10.0) for i in range(n)
    ]
    t0 = time.perf_counter()
    with MissionLog(path, {"bench": "readings"}, START, queue_size=n + 1) as log:
        for r in readings:
            log.reading(r)
        t_calls = time.perf_counter() - t0
    elapsed = time.perf_counter() - t0
    return {
        "rate": n / elapsed,
        "call_rate": n / t_calls,
        "dropped": log.dropped,
        "bytes": path.stat().st_size,
    }


def bench_grids(path: Path, n: int, rng: np.random.Generator) -> dict[str, float]:
    """Log ``n`` posterior grids with G = 400 points (mean + variance FLOAT32) and close."""
    grid = QuadratureGrid.from_domain(Domain.square(100.0), 5.0)
    assert len(grid) == 400
    mean, var = rng.normal(size=400), rng.uniform(size=400)
    t0 = time.perf_counter()
    with MissionLog(path, {"bench": "grids"}, START, queue_size=n + 1) as log:
        for k in range(n):
            log.estimate(float(k), k, grid, mean + 0.01 * k, var)
    elapsed = time.perf_counter() - t0
    return {"rate": n / elapsed, "dropped": log.dropped, "bytes": path.stat().st_size}


def bench_fsync(tmp: Path, n: int, interval: float, runs: int) -> dict[str, float]:
    """``n`` readings flushed every ``interval`` s, with and without ``os.fsync`` per flush.

    Runs alternate (off, on, off, on, ...) so that a change of machine load hits both.
    Returns the median end-to-end rates, their ratio (off / on: the slow-down) and the
    extra wall time per fsync, ms.
    """
    from ecfleet.logs.reader import MissionLogReader

    rows: dict[bool, list[tuple[float, int]]] = {False: [], True: []}
    for i in range(runs):
        for fsync in (False, True):
            path = tmp / f"fsync{i}-{fsync}.mcap"
            t0 = time.perf_counter()
            with MissionLog(
                path,
                {"bench": "fsync"},
                START,
                flush_interval=interval,
                fsync=fsync,
                queue_size=n + 1,
            ) as log:
                for j in range(n):
                    log.reading(Reading(1 + j % 8, 0.5 * j, 10 * j, 0.01 * j, 1.0, 2.0, -10.0))
            elapsed = time.perf_counter() - t0
            with MissionLogReader(path) as reader:
                count = int(reader.metadata()["writer"].get("fsyncs", "0"))
            rows[fsync].append((elapsed, count))
    off = statistics.median(t for t, _ in rows[False])
    on = statistics.median(t for t, _ in rows[True])
    fsyncs = statistics.median(c for _, c in rows[True])
    return {
        "flush_interval_s": interval,
        "readings_per_s_off": n / off,
        "readings_per_s_on": n / on,
        "slowdown_ratio": on / off,
        "fsyncs_per_run": fsyncs,
        "ms_per_fsync": 1e3 * (on - off) / max(fsyncs, 1),
    }


def _sdk_payloads(n: int, rng: np.random.Generator) -> dict[str, list[bytes]]:
    """``n`` readings and ``n // 50`` posterior grids encoded as the mission log encodes them."""
    from ecfleet.logs import scenes, topics

    grid = QuadratureGrid.from_domain(Domain.square(100.0), 5.0)
    mean, var = rng.normal(size=len(grid)), rng.uniform(size=len(grid))
    readings = [
        topics.reading_payload(Reading(1 + i % 8, 0.5 * i, 10 * i, 0.01 * i, 1.0, 2.0, -10.0), i)
        for i in range(n)
    ]
    grids = [scenes.grid_payload(k, grid, mean + 0.01 * k, var, k) for k in range(n // 50)]
    dumps = partial(json.dumps, separators=(",", ":"), allow_nan=False)
    return {
        topics.READINGS: [dumps(p).encode() for p in readings],
        topics.ESTIMATE: [dumps(p).encode() for p in grids],
    }


def _write_mcap(path: Path, payloads: dict[str, list[bytes]], crash: bool = False) -> None:
    """Today's writer (mcap.writer.Writer, the MissionLog settings), flushed every second."""
    from mcap.writer import CompressionType, Writer

    from ecfleet.logs.schemas import schema_bytes
    from ecfleet.logs.topics import schema_of

    w = Writer(str(path), chunk_size=512 * 1024, compression=CompressionType.ZSTD)
    w.start(profile="", library="bench")
    w.add_metadata("log", {"format": "bench"})
    ids = {
        t: w.register_channel(
            t, "json", w.register_schema(schema_of(t), "jsonschema", schema_bytes(schema_of(t)))
        )
        for t in payloads
    }
    next_flush = time.monotonic() + 1.0
    for i, t, data in _interleaved(payloads):
        w.add_message(ids[t], START + i, data, START + i, i + 1)
        if time.monotonic() >= next_flush:
            w.flush()
            next_flush += 1.0
    w.flush()
    if crash:
        os._exit(1)
    w.add_metadata("summary", {"json": "{}"})
    w.finish()


def _write_sdk(path: Path, payloads: dict[str, list[bytes]], crash: bool = False) -> None:
    """foxglove-sdk's MCAP writer with the same schemas, chunking and one-second flushes."""
    import foxglove

    from ecfleet.logs.schemas import schema_bytes
    from ecfleet.logs.topics import schema_of

    ctx = foxglove.Context()
    # One compression thread, as today's writer: the controller shares the cores.
    options = foxglove.mcap.MCAPWriteOptions(
        chunk_size=512 * 1024, profile="", compression_threads=0
    )
    w = foxglove.open_mcap(path, context=ctx, writer_options=options)
    w.write_metadata("log", {"format": "bench"})
    channels = {
        t: foxglove.Channel(
            t,
            schema=foxglove.Schema(
                name=schema_of(t), encoding="jsonschema", data=schema_bytes(schema_of(t))
            ),
            message_encoding="json",
            context=ctx,
        )
        for t in payloads
    }
    next_flush = time.monotonic() + 1.0
    for i, t, data in _interleaved(payloads):
        channels[t].log(data, log_time=START + i)
        if time.monotonic() >= next_flush:
            w.flush()
            next_flush += 1.0
    w.flush()
    if crash:
        os._exit(1)
    w.write_metadata("summary", {"json": "{}"})
    w.close()


def _interleaved(payloads: dict[str, list[bytes]]) -> list[tuple[int, str, bytes]]:
    """(index, topic, payload) with the grids spread evenly between the readings."""
    readings, grids = payloads["/readings"], payloads["/ec/estimate"]
    every = max(1, len(readings) // max(1, len(grids)))
    out: list[tuple[int, str, bytes]] = []
    g = iter(grids)
    for i, data in enumerate(readings):
        out.append((len(out), "/readings", data))
        if i % every == every - 1 and (grid := next(g, None)) is not None:
            out.append((len(out), "/ec/estimate", grid))
    return out


def bench_sdk(tmp: Path, n: int, runs: int) -> dict[str, float]:
    """Today's MCAP writer against foxglove-sdk's, same payloads, then a crash of each.

    Runs alternate (mcap, sdk, mcap, ...) so that load changes hit both. The crash is a
    child process killed by ``os._exit`` after its last one-second flush, no close: what
    ``ecfleet log recover`` gets back from each file, against what was written.
    """
    import multiprocessing

    from mcap.reader import make_reader

    from ecfleet.logs.recover import recover

    payloads = _sdk_payloads(n, np.random.default_rng(0))
    total = sum(len(v) for v in payloads.values())
    writers = {"mcap": _write_mcap, "sdk": _write_sdk}
    times: dict[str, list[tuple[float, float]]] = {k: [] for k in writers}
    sizes: dict[str, int] = {}
    for i in range(runs):
        for name, write in writers.items():
            path = tmp / f"{name}{i}.mcap"
            t0, c0 = time.perf_counter(), time.process_time()
            write(path, payloads)
            times[name].append((time.perf_counter() - t0, time.process_time() - c0))
            sizes[name] = path.stat().st_size
    out: dict[str, float] = {"messages": total, "runs": runs}
    for name, write in writers.items():
        out[f"{name}_msg_per_s"] = total / statistics.median(t for t, _ in times[name])
        out[f"{name}_msg_per_cpu_s"] = total / statistics.median(c for _, c in times[name])
        out[f"{name}_bytes_per_msg"] = sizes[name] / total
        part = tmp / f"{name}-crash.mcap.part"
        child = multiprocessing.get_context("fork").Process(
            target=write, args=(part, payloads, True)
        )
        child.start()
        child.join()
        with (tmp / f"{name}0.mcap").open("rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None and summary.statistics is not None
        out[f"{name}_summary_messages"] = summary.statistics.message_count
        out[f"{name}_summary_metadata"] = len(summary.metadata_indexes)
        out[f"{name}_crash_recovered"] = recover(
            part, tmp / f"{name}-crash.recovered.mcap"
        ).messages
    out["sdk_over_mcap_rate"] = out["sdk_msg_per_s"] / out["mcap_msg_per_s"]
    out["sdk_over_mcap_cpu_rate"] = out["sdk_msg_per_cpu_s"] / out["mcap_msg_per_cpu_s"]
    return out


def bench_zero_tail(tmp: Path, n: int, tail_mb: int) -> dict[str, float]:
    """`doctor` and `recover` on a crashed log (``n`` readings) with and without a zero tail.

    A crash after the file grew but before its pages were written leaves zeros; the ratio
    (with tail / without) shows what the tail costs beyond one read of it.
    """
    from ecfleet.logs.integrity import doctor
    from ecfleet.logs.recover import recover

    log = MissionLog(tmp / "crash.mcap", {"bench": "zero-tail"}, START, queue_size=n + 1)
    log.__enter__()
    for i in range(n):
        log.reading(Reading(1, float(i), i, 0.001 * i, 0.0, 0.0, -10.0))
    log.close()
    whole = (tmp / "crash.mcap").read_bytes()
    cut = tmp / "cut.mcap.part"
    cut.write_bytes(whole[: len(whole) - 100])  # no summary: a crashed log
    tailed = tmp / "tailed.mcap.part"
    with tailed.open("wb") as f:
        f.write(cut.read_bytes())
        f.truncate(cut.stat().st_size + tail_mb * 2**20)  # a sparse run of zeros
    times = {}
    for name, path in (("cut", cut), ("tailed", tailed)):
        t0 = time.perf_counter()
        doctor(path)
        t1 = time.perf_counter()
        recover(path, tmp / f"{name}.recovered.mcap")
        times[name] = (t1 - t0, time.perf_counter() - t1)
    return {
        "tail_mb": tail_mb,
        "doctor_s": times["tailed"][0],
        "recover_s": times["tailed"][1],
        "doctor_ratio": times["tailed"][0] / times["cut"][0],
        "recover_ratio": times["tailed"][1] / times["cut"][1],
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--readings", type=int, default=100_000)
    parser.add_argument("--grids", type=int, default=2_000)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--json", action="store_true")
    parser.add_argument(
        "--zero-tail",
        type=int,
        metavar="MB",
        help="only time doctor/recover on a crashed log ending in MB of zeros, against no tail",
    )
    parser.add_argument(
        "--fsync",
        type=float,
        nargs="*",
        metavar="S",
        help="only time fsync per flush against none, at these flush intervals (default 1 0.01)",
    )
    parser.add_argument(
        "--sdk",
        action="store_true",
        help="only time today's MCAP writer against foxglove-sdk's (readings + 1 grid per 50)",
    )
    args = parser.parse_args()
    if args.sdk:
        with tempfile.TemporaryDirectory() as tmp:
            row = bench_sdk(Path(tmp), args.readings, args.runs)
        print(json.dumps(row) if args.json else "  ".join(f"{k} {v:.4g}" for k, v in row.items()))
        return 0
    if args.fsync is not None:
        with tempfile.TemporaryDirectory() as tmp:
            rows = [
                bench_fsync(Path(tmp), args.readings, interval, args.runs)
                for interval in args.fsync or [1.0, 0.01]
            ]
        for row in rows:
            print(
                json.dumps(row) if args.json else "  ".join(f"{k} {v:.4g}" for k, v in row.items())
            )
        return 0
    if args.zero_tail is not None:
        with tempfile.TemporaryDirectory() as tmp:
            tail = bench_zero_tail(Path(tmp), args.readings, args.zero_tail)
        print(json.dumps(tail) if args.json else "  ".join(f"{k} {v:.3g}" for k, v in tail.items()))
        return 0
    rng = np.random.default_rng(0)
    runs: dict[str, list[dict[str, float]]] = {"readings": [], "grids": []}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.runs):
            runs["readings"].append(bench_readings(Path(tmp) / f"r{i}.mcap", args.readings))
            runs["grids"].append(bench_grids(Path(tmp) / f"g{i}.mcap", args.grids, rng))
    result = {
        "readings_per_s": statistics.median(r["rate"] for r in runs["readings"]),
        "reading_calls_per_s": statistics.median(r["call_rate"] for r in runs["readings"]),
        "grids_per_s": statistics.median(r["rate"] for r in runs["grids"]),
        "dropped": sum(r["dropped"] for v in runs.values() for r in v),
        "readings": args.readings,
        "grids": args.grids,
        "runs": args.runs,
        "bytes_per_reading": runs["readings"][0]["bytes"] / args.readings,
        "bytes_per_grid": runs["grids"][0]["bytes"] / args.grids,
    }
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"readings  {result['readings_per_s']:>10.0f} msg/s end to end (calls return at "
            f"{result['reading_calls_per_s']:.0f}/s), {result['bytes_per_reading']:.1f} B each on disk"
        )
        print(
            f"grids     {result['grids_per_s']:>10.0f} msg/s end to end (G=400, mean+variance float32), "
            f"{result['bytes_per_grid']:.0f} B each on disk"
        )
        print(f"dropped   {result['dropped']}   (median of {args.runs} runs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
