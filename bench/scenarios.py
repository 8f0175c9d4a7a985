"""The bench's scenarios: minimal mission dicts (area, fleet, true field) the product and its peers fly.

Each scenario gives what a user surveying an unknown field would know: the area (metres,
[north, east]), the number of vehicles and, for the simulation, the true field and its sensor.
Everything else is the mission's default (derived from the area: grid, kernel length-scale
guess, step lengths, tolerances; the simulator's kinematics: 10 m/s, 4 m/s^2; sensor 5 Hz with
noise 0.5; vehicles 5 m apart at one altitude, starting on a line through the centroid).
A kernel is given only where the scenario is about the kernel (``miskernel``). The fields are
Gaussian bumps ``amplitude * exp(-|x - centre|^2 / width)``; the kernel ``exp(-|x - x'|^2 / w)``
has length scale ``sqrt(w / 2)``, a bump ``sqrt(width / 2)``.

=================  =======================================================================
``paper-nN``       the paper's field on 100 m x 100 m (four bumps, 20 / 20 / 5 / 5, width
                   400 m^2), N = 4, 8, 16, 32
``strip``          a 20 m x 200 m strip, three bumps of different heights and widths, N = 8
``triangle``       a triangle 150 m by 130 m, three bumps, N = 8
``strong-weak``    120 m square: one strong bump (30) and eight weak ones (3), N = 8
``background``     150 m x 100 m: a broad background (3, length scale 71 m) with one narrow
                   plume (25, length scale 5 m) off its centre, N = 8
``plume``          a regular pentagon 180 m across with one narrow plume and nothing else,
                   N = 6
``paper-nN-``      N = 16, 32 on the paper field from uniform random starts (``starts =
``scattered``      "random"``): a start line through the centroid is a fixed point of any
                   Lloyd step by symmetry, which stalls Lloyd-type peers such as GP-UCB
``miskernel``      the paper's field, N = 8, the model's kernel_width 1600 m^2: 4 x the true
                   bumps' width (twice their length scale)
``noise3x``        the paper's field, N = 8, sensor noise 1.5 (3 x the default; the model's
                   noise variance left at its default)
``l-holes``        non-convex: an L 120 m x 120 m (arms 50 m wide) with two square no-fly
                   zones of 20 m, three bumps (the arm tips, the reflex corner), N = 6
``u-hole``         non-convex: a U 150 m x 100 m (a 90 m x 30 m slot cut from the south
                   side) with a 15 m x 20 m no-fly zone in its base, three bumps, N = 6
=================  =======================================================================

On the non-convex areas coverage is geodesic (distances along the shortest in-area path) and
so is their best-known cost H*.
"""

from __future__ import annotations

import copy
import math
from typing import Any

from ecfleet.missions.files.config import MissionSpec, parse_mission

__all__ = ["SCENARIOS", "mission", "scenario_names"]


def _square(side: float) -> list[list[float]]:
    return [[0.0, 0.0], [side, 0.0], [side, side], [0.0, side]]


def _bump(north: float, east: float, amplitude: float, width: float) -> dict[str, Any]:
    return {"centre": [north, east], "amplitude": amplitude, "width": width}


def _pentagon(radius: float) -> list[list[float]]:
    angles = [math.pi / 2 + 2 * math.pi * k / 5 for k in range(5)]
    return [[round(radius * math.sin(a), 3), round(radius * math.cos(a), 3)] for a in angles]


_PAPER_FIELD = [
    _bump(20.0, 20.0, 20.0, 400.0),
    _bump(80.0, 80.0, 20.0, 400.0),
    _bump(80.0, 20.0, 5.0, 400.0),
    _bump(20.0, 80.0, 5.0, 400.0),
]


def _paper(count: int, **extra: Any) -> dict[str, Any]:
    return {
        "domain": {"vertices": _square(100.0)},
        "vehicles": {"count": count},
        "truth": {"bumps": _PAPER_FIELD},
    } | extra


SCENARIOS: dict[str, dict[str, Any]] = {
    "paper-n4": _paper(4),
    "paper-n8": _paper(8),
    "paper-n16": _paper(16),
    "paper-n32": _paper(32),
    "strip": {
        "domain": {"vertices": [[0.0, 0.0], [20.0, 0.0], [20.0, 200.0], [0.0, 200.0]]},
        "vehicles": {"count": 8},
        "truth": {
            "bumps": [
                _bump(10.0, 30.0, 12.0, 300.0),
                _bump(6.0, 110.0, 20.0, 150.0),
                _bump(14.0, 170.0, 8.0, 400.0),
            ]
        },
    },
    "triangle": {
        "domain": {"vertices": [[0.0, 0.0], [150.0, 0.0], [40.0, 130.0]]},
        "vehicles": {"count": 8},
        "truth": {
            "bumps": [
                _bump(40.0, 30.0, 15.0, 500.0),
                _bump(100.0, 20.0, 10.0, 300.0),
                _bump(45.0, 90.0, 6.0, 600.0),
            ]
        },
    },
    "strong-weak": {
        "domain": {"vertices": _square(120.0)},
        "vehicles": {"count": 8},
        "truth": {
            "bumps": [_bump(30.0, 85.0, 30.0, 250.0)]
            + [
                _bump(n, e, 3.0, 300.0)
                for n, e in [
                    (15, 15),
                    (15, 60),
                    (60, 20),
                    (60, 60),
                    (100, 15),
                    (100, 60),
                    (95, 105),
                    (55, 105),
                ]
            ]
        },
    },
    "background": {
        "domain": {"vertices": [[0.0, 0.0], [150.0, 0.0], [150.0, 100.0], [0.0, 100.0]]},
        "vehicles": {"count": 8},
        "truth": {"bumps": [_bump(75.0, 50.0, 3.0, 10000.0), _bump(118.0, 78.0, 25.0, 50.0)]},
    },
    "plume": {
        "domain": {"vertices": _pentagon(90.0)},
        "vehicles": {"count": 6},
        "truth": {"bumps": [_bump(35.0, -40.0, 20.0, 80.0)]},
    },
    "paper-n16-scattered": _paper(16, vehicles={"count": 16, "starts": "random"}),
    "paper-n32-scattered": _paper(32, vehicles={"count": 32, "starts": "random"}),
    "miskernel": _paper(8, estimator={"kernel_width": 1600.0}),
    "noise3x": _paper(8, truth={"bumps": _PAPER_FIELD, "noise_std": 1.5}),
    "l-holes": {
        "domain": {
            "vertices": [[0, 0], [120, 0], [120, 50], [50, 50], [50, 120], [0, 120]],
            "holes": [
                [[15, 15], [35, 15], [35, 35], [15, 35]],
                [[75, 15], [95, 15], [95, 35], [75, 35]],
            ],
        },
        "vehicles": {"count": 6},
        "truth": {
            "bumps": [
                _bump(105.0, 25.0, 15.0, 300.0),
                _bump(25.0, 100.0, 10.0, 400.0),
                _bump(42.0, 45.0, 6.0, 200.0),
            ]
        },
    },
    "u-hole": {
        "domain": {
            "vertices": [
                [0, 0],
                [150, 0],
                [150, 100],
                [0, 100],
                [0, 65],
                [90, 65],
                [90, 35],
                [0, 35],
            ],
            "holes": [[[112, 40], [127, 40], [127, 60], [112, 60]]],
        },
        "vehicles": {"count": 6},
        "truth": {
            "bumps": [
                _bump(40.0, 15.0, 12.0, 300.0),
                _bump(50.0, 85.0, 10.0, 300.0),
                _bump(130.0, 25.0, 6.0, 400.0),
            ]
        },
    },
}


def scenario_names() -> list[str]:
    """The scenarios, in the order the bench reports them."""
    return list(SCENARIOS)


def mission(name: str) -> MissionSpec:
    """The validated mission of scenario ``name`` (every unlisted value at its default)."""
    return parse_mission(copy.deepcopy(SCENARIOS[name]), f"<scenario {name}>")
