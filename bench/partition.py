"""Exact Voronoi partition of the domain: half-plane clipping against GEOS's Voronoi builder, side by side.

``ecfleet.coverage.polygons.voronoi_cells`` clips the convex domain by bisector half-planes.
The peer is what it replaced: ``shapely.voronoi_polygons`` (GEOS) extended to the domain, then
``shapely.intersection`` with the domain. Both run on the same site sets, alternating call by
call so that machine load hits them alike; each figure is the median CPU time of this process
per call (single-threaded, so other work on a shared machine does not count) and the ratio
clip / GEOS. Site sets: uniform random (seeded) on the unit square at each ``--sizes`` N, and
degenerate ones (the grid-lattice sites of the seed-7102 crash, a full lattice, cocircular
rings, collinear, near-duplicates 1e-12 apart), where the table also counts GEOS's exceptions.

    python bench/partition.py [--sizes 8 64 200] [--repeats 50] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable

import numpy as np
import shapely
from numpy.typing import NDArray

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.polygons import voronoi_cells

SQUARE = Domain.square()
# Sites of `ecfleet simulate --preset paper --vehicles 16 --planner maxvar --phase2-start global
# --seed 7102` at the iteration where GEOS raised TopologyException (grid-lattice sites).
CRASH = np.array(
    [
        [0.617847669088526, 0.7571191727213149],
        [0.8250000000000001, 0.225],
        [0.225, 0.675],
        [0.275, 0.7250000000000001],
        [0.875, 0.17500000000000002],
        [0.125, 0.32500000000000007],
        [0.17500000000000002, 0.9750000000000001],
        [0.275, 0.625],
        [0.17500000000000002, 0.925],
        [0.7606267685718641, 0.8463760611431185],
        [0.6100342569717649, 0.8543095050093137],
        [0.8250000000000001, 0.17500000000000002],
        [0.675, 0.125],
        [0.32500000000000007, 0.675],
        [0.32500000000000007, 0.07500000000000001],
        [0.32500000000000007, 0.025],
    ]
)


def geos_cells(domain: Domain, sites: NDArray[np.float64]) -> list[shapely.Polygon]:
    """The previous implementation: GEOS's Voronoi diagram of the distinct sites, clipped by overlay."""
    first = np.sort(np.unique(sites, axis=0, return_index=True)[1])
    if first.size == 1:
        distinct = [domain.polygon]
    else:
        diagram = shapely.voronoi_polygons(
            shapely.multipoints(sites[first]), extend_to=domain.polygon, ordered=True
        )
        distinct = list(shapely.intersection(shapely.get_parts(diagram), domain.polygon))
    cells = [shapely.Polygon()] * sites.shape[0]
    for i, cell in zip(first.tolist(), distinct, strict=True):
        cells[i] = cell
    return cells


def degenerate_sets(rng: np.random.Generator) -> dict[str, NDArray[np.float64]]:
    """Site sets that defeat Voronoi builders, on the unit square."""
    lattice = (np.stack(np.meshgrid(np.arange(20), np.arange(20)), -1).reshape(-1, 2) + 0.5) / 20
    angles = 2 * np.pi * np.arange(12) / 12
    rings = np.concatenate(
        [
            c + r * np.c_[np.cos(angles), np.sin(angles)]
            for c, r in [((0.5, 0.5), 0.3), ((0.5, 0.5), 0.15)]
        ]
        + [[[0.5, 0.5]]]
    )
    line = np.c_[np.linspace(0.01, 0.99, 64), np.full(64, 0.5)]
    base = rng.random((32, 2))
    near = np.concatenate([base, base + 1e-12 * rng.standard_normal(base.shape)])
    return {
        "seed-7102 crash (16)": CRASH,
        "20 x 20 lattice (400)": lattice,
        "cocircular rings (25)": rings,
        "collinear (64)": line,
        "near-duplicates 1e-12 (64)": near,
    }


def cpu_ms(fn: Callable[[], object]) -> float:
    start = time.process_time()
    fn()
    return 1e3 * (time.process_time() - start)


def measure(sites: NDArray[np.float64], repeats: int) -> dict[str, float | int]:
    clip, geos, failures = [], [], 0
    for _ in range(repeats):  # alternate, so a change of load hits both
        clip.append(cpu_ms(lambda: voronoi_cells(SQUARE, sites)))
        try:
            geos.append(cpu_ms(lambda: geos_cells(SQUARE, sites)))
        except shapely.errors.GEOSException:
            failures += 1
    row: dict[str, float | int] = {"clip_ms": statistics.median(clip), "geos_failures": failures}
    if geos:
        row["geos_ms"] = statistics.median(geos)
        row["ratio"] = row["clip_ms"] / row["geos_ms"]
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[8, 64, 200])
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    sets = {f"uniform N = {n}": rng.random((n, 2)) for n in args.sizes} | degenerate_sets(rng)
    rows = {name: measure(sites, args.repeats) for name, sites in sets.items()}
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print(f"{'site set':30} {'clip ms':>9} {'GEOS ms':>9} {'clip/GEOS':>10} {'GEOS raised':>12}")
    for name, r in rows.items():
        geos = (
            f"{r['geos_ms']:9.3f} {r['ratio']:10.2f}" if "geos_ms" in r else f"{'-':>9} {'-':>10}"
        )
        print(f"{name:30} {r['clip_ms']:9.3f} {geos} {r['geos_failures']:>7}/{args.repeats}")


if __name__ == "__main__":
    main()
