"""Bounds on mission-file fields and the parse-time memory estimate of a mission's estimator.

Every bound here is a plain number a reader can quote; the README's mission-file table lists
them. Lengths are metres in the mission frame (or unitless on the paper's unit square, where
the bounds that scale with the domain still apply).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

from ecfleet.estimation.factory import AUTO_EXACT_WORK, EXACT_ROUND_WORK
from ecfleet.fleet.gcs.readings import MAX_READING as FLEET_MAX_READING

# -- file ----------------------------------------------------------------------------------
MAX_FILE_BYTES = 1 << 20  # a mission with 1000 vertices is ~40 kB
MAX_TEXT = 200  # characters of any string field

# -- flight ([mission], [sim]) ---------------------------------------------------------------
MAX_ALTITUDE = 500.0  # m above the origin, for the highest vehicle (altitude + (count-1) * step)
MAX_ALTITUDE_STEP = 50.0  # m between consecutive vehicles' altitudes
MAX_SEPARATION = 100.0  # m, the buffer radius between vehicles at one altitude
STEP_TIMEOUT = (1.0, 3600.0)  # s: below 1 s no vehicle can reach a point
MAX_ARRIVAL_TOLERANCE = 100.0  # m
MAX_SPEED = 50.0  # m/s horizontal (fast multirotors reach ~25)
MAX_ACCEL = 50.0  # m/s^2
MAX_VERTICAL_SPEED = 20.0  # m/s, climb and descent
MAX_TAKEOFF_ALTITUDE = MAX_ALTITUDE

# -- geometry ([origin], [domain], [vehicles].starts, [truth] centres) -----------------------
ORIGIN_ALTITUDE = (-500.0, 10_000.0)  # m AMSL: Dead Sea shore to above the highest airfields
MAX_VERTICES = 1000  # over the outline and the holes together (a plan's circle counts 32)
MAX_HOLES = 100
MAX_COORDINATE = 1e5  # m from the origin (100 km): the flat mission frame stops being useful
MIN_EXTENT = 1e-3  # domain width, in its units (the unit square is 1)
# An area drawn in latitude and longitude narrower than this, m, is a line: vertices on one
# line of the map are not on one line of the mission frame (by millimetres), so Domain's own
# collinearity test would let such a sliver through.
MIN_DRAWN_WIDTH = 0.1

# -- estimator and grid ----------------------------------------------------------------------
MIN_CELLS_ACROSS = 4  # grid_step <= extent / 4: fewer cells cannot show a field
MAX_CELLS_ACROSS = 2000  # grid_step >= extent / 2000 (QuadratureGrid's MAX_CELLS is 2000^2)
KERNEL_LENGTH = (0.1, 10.0)  # sqrt(kernel_width) between grid_step / 10 and 10 x the extent
KERNEL_VARIANCE = (1e-6, 1e6)  # field units squared
MIN_NOISE_RATIO = 1e-8  # noise_variance >= 1e-8 kernel_variance keeps the GP solve well posed
MAX_NOISE_VARIANCE = 1e12

# -- truth -----------------------------------------------------------------------------------
MAX_BUMPS = 100
MAX_AMPLITUDE = 1e6  # field units
BUMP_LENGTH = (1e-3, 100.0)  # sqrt(width) between 1e-3 and 100 x the domain extent
MAX_NOISE_STD = 1e6
SENSOR_RATE_HZ = (0.1, 100.0)

# -- sensor ----------------------------------------------------------------------------------
MAX_READING = FLEET_MAX_READING  # |value| of any reading: the fleet link's own bound, 1e12
# The default [sensor] range: the [truth] field's [0, sum of amplitudes] widened by this many
# noise standard deviations plus this fraction of the peak; without [truth], this many prior
# standard deviations sqrt(kernel_variance + noise_variance) either side of 0.
RANGE_NOISE_STDS = 10.0
RANGE_PEAK_MARGIN = 0.1
RANGE_PRIOR_STDS = 1000.0

# -- planner, network, log -------------------------------------------------------------------
MAX_ITERATIONS = 1_000_000
# The global Phase II start runs one Lloyd descent per start over the grid: at most this many
# starts, and starts x grid cells at most GLOBAL_START_WORK (the 1 km survey's 48 starts on
# 40,000 cells are 1.9e6; its start takes seconds).
MAX_GLOBAL_STARTS = 10_000
GLOBAL_START_WORK = 2e7
PORTS = (1024, 65535)  # ports below 1024 need root
MAX_LOG_INTERVAL = 1_000_000

# -- memory ------------------------------------------------------------------------------------
MEMORY_CAP = 4 << 30  # bytes; the limit is the smaller of this and half the physical memory
BYTES = 8  # float64
# The readings a vehicle can deliver in one continuous-sampling iteration: the sensor runs for
# the whole step (at most step_timeout) plus the collection wait after it (3 / rate + 2 s).
COLLECT_SLACK = 2.0


def memory_limit() -> int:
    """Bytes an estimator may take: ``min(MEMORY_CAP, physical memory / 2)``."""
    try:
        physical = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return MEMORY_CAP
    return min(MEMORY_CAP, physical // 2)


@dataclass(frozen=True)
class MemoryEstimate:
    """What a mission would allocate, computed from its fields alone.

    Attributes
    ----------
    cells : int
        Grid lattice cells (an upper bound of the grid points G).
    readings : int
        Largest number of readings the estimator can be given (count x max_iterations x
        readings per vehicle and iteration).
    estimator_bytes : int
        Peak bytes of the estimator state and of the per-cell planner arrays.
    """

    cells: int
    readings: int
    estimator_bytes: int


def lattice_cells(height: float, width: float, step: float) -> int:
    """Cells of the lattice of side ``step`` over a ``height`` x ``width`` box (as QuadratureGrid)."""
    rows = max(1, math.ceil(height / step - 1e-9))
    cols = max(1, math.ceil(width / step - 1e-9))
    return rows * cols


def readings_bound(
    count: int,
    max_iterations: int,
    continuous: bool,
    sensor_rate_hz: float,
    step_timeout: float,
    plan_period: float | None = None,
) -> int:
    """Most readings a mission can feed its estimator.

    ``arrival`` sampling takes one reading per vehicle and iteration (the paper);
    ``continuous`` every reading of the step, ``rate * (step_timeout + 3 / rate + 2 s)``, or
    of the planning round for an asynchronous planner (``plan_period`` seconds each).
    """
    per_iteration = 1
    if continuous and plan_period is not None:
        per_iteration = math.ceil(sensor_rate_hz * plan_period)
    elif continuous:
        per_iteration = math.ceil(sensor_rate_hz * (step_timeout + COLLECT_SLACK) + 3)
    return count * max_iterations * per_iteration


def estimate(
    kind: str, cells: int, readings: int, count: int, local_state: int = 0
) -> MemoryEstimate:
    """Peak memory of the estimator ``kind`` on ``cells`` grid points after ``readings`` readings.

    ``exact`` keeps the Cholesky factor (n, n) and the solve against the grid (n, G) in storage
    that doubles when full (capacity below 2n, the old and new arrays both alive while it
    grows): ``1.25 (C^2 + C G)`` doubles with ``C = 2n``. ``bounded`` keeps an r x r covariance
    with r <= G, and for a non-rectangular grid the dense eigendecomposition of the G x G
    kernel matrix (matrix, eigenvectors, feature map): ``4 G^2`` doubles, whatever n.
    ``local`` keeps ``local_state`` bytes (:func:`ecfleet.estimation.local.state_bytes`: its
    band per lattice node, set by the kernel width and the box), whatever n. The
    planner's per-cell arrays (distances to every vehicle, gradients) add ``(count + 32) G``.
    """
    if kind == "exact":
        state = exact_state(cells, readings)
    elif kind == "switching":  # the exact state at the switch, the local one built beside it
        state = exact_state(cells, readings) + local_state // BYTES
    elif kind == "local":
        state = local_state // BYTES
    else:
        state = 4 * cells * cells
    total = BYTES * (state + (count + 32) * cells)
    return MemoryEstimate(cells=cells, readings=readings, estimator_bytes=total)


def exact_state(cells: int, readings: int) -> int:
    """Doubles the exact estimator keeps for ``readings`` on ``cells`` (see :func:`estimate`)."""
    cap = 2 * readings
    return 5 * (cap * cap + cap * cells) // 4


def switch_readings(cells: int, local_state: int, limit: int, count: int, batch: int) -> int:
    """Readings a ``switching`` estimator keeps exact: the most whose :func:`estimate` fits ``limit``.

    At most ``AUTO_EXACT_WORK / cells`` and ``sqrt(EXACT_ROUND_WORK / batch)`` (past them an
    exact update of a round's ``batch`` readings costs more than the local one), at least 1;
    ``limit`` and ``local_state`` in bytes, ``count`` vehicles.
    """
    room = limit // BYTES - local_state // BYTES - (count + 32) * cells
    # exact_state: 1.25 (4 n^2 + 2 n G) = room, the positive root in n.
    n = int((-2.5 * cells + math.sqrt(6.25 * cells * cells + 20.0 * max(room, 0))) / 10.0)
    while n > 1 and exact_state(cells, n) > room:
        n -= 1
    work = min(AUTO_EXACT_WORK // cells, math.isqrt(EXACT_ROUND_WORK // max(batch, 1)))
    return max(1, min(n, work))


def describe_bytes(n: float) -> str:
    """``n`` bytes as a short human string (``"7.6 GiB"``)."""
    units = ("B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB")
    i = 0
    while n >= 1024 and i < len(units) - 1:
        n /= 1024
        i += 1
    return f"{n:.3g} {units[i]}"
