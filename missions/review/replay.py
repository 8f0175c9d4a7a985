"""Replay: rebuild the posterior from the logged measurements and the logged config alone, and compare."""

from __future__ import annotations

from typing import Any

import numpy as np

from ecfleet.estimation.learning import LearningGP
from ecfleet.logs import topics as tp
from ecfleet.logs.errors import LogFileError
from ecfleet.logs.reader import LogMessage, MissionLogReader
from ecfleet.missions.files.build import build_model
from ecfleet.missions.review.logged import logged_spec


def _last(reader: MissionLogReader, topic: str) -> LogMessage:
    last = None
    for m in reader.messages(topic):
        last = m
    if last is None:
        raise LogFileError(reader.path, f"topic {topic} has no messages")
    return last


def _up_to(last: LogMessage, m: LogMessage) -> bool:
    """Whether ``m`` (a record with an iteration ``k``) is part of the estimate ``last``."""
    return m.log_time <= last.log_time and m.data["k"] <= int(last.data.get("k", -1))


def _batches(reader: MissionLogReader, last: LogMessage) -> dict[int, list[tuple[float, ...]]]:
    """Logged measurements ``(north, east, value)`` by iteration, up to the estimate ``last``."""
    by_k: dict[int, list[tuple[float, ...]]] = {}
    for m in reader.messages(tp.MEASUREMENTS):
        if _up_to(last, m):
            by_k.setdefault(m.data["k"], []).append(
                (m.data["north"], m.data["east"], m.data["value"])
            )
    return by_k


def _refits(reader: MissionLogReader, last: LogMessage) -> set[int]:
    """The iterations, up to the estimate ``last``, after whose readings the planner refitted."""
    return {
        int(m.data["k"])
        for m in reader.messages(tp.ITERATION)
        if m.data.get("refitted") and _up_to(last, m)
    }


def replay(reader: MissionLogReader) -> dict[str, Any]:
    """Refit the estimator on ``/ec/measurements`` and compare with the last ``/ec/estimate``.

    The estimator is built from the logged config by the mission-file reader
    (:func:`~ecfleet.missions.files.config.parse_mission` and
    :func:`~ecfleet.missions.files.build.build_model`), so the same validation applies.
    Measurements are fed in iteration order, one ``update`` per iteration ``k``, up to and
    including the ``k`` of the last logged estimate; a learned prior is fitted again after
    the readings of every iteration whose ``/ec/iteration`` record says ``refitted``, as the
    planner did.

    Returns
    -------
    result : dict
        ``k, measurements, grid_points, estimator, max_abs_mean_diff, max_abs_variance_diff,
        max_rel_mean_diff, max_rel_variance_diff`` and ``note`` (the logged grid is FLOAT32,
        so differences of order 1e-7 relative are rounding, not disagreement).

    Raises
    ------
    LogFileError, LogUsageError, ConfigError
        One-line errors for a damaged or foreign log, a missing topic or an invalid config.
    """
    reader.require_topic(tp.ESTIMATE)
    reader.require_topic(tp.MEASUREMENTS)
    spec = logged_spec(reader)
    if spec is None:
        raise LogFileError(reader.path, "no 'config' metadata: cannot rebuild the estimator")
    last = _last(reader, tp.ESTIMATE)
    by_k = _batches(reader, last)
    mean_lat, var_lat = reader.grid(last)
    model = build_model(spec)
    grid, estimator = model.grid, model.estimator
    if mean_lat.shape != grid.shape:
        raise LogFileError(
            reader.path, f"logged grid is {mean_lat.shape}, the config gives {grid.shape}"
        )
    refits = _refits(reader, last)
    n = 0
    for k in sorted(set(by_k) | refits):
        arr = np.asarray(by_k.get(k, []), dtype=np.float64).reshape(-1, 3)
        estimator.update(arr[:, :2], arr[:, 2])
        n += arr.shape[0]
        if k in refits and isinstance(estimator, LearningGP):
            estimator.refit()
    idx = np.asarray(grid.index)
    logged_mean = mean_lat[idx[:, 0], idx[:, 1]].astype(np.float64)
    logged_var = var_lat[idx[:, 0], idx[:, 1]].astype(np.float64)
    mean = np.asarray(estimator.mean_, dtype=np.float64)
    var = np.asarray(estimator.variance_, dtype=np.float64)
    dm, dv = np.abs(mean - logged_mean), np.abs(var - logged_var)
    return {
        "k": int(last.data.get("k", -1)),
        "measurements": n,
        "grid_points": int(idx.shape[0]),
        "estimator": spec.estimator.kind,
        "max_abs_mean_diff": float(np.max(dm, initial=0.0)),
        "max_abs_variance_diff": float(np.max(dv, initial=0.0)),
        "max_rel_mean_diff": float(np.max(dm, initial=0.0) / max(np.abs(mean).max(), 1e-300)),
        "max_rel_variance_diff": float(np.max(dv, initial=0.0) / max(np.abs(var).max(), 1e-300)),
        "note": "the logged grid stores FLOAT32: differences up to ~6e-8 of the magnitude are rounding",
    }


def format_replay(r: dict[str, Any]) -> str:
    """Human-readable form of :func:`replay`."""
    return "\n".join(
        [
            f"replayed {r['measurements']} measurements up to iteration {r['k']} "
            f"({r['estimator']} estimator, {r['grid_points']} grid points)",
            f"max |mean - logged mean|         {r['max_abs_mean_diff']:.3g}  (relative {r['max_rel_mean_diff']:.3g})",
            f"max |variance - logged variance| {r['max_abs_variance_diff']:.3g}  "
            f"(relative {r['max_rel_variance_diff']:.3g})",
            r["note"],
        ]
    )
