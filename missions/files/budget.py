"""The parse-time budget checks: refuse a mission whose grid or estimator would not fit, or
whose global Phase II start would not end."""

from __future__ import annotations

import numpy as np

from ecfleet.errors import ConfigError
from ecfleet.estimation.local import state_bytes
from ecfleet.missions.ec.planner import ASYNCHRONOUS
from ecfleet.missions.files import limits as lim
from ecfleet.missions.files.specs import SENSOR_RATE_HZ, MissionSpec


def resolve_kind(spec: MissionSpec, kind: str | None = None) -> str:
    """The estimator that runs: ``kind`` (a command-line override) or the file's.

    ``"auto"`` is ``"switching"``: the exact posterior while the mission's memory and work
    limits allow (:func:`switch_at`), then the local estimator.
    """
    kind = kind or spec.estimator.kind
    return "switching" if kind == "auto" else kind


def switch_at(spec: MissionSpec) -> int:
    """Readings a ``switching`` estimator of ``spec`` keeps exact (memory limit of this machine)."""
    height, width, cells, _ = _size(spec)
    local = state_bytes(spec.estimator.kernel_width, height, width, cells)
    count = spec.vehicles.count
    _, _, _, batch = _size(spec, 1)  # the readings of one planning round
    return lim.switch_readings(cells, local, lim.memory_limit(), count, batch)


def _size(spec: MissionSpec, iterations: int | None = None) -> tuple[float, float, int, int]:
    """Bounding-box height and width, lattice cells and readings bound of ``spec``.

    ``iterations`` replaces ``planner.max_iterations`` in the bound.
    """
    v = np.asarray(spec.vertices)
    height, width = np.ptp(v, axis=0)
    cells = lim.lattice_cells(float(height), float(width), spec.estimator.grid_step)
    rate = spec.truth.sensor_rate_hz if spec.truth is not None else SENSOR_RATE_HZ
    readings = lim.readings_bound(
        spec.vehicles.count,
        spec.planner.max_iterations if iterations is None else iterations,
        spec.flight.sampling == "continuous",
        rate,
        spec.flight.step_timeout,
        spec.planner.plan_period if spec.planner.name in ASYNCHRONOUS else None,
    )
    return float(height), float(width), cells, readings


def check_memory(spec: MissionSpec, kind: str | None = None) -> lim.MemoryEstimate:
    """Estimate the grid and estimator memory of ``spec`` and refuse what would not fit.

    A ``switching`` estimator (what "auto" picks below large surveys) is counted at the
    readings it keeps exact (:func:`~ecfleet.missions.files.limits.switch_readings`).

    Parameters
    ----------
    spec : MissionSpec
    kind : str, optional
        The estimator that will run (default ``spec.estimator.kind``; pass a command-line
        override here).

    Returns
    -------
    MemoryEstimate

    Raises
    ------
    ConfigError
        If the estimate exceeds :func:`~ecfleet.missions.files.limits.memory_limit`; the message
        states the estimate, the limit and the fix. Or, on a grid that fits, if the global
        Phase II start's ``global_starts`` x grid cells exceeds ``GLOBAL_START_WORK``.
    """
    kind = resolve_kind(spec, kind)
    height, width, cells, readings = _size(spec)
    step = spec.estimator.grid_step
    local = state_bytes(spec.estimator.kernel_width, height, width, cells)
    limit = lim.memory_limit()
    if kind == "switching":  # exact up to what fits, then local: bounded by construction
        readings = min(readings, switch_at(spec))
    est = lim.estimate(kind, cells, readings, spec.vehicles.count, local)
    if est.estimator_bytes <= limit:
        _check_global_starts(spec, cells)  # a grid that fits: then the work on it
        return est
    need = lim.describe_bytes(est.estimator_bytes)
    what = (
        f"the {kind} estimator would need ~{need} for {cells} grid cells"
        + (f" and up to {readings} readings" if kind == "exact" else "")
        + f" (limit {lim.describe_bytes(limit)})"
    )
    if kind == "exact":
        most = _most_iterations(spec, cells, limit)
        if most >= 1:
            raise ConfigError(
                spec.source,
                "planner.max_iterations",
                f"is too large for the exact estimator: {what}; use max_iterations <= {most}, "
                'or estimator.kind = "auto" (exact while it fits, then local)',
            )
    coarser = _coarsest_fit(kind, height, width, step, readings, spec, limit)
    if coarser is None:
        raise ConfigError(
            spec.source,
            "estimator.grid_step",
            f"is too fine: {what}, and no coarser grid fits; use a smaller domain",
        )
    raise ConfigError(
        spec.source,
        "estimator.grid_step",
        f"is too fine: {what}; use grid_step >= {coarser:.3g} or a smaller domain",
    )


def _most_iterations(spec: MissionSpec, cells: int, limit: int) -> int:
    """The largest ``planner.max_iterations`` whose readings bound fits the exact estimator (0: none)."""
    lo, hi = 0, spec.planner.max_iterations
    while lo < hi:  # bisection on the (monotone) readings bound
        mid = (lo + hi + 1) // 2
        _, _, _, readings = _size(spec, mid)
        if lim.estimate("exact", cells, readings, spec.vehicles.count).estimator_bytes <= limit:
            lo = mid
        else:
            hi = mid - 1
    return lo


def _check_global_starts(spec: MissionSpec, cells: int) -> None:
    """``planner.global_starts`` x grid cells within ``GLOBAL_START_WORK`` (one descent per start)."""
    starts = spec.planner.global_starts
    if spec.planner.phase2_start != "global" or starts * cells <= lim.GLOBAL_START_WORK:
        return
    most = max(1, int(lim.GLOBAL_START_WORK // cells))
    raise ConfigError(
        spec.source,
        "planner.global_starts",
        f"must be <= {most} on this grid of {cells} cells (each start is a Lloyd descent over "
        f"the grid; starts x cells <= {lim.GLOBAL_START_WORK:g}), got {starts}",
    )


def _coarsest_fit(
    kind: str,
    height: float,
    width: float,
    step: float,
    readings: int,
    spec: MissionSpec,
    limit: int,
) -> float | None:
    """The smallest grid step (trying 1.25x coarser each time) whose estimate fits, or None."""
    for _ in range(200):
        step *= 1.25
        cells = lim.lattice_cells(height, width, step)
        local = state_bytes(spec.estimator.kernel_width, height, width, cells)
        if lim.estimate(kind, cells, readings, spec.vehicles.count, local).estimator_bytes <= limit:
            return step
        if cells == 1:
            return None
    return None
