"""Separation over MAVLink: a mission file flown in memory, the closest approach read back from its log.

Flies ``--config`` (default the shipped 1 km^2 survey, 200 vehicles at one altitude) against its
simulator over in-memory MAVLink links on virtual time (the ground station, fleet link and
simulator of ``ecfleet mission run`` / ``ecfleet sim``, one process), then reads every
``/vehicle/<id>/telemetry`` record of the mission log and computes, from the logged WGS84
fixes alone, the closest horizontal approach of two airborne vehicles within ``SAME_BAND`` of
each other's altitude (the definition of ``min_separation_m``), sampled every 0.1 s of vehicle
time, and the highest altitude flown. Prints both beside the mission summary's own
``min_separation_m``, mission time and landed count.

    python bench/separation.py [--config FILE] [--vehicles N] [--seed 1] [--out DIR] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from ecfleet.coverage.separation import close_pairs
from ecfleet.fleet.mavlink.frames import Geodetic, MissionFrame
from ecfleet.logs.reader import MissionLogReader
from ecfleet.missions.examples import example_path
from ecfleet.missions.files.config import load_mission
from ecfleet.missions.run.inmemory import fly_in_memory

# Vehicle-time bucket of one snapshot of the fleet, s (the telemetry rate is 10 Hz).
BUCKET = 0.1
# Height above the origin from which a vehicle counts as airborne, m.
AIRBORNE = 1.0


def logged_separation(log: Path, origin: Geodetic, radius: float) -> dict[str, Any]:
    """Closest horizontal approach and highest altitude in the telemetry of ``log``.

    Parameters
    ----------
    log : Path
        A mission log.
    origin : Geodetic
        The mission origin (positions are converted to its frame from the logged fixes).
    radius : float
        Pairs farther apart than this are not examined, m (the answer is inf if none is closer).
    """
    frame = MissionFrame(origin)
    snapshots: dict[int, dict[int, tuple[float, float, float]]] = {}
    records = 0
    with MissionLogReader(log) as reader:
        for m in reader.messages():
            if not m.topic.endswith("/telemetry"):
                continue
            d = m.data
            records += 1
            if d["latitude"] is None or d["time"] is None or not d["armed"]:
                continue
            n, e, down = frame.from_geodetic(Geodetic(d["latitude"], d["longitude"], d["altitude"]))
            if -down > AIRBORNE:
                snapshots.setdefault(round(d["time"] / BUCKET), {})[d["vehicle"]] = (n, e, -down)
    closest, where, top = math.inf, None, -math.inf
    for k, fleet in sorted(snapshots.items()):
        ids = list(fleet)
        p = np.array([fleet[v] for v in ids])
        top = max(top, float(p[:, 2].max()))
        pairs, dist = close_pairs(p[:, :2], radius, p[:, 2])
        if dist.size and float(dist.min()) < closest:
            i, j = pairs[int(np.argmin(dist))]
            closest, where = float(dist.min()), (k * BUCKET, ids[i], ids[j])
    return {
        "telemetry_records": records,
        "closest_m": closest,
        "closest_at": where,
        "highest_m": top,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=example_path("survey-1km.toml"))
    parser.add_argument("--vehicles", type=int, default=None, help="override [vehicles] count")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--out", type=Path, default=None, help="where the log goes")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    overrides = {} if args.vehicles is None else {"vehicles": {"count": args.vehicles}}
    spec = load_mission(args.config, overrides)
    out = args.out or Path(tempfile.mkdtemp(prefix="ecfleet-separation-"))
    wall = time.perf_counter()
    flight = fly_in_memory(spec, out, args.seed)
    wall = time.perf_counter() - wall
    s = flight.summary
    radius = 4.0 * max(spec.flight.separation, 1.0)
    logged = logged_separation(Path(s["log_path"]), Geodetic(*spec.origin), radius)
    row = {
        "config": str(args.config),
        "vehicles": spec.vehicles.count,
        "seed": args.seed,
        "error": None if flight.error is None else repr(flight.error),
        "completed": s.get("completed"),
        "mission_time_s": s.get("mission_time_s"),
        "landed": sum(st["state"] == "landed" for st in s["vehicles"].values()),
        "separation_radius_m": spec.flight.separation,
        "summary_min_separation_m": s.get("min_separation_m"),
        "logged": logged,
        "wall_s": wall,
    }
    if args.json:
        print(json.dumps(row))
        return
    print(f"{row['config']}: {row['vehicles']} vehicles, seed {args.seed}, {wall:.0f} s wall")
    print(f"  completed {row['completed']}, error {row['error']}, landed {row['landed']}")
    print(f"  mission time {row['mission_time_s']:.1f} s (first EC step to final formation)")
    print(f"  separation radius {spec.flight.separation:g} m")
    print(f"  closest approach, the summary's    {row['summary_min_separation_m']:.2f} m")
    print(
        f"  closest approach, from the log     {logged['closest_m']:.2f} m at (t, a, b) "
        f"{logged['closest_at']} ({logged['telemetry_records']} telemetry records)"
    )
    print(f"  highest altitude above the origin  {logged['highest_m']:.1f} m")


if __name__ == "__main__":
    main()
