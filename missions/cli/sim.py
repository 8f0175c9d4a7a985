"""The `ecfleet sim` command: run N simulated PX4-like vehicles on UDP until interrupted."""

from __future__ import annotations

import argparse
import asyncio
import signal
import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ecfleet.fleet.sim.config import SimConfig

__all__ = ["register", "run", "sim_config_from_args"]


# Over 60 lines: the `ecfleet sim` options as one declarative argparse block (the command's reference).
def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``sim`` sub-command to ``subparsers``."""
    p = subparsers.add_parser(
        "sim",
        help="run simulated PX4-like quadrotors on UDP (like PX4 multi-vehicle SITL)",
        description=(
            "Run N kinematic quadrotors speaking MAVLink 2 like PX4 SITL: vehicle i (system id i+1) "
            "sends to HOST:BASE_PORT+i and answers whoever talks to it. Runs until Ctrl-C or SIGTERM."
        ),
    )
    p.add_argument(
        "--vehicles",
        type=int,
        default=None,
        metavar="N",
        help="number of vehicles (default: the file's count; 8 in the paper example)",
    )
    p.add_argument(
        "--base-port",
        type=int,
        default=None,
        metavar="PORT",
        help="vehicle i sends to PORT+i (default: the file's vehicles.base_port, 14540)",
    )
    p.add_argument(
        "--speedup",
        type=float,
        default=1.0,
        metavar="S",
        help="sim seconds per real second (default 1)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=None,
        metavar="K",
        help="seed of the sensor noise (default: fresh)",
    )
    p.add_argument(
        "--config",
        default=None,
        metavar="FILE",
        help="mission file, read like `ecfleet mission run` reads it (default: the shipped "
        "paper example, missions/examples/paper.toml)",
    )
    p.add_argument(
        "--no-sensor",
        action="store_true",
        help="fly without a sensor (no readings); the only way to simulate a mission without [truth]",
    )
    p.add_argument(
        "--gcs-port",
        type=int,
        default=None,
        metavar="P",
        help="also send to P like PX4's GCS link (e.g. 14550; 0 = off)",
    )
    p.add_argument(
        "--host",
        default=None,
        help="address to send to and bind on (default: the file's vehicles.host)",
    )
    p.add_argument(
        "--local-base-port",
        type=int,
        default=None,
        metavar="PORT",
        help="vehicle i binds PORT+i (PX4 SITL uses 14580); default: ephemeral ports",
    )
    p.set_defaults(func=run)


def sim_config_from_args(args: argparse.Namespace) -> SimConfig:
    """The simulator configuration of an ``ecfleet sim`` command line.

    The mission file (``--config``, default the shipped paper example) is read by
    :func:`~ecfleet.missions.files.config.load_mission` like every other command reads it, with
    ``--vehicles``, ``--base-port``, ``--host`` and ``--gcs-port`` merged over its tables.
    """
    from ecfleet.coverage.validation import ConfigError, ParameterError
    from ecfleet.missions.examples import example_path
    from ecfleet.missions.files.config import load_mission
    from ecfleet.missions.run.sim_setup import sim_config, sim_overrides

    if args.vehicles is not None and args.vehicles < 1:
        raise ParameterError("--vehicles", "ecfleet sim", "an int >= 1", args.vehicles)
    if not args.speedup > 0:
        raise ParameterError("--speedup", "ecfleet sim", "a float > 0", args.speedup)
    path = args.config if args.config is not None else example_path("paper.toml")
    overrides = sim_overrides(
        vehicles=args.vehicles, base_port=args.base_port, host=args.host, gcs_port=args.gcs_port
    )
    spec = load_mission(path, overrides)
    if args.base_port is not None and spec.vehicles.ports:
        raise ConfigError(
            spec.source,
            "vehicles.ports",
            "lists every vehicle's port, so --base-port cannot move them; drop one of the two",
        )
    return sim_config(spec, sensor=not args.no_sensor, local_base_port=args.local_base_port)


async def _serve(cfg: SimConfig, speedup: float, seed: int | None) -> None:
    import numpy as np

    from ecfleet.fleet.mavlink.clock import ScaledClock
    from ecfleet.fleet.sim.simulator import FleetSimulator

    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    sim = FleetSimulator(cfg, clock=ScaledClock(speedup), rng=np.random.default_rng(seed))
    try:
        async with sim:
            for sid in sim.vehicle_ids:
                spec = next(v for v in cfg.vehicles if v.system_id == sid)
                home = sim.home(sid)
                local = sim.local_address(sid)
                print(
                    f"vehicle sysid {sid}: sends to {cfg.host}:{spec.port} from {local[0]}:{local[1]}"
                    f" home lat {home.latitude:.7f} lon {home.longitude:.7f} alt {home.altitude:.1f}",
                    flush=True,
                )
            await sim.wait_ready()
            gcs = f", GCS link to {cfg.host}:{cfg.gcs_port}" if cfg.gcs_port else ""
            print(f"ready: {len(sim.vehicle_ids)} vehicles, speedup {speedup:g}{gcs}", flush=True)
            await stop.wait()
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
    print("stopped", flush=True)


def run(args: argparse.Namespace) -> int:
    """Handler of ``ecfleet sim``: returns 0 after a clean shutdown."""
    cfg = sim_config_from_args(args)
    asyncio.run(_serve(cfg, args.speedup, args.seed))
    sys.stdout.flush()
    return 0
