"""Mission-log review: the one-screen summary (`log info`) and per-topic export to CSV or NDJSON."""

from __future__ import annotations

import csv
import json
import re
from collections import defaultdict
from typing import Any, TextIO

import numpy as np

from ecfleet.logs import topics as tp
from ecfleet.logs.reader import MissionLogReader

_VEHICLE_TOPIC = re.compile(r"^/vehicle/([0-9]{1,9})/")
GAP_FACTOR = 3.0


def _time_gaps(times_ns: np.ndarray) -> dict[str, Any]:
    """Telemetry gaps longer than ``GAP_FACTOR`` times the median period."""
    if times_ns.size < 3:
        return {"median_period_s": None, "gaps": 0, "longest_gap_s": None, "gap_times_s": []}
    dt = np.diff(times_ns) / 1e9
    median = float(np.median(dt))
    big = np.flatnonzero(dt > GAP_FACTOR * median) if median > 0 else np.array([], dtype=int)
    return {
        "median_period_s": median,
        "gaps": int(big.size),
        "longest_gap_s": float(dt.max()) if dt.size else None,
        "gap_times_s": [float(x) for x in (times_ns[big] / 1e9)[:10]],
    }


def _sequence_gaps(seqs: list[int]) -> int:
    """Messages missing according to the per-channel sequence counter."""
    if len(seqs) < 2:
        return max(0, seqs[0] - 1) if seqs else 0
    s = np.sort(np.asarray(seqs, dtype=np.int64))
    return int(np.clip(np.diff(s) - 1, 0, None).sum() + max(0, s[0] - 1))


def _phases(reader: MissionLogReader) -> tuple[int, list[dict[str, Any]]]:
    """Distinct iterations and, per phase, its first/last k, start time and iteration count."""
    phases: dict[int, dict[str, Any]] = {}
    iterations: set[int] = set()
    if tp.ITERATION not in reader.topics:
        return 0, []
    for m in reader.messages(tp.ITERATION, log_time_order=False):
        k, phase, t = int(m.data["k"]), int(m.data["phase"]), reader.seconds(m.log_time)
        iterations.add(k)
        entry = phases.setdefault(
            phase, {"phase": phase, "first_k": k, "last_k": k, "start_s": t, "iterations": 0}
        )
        entry["first_k"], entry["last_k"] = min(entry["first_k"], k), max(entry["last_k"], k)
        entry["start_s"] = min(entry["start_s"], t)
        entry["iterations"] += 1
    return len(iterations), [phases[p] for p in sorted(phases)]


def info(reader: MissionLogReader) -> dict[str, Any]:
    """Everything `ecfleet log info` shows, as a JSON-able dict.

    Keys: ``path, start_time_ns, duration_s, messages, vehicles, autopilots`` (metadata: each
    vehicle's autopilot), ``topics`` (per topic: schema,
    count, rate_hz, sequence_gaps), ``iterations, phases`` (from /ec/iteration), ``summary``
    (metadata), ``dropped, failed, closed_cleanly`` (writer metadata) and ``vehicle_gaps``.
    Payloads are decoded only for ``/ec/iteration``, so foreign MCAP files can be summarised.
    """
    stats = reader.statistics
    start = reader.start_time_ns
    duration = (
        max(0, stats.message_end_time - stats.message_start_time) / 1e9
        if stats.message_count
        else 0.0
    )
    seqs: dict[str, list[int]] = defaultdict(list)
    telemetry_times: dict[int, list[int]] = defaultdict(list)
    for topic, log_time, sequence in reader.stamps():
        seqs[topic].append(sequence)
        match = _VEHICLE_TOPIC.match(topic)
        if match and topic.endswith("/telemetry"):
            telemetry_times[int(match.group(1))].append(log_time)
    n_iterations, phases = _phases(reader)
    counts: dict[str, int] = defaultdict(int)
    schemas: dict[str, str] = {}
    for cid, c in reader.channels.items():
        counts[c.topic] += stats.channel_message_counts.get(cid, 0)
        schema = reader.schemas.get(c.schema_id)
        schemas.setdefault(c.topic, schema.name if schema else "")
    topic_rows = [
        {
            "topic": topic,
            "schema": schemas[topic],
            "count": counts[topic],
            "rate_hz": counts[topic] / duration if duration > 0 else None,
            "sequence_gaps": _sequence_gaps(seqs.get(topic, [])),
        }
        for topic in sorted(counts)
    ]
    vehicles = sorted({int(v.group(1)) for t in counts if (v := _VEHICLE_TOPIC.match(t))})
    writer = reader.metadata().get("writer", {})
    return {
        "path": str(reader.path),
        "start_time_ns": start,
        "duration_s": duration,
        "messages": int(stats.message_count),
        "vehicles": vehicles,
        "autopilots": {str(v): name for v, name in reader.autopilots().items()},
        "topics": topic_rows,
        "iterations": n_iterations,
        "phases": phases,
        "summary": reader.final_summary(),
        "dropped": reader.writer_count("dropped"),
        "failed": reader.writer_count("failed"),
        "closed_cleanly": writer.get("clean") == "true" if writer else None,
        "vehicle_gaps": {
            str(v): _time_gaps(np.asarray(telemetry_times[v], dtype=np.int64)) for v in vehicles
        },
    }


def _vehicles_line(d: dict[str, Any]) -> str:
    """``1 (px4), 2 (ardupilot)``; bare ids for a log without autopilots."""
    autopilots = d.get("autopilots") or {}
    names = [
        f"{v} ({autopilots[str(v)]})" if str(v) in autopilots else str(v) for v in d["vehicles"]
    ]
    return ", ".join(names) or "none"


def format_info(d: dict[str, Any]) -> str:
    """Human-readable form of :func:`info`."""
    lines = [
        f"file       {d['path']}",
        f"duration   {d['duration_s']:.3f} s, {d['messages']} messages",
        f"vehicles   {_vehicles_line(d)}",
        "dropped    "
        + (
            str(d["dropped"])
            if d["dropped"] is not None
            else "unknown (no writer record: crashed or recovered log)"
        )
        + (f", {d['failed']} failed to encode" if d.get("failed") else ""),
        f"iterations {d['iterations']}",
    ]
    for p in d["phases"]:
        lines.append(
            f"  phase {p['phase']}: k {p['first_k']}..{p['last_k']} "
            f"({p['iterations']} iterations, from t={p['start_s']:.2f} s)"
        )
    lines.append("topics")
    for row in d["topics"]:
        rate = f"{row['rate_hz']:.2f} Hz" if row["rate_hz"] is not None else "-"
        gaps = f", {row['sequence_gaps']} missing by sequence" if row["sequence_gaps"] else ""
        lines.append(f"  {row['topic']:<24} {row['count']:>8}  {rate:>12}  {row['schema']}{gaps}")
    lines.append("telemetry gaps (> 3x median period)")
    for v, g in d["vehicle_gaps"].items():
        if g["median_period_s"] is None:
            lines.append(f"  vehicle {v}: too few samples")
        else:
            lines.append(
                f"  vehicle {v}: {g['gaps']} gaps, median period {g['median_period_s']:.3f} s, "
                f"longest {g['longest_gap_s']:.3f} s"
            )
    if d["summary"]:
        lines.append("summary")
        lines += [f"  {k:<28} {v}" for k, v in d["summary"].items()]
    else:
        lines.append("summary    none (the run did not finish)")
    return "\n".join(lines)


def flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    """Flatten nested dicts to ``a.b`` keys and lists to ``a.0`` keys."""
    out: dict[str, Any] = {}
    if isinstance(value, dict):
        for k, v in value.items():
            out.update(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            out.update(flatten(v, f"{prefix}.{i}" if prefix else str(i)))
    else:
        out[prefix] = value
    return out


def export(reader: MissionLogReader, topic: str, fmt: str, out: TextIO) -> int:
    """Write every message of ``topic`` to ``out`` as CSV or NDJSON; return the count.

    Each row carries ``time`` (controller s), ``log_time`` and ``publish_time`` (ns) and
    ``sequence`` before the payload; base64 blobs stay strings.
    """
    reader.require_topic(topic)
    rows, n = [], 0
    for m in reader.messages(topic, validated=False):
        n += 1
        head = {
            "time": reader.seconds(m.log_time),
            "log_time": m.log_time,
            "publish_time": m.publish_time,
            "sequence": m.sequence,
        }
        if fmt == "ndjson":
            out.write(json.dumps({**head, "topic": m.topic, "data": m.data}) + "\n")
        else:
            rows.append({**head, **flatten(m.data)})
    if fmt == "csv":
        columns: dict[str, None] = {}
        for row in rows:
            columns.update(dict.fromkeys(row))
        w = csv.DictWriter(out, fieldnames=list(columns), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    return n
