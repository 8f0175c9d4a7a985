"""Replay: rebuild the posterior from the logged measurements and the logged config alone, and compare."""

from __future__ import annotations

from typing import Any

import numpy as np

from ecfleet.logs import topics as tp
from ecfleet.logs.errors import LogFileError, LogUsageError
from ecfleet.logs.reader import MissionLogReader


def _estimator(config: dict[str, Any]) -> tuple[Any, Any]:
    """A fresh estimator and its grid, built the way the mission built them."""
    try:
        from ecfleet.missions.setup import estimator_from_config
    except ImportError as exc:  # pragma: no cover - depends on the installed mission package
        raise LogUsageError(
            f"replay needs ecfleet.missions.setup.estimator_from_config ({exc})"
        ) from None
    estimator, grid, _domain = estimator_from_config(config)
    return estimator, grid


def replay(reader: MissionLogReader) -> dict[str, Any]:
    """Refit the estimator on ``/ec/measurements`` and compare with the last ``/ec/estimate``.

    Measurements are fed in iteration order, one ``update`` per iteration ``k``, up to and
    including the ``k`` of the last logged estimate.

    Returns
    -------
    result : dict
        ``k, measurements, grid_points, max_abs_mean_diff, max_abs_variance_diff,
        max_rel_mean_diff, max_rel_variance_diff`` and ``note`` (the logged grid is FLOAT32,
        so differences of order 1e-7 relative are rounding, not disagreement).
    """
    config = reader.config()
    if config is None:
        raise LogFileError(reader.path, "no 'config' metadata: cannot rebuild the estimator")
    reader.require_topic(tp.ESTIMATE)
    reader.require_topic(tp.MEASUREMENTS)
    last = None
    for m in reader.messages(tp.ESTIMATE):
        last = m
    assert last is not None
    k_last = int(last.data.get("k", -1))
    by_k: dict[int, list[tuple[float, float, float]]] = {}
    for m in reader.messages(tp.MEASUREMENTS):
        if m.log_time <= last.log_time and int(m.data["k"]) <= k_last:
            by_k.setdefault(int(m.data["k"]), []).append(
                (m.data["north"], m.data["east"], m.data["value"])
            )
    estimator, grid = _estimator(config)
    n = 0
    for k in sorted(by_k):
        arr = np.asarray(by_k[k], dtype=np.float64)
        estimator.update(arr[:, :2], arr[:, 2])
        n += arr.shape[0]
    mean_lat, var_lat = tp.decode_grid(last.data)
    rows, cols = grid.shape
    if mean_lat.shape != (rows, cols):
        raise LogFileError(
            reader.path, f"logged grid is {mean_lat.shape}, the config gives {(rows, cols)}"
        )
    idx = np.asarray(grid.index)
    logged_mean = mean_lat[idx[:, 0], idx[:, 1]].astype(np.float64)
    logged_var = var_lat[idx[:, 0], idx[:, 1]].astype(np.float64)
    mean = np.asarray(estimator.mean_, dtype=np.float64)
    var = np.asarray(estimator.variance_, dtype=np.float64)
    dm, dv = np.abs(mean - logged_mean), np.abs(var - logged_var)
    return {
        "k": k_last,
        "measurements": n,
        "grid_points": int(idx.shape[0]),
        "estimator": str(config.get("estimator", {}).get("kind", "?")),
        "max_abs_mean_diff": float(dm.max()),
        "max_abs_variance_diff": float(dv.max()),
        "max_rel_mean_diff": float(dm.max() / max(np.abs(mean).max(), 1e-300)),
        "max_rel_variance_diff": float(dv.max() / max(np.abs(var).max(), 1e-300)),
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
