"""Defaults that come from the mission's own geometry: every length a user would otherwise have to know.

A mission file that gives only the area and the fleet gets lengths in proportion to its area.
The rules are the paper's unit-square values scaled by the domain's linear size ``L =
sqrt(area)`` (the side of the paper's square), with the grid also kept fine across the
narrowest part of the area so that a strip is resolved across its width:

====================================  =======================================================
field                                 default
====================================  =======================================================
``estimator.grid_step``               ``min(L / 32, narrowest width / 8)``: about a thousand
                                      cells whatever the area; the paper's 0.05 would leave a
                                      20 m strip two cells wide
kernel length scale (prior guess)     ``L / 10`` (the paper's 0.1), i.e. ``kernel_width =
                                      0.02 L^2``; learned from the readings unless given
``planner.step_mean``, ``step_std``   ``0.1 L``, ``0.05 L`` (the paper's)
``planner.horizon``                   ``L / 2``: the longest leg ``info`` gives a vehicle
``planner.phase2_tolerance``          ``L / 200``
``mission.arrival_tolerance``         ``L / 200``
====================================  =======================================================

:func:`derive` returns each value with the reason, for ``ecfleet simulate --explain``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely

__all__ = ["DerivedDefaults", "derive", "explain"]

_CELLS_PER_SIDE = 32  # L / grid_step
_CELLS_ACROSS_NARROWEST = 8


@dataclass(frozen=True)
class DerivedDefaults:
    """The geometry-derived default of each length field, and why.

    Attributes
    ----------
    scale : float
        ``L = sqrt(area)``, m.
    narrowest : float
        The domain's smallest width (over directions), m.
    values : dict[str, float]
        Dotted field name -> default value.
    reasons : dict[str, str]
        Dotted field name -> one line saying how it was derived.
    """

    scale: float
    narrowest: float
    values: dict[str, float] = field(default_factory=dict)
    reasons: dict[str, str] = field(default_factory=dict)

    def __getitem__(self, key: str) -> float:
        return self.values[key]


def narrowest_width(vertices: tuple[tuple[float, float], ...]) -> float:
    """Smallest width of the convex hull of ``vertices`` over all directions (rotating calipers)."""
    hull = shapely.Polygon(vertices).convex_hull
    if not isinstance(hull, shapely.Polygon):  # a degenerate outline: no width
        return 0.0
    pts = np.asarray(hull.exterior.coords)[:-1]
    best = math.inf
    for k in range(pts.shape[0]):  # a hull edge is flush with one side of the narrowest strip
        a, b = pts[k], pts[(k + 1) % pts.shape[0]]
        edge = b - a
        length = float(np.hypot(*edge))
        if length == 0.0:
            continue
        normal = np.array([-edge[1], edge[0]]) / length
        best = min(best, float(np.ptp((pts - a) @ normal)))
    return best


def derive(vertices: tuple[tuple[float, float], ...]) -> DerivedDefaults:
    """The geometry-derived defaults of a mission over the domain polygon ``vertices`` (see the module)."""
    poly = shapely.Polygon(vertices)
    scale = math.sqrt(poly.area)
    narrow = narrowest_width(vertices)
    d = DerivedDefaults(scale, narrow)
    step = min(scale / _CELLS_PER_SIDE, narrow / _CELLS_ACROSS_NARROWEST)
    which = "L / 32" if step == scale / _CELLS_PER_SIDE else "narrowest width / 8"
    _put(d, "estimator.grid_step", step, f"{which} (L = sqrt(area) = {scale:.4g} m)")
    ell = 0.1 * scale
    _put(
        d,
        "estimator.kernel_width",
        2.0 * ell * ell,
        f"length scale L / 10 = {ell:.4g} m, the paper's 0.1 scaled (a first guess when learned)",
    )
    _put(d, "planner.step_mean", 0.1 * scale, "0.1 L, the paper's step scaled")
    _put(d, "planner.step_std", 0.05 * scale, "0.05 L, the paper's step scaled")
    _put(d, "planner.horizon", 0.5 * scale, "L / 2, the longest leg of a vehicle")
    _put(d, "planner.phase2_tolerance", scale / 200.0, "L / 200")
    _put(d, "mission.arrival_tolerance", scale / 200.0, "L / 200")
    return d


def _put(d: DerivedDefaults, key: str, value: float, reason: str) -> None:
    d.values[key] = float(value)
    d.reasons[key] = reason


def explain(
    data: dict[str, Any], derived: DerivedDefaults, notes: dict[str, str]
) -> tuple[str, ...]:
    """Lines for the derived values the mission file ``data`` does not set, plus ``notes``.

    ``notes`` maps further dotted names (learned values, the start formation) to their line.
    """
    out = []
    for key, value in derived.values.items():
        table, name = key.split(".")
        if name in data.get(table, {}) if isinstance(data.get(table), dict) else False:
            continue
        out.append(f"{key} = {value:.4g}: {derived.reasons[key]}")
    out += [f"{key}: {line}" for key, line in notes.items()]
    return tuple(out)
