"""The `ecfleet sim` command: run N simulated PX4-like (or ArduCopter-like) vehicles on UDP until interrupted."""

from __future__ import annotations

import argparse
import asyncio
import math
import signal
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from ecfleet.fleet.sim.config import AUTOPILOTS

if TYPE_CHECKING:
    from ecfleet.fleet.mavlink.transport import Faults
    from ecfleet.fleet.sim.config import SimConfig

__all__ = ["PX4_GCS_PORT", "register", "run", "sim_config_from_args"]

PX4_GCS_PORT = 14550  # where PX4 SITL's GCS link sends, and QGroundControl listens

# The mission-file fields that `ecfleet sim`'s options override: their errors name the option.
_OPTION_OF_FIELD = {
    "vehicles.count": "--vehicles",
    "vehicles.base_port": "--base-port",
    "vehicles.host": "--host",
    "vehicles.autopilots": "--autopilot",
    "sim.gcs_port": "--gcs-port",
}


# Over 60 lines: the `ecfleet sim` options as one declarative argparse block (the command's reference).
def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``sim`` sub-command to ``subparsers``."""
    p = subparsers.add_parser(
        "sim",
        help="run simulated PX4-like or ArduCopter-like quadrotors on UDP (like multi-vehicle SITL)",
        description=(
            "Run N kinematic quadrotors speaking MAVLink 2 like PX4 SITL: vehicle i (system id i+1) "
            "sends to HOST:BASE_PORT+i (the offboard/API link, PX4: 14540+i) and, from a second "
            f"socket, to HOST:{PX4_GCS_PORT} (the GCS link QGroundControl and MAVProxy listen on), "
            "and answers whoever talks to it on either. The offboard socket binds an ephemeral port "
            "unless --local-base-port is given (PX4 SITL binds 14580+i), the GCS socket an "
            "ephemeral one (PX4: 18570+i). --autopilot ardupilot makes them behave as ArduCopter "
            "does instead. Runs until Ctrl-C or SIGTERM."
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
        "--autopilot",
        choices=AUTOPILOTS,
        default=None,
        help="autopilot flavour of every vehicle: px4 (PX4-like) or ardupilot (ArduCopter-like) "
        "(default: the file's vehicles.autopilots, px4)",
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
        help="sim seconds per real second, in (0, 100] (default 1)",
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
        help=f"the GCS link sends to P (default: the file's [sim] gcs_port, else {PX4_GCS_PORT} "
        "like PX4 SITL unless a vehicle uses that port; 0 = off)",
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
    p.add_argument(
        "--signing-key",
        default=None,
        metavar="FILE",
        help="sign everything with MAVLink 2 signing and obey only packets signed with this key "
        "(a mode-0600 file of 64 hex characters; default: the file's [link] signing_key, if any)",
    )
    p.add_argument(
        "--signing-state",
        default=None,
        metavar="DIR",
        help="on a signed simulator, keep each vehicle's signing timestamps in DIR, so that "
        "frames captured before a restart are refused after it (default: "
        "$ECFLEET_CACHE_DIR/signing, else ~/.cache/ecfleet/signing)",
    )
    p.add_argument(
        "--loss",
        type=float,
        default=0.0,
        metavar="P",
        help="drop each datagram with probability P, on what the vehicles send and, "
        "independently, on what they receive (default 0)",
    )
    p.add_argument(
        "--duplicate",
        type=float,
        default=0.0,
        metavar="P",
        help="deliver each datagram twice with probability P, each direction (default 0)",
    )
    p.add_argument(
        "--latency",
        type=float,
        default=0.0,
        metavar="MS",
        help="hold every datagram MS real milliseconds, each direction, order kept (default 0)",
    )
    p.add_argument(
        "--fault-seed",
        type=int,
        default=None,
        metavar="N",
        help="seed of the loss and duplication draws (default: derived from --seed)",
    )
    p.set_defaults(func=run)


def sim_config_from_args(args: argparse.Namespace) -> SimConfig:
    """The simulator configuration of an ``ecfleet sim`` command line.

    The mission file (``--config``, default the shipped paper example) is read by
    :func:`~ecfleet.missions.files.config.load_mission` like every other command reads it, with
    ``--vehicles``, ``--base-port``, ``--host``, ``--gcs-port`` and ``--signing-key`` merged over
    its tables.
    """
    import dataclasses
    from pathlib import Path

    from ecfleet.errors import ConfigError, ParameterError
    from ecfleet.missions.cli.options import check_speedup
    from ecfleet.missions.examples import example_path
    from ecfleet.missions.files.config import load_mission
    from ecfleet.missions.run.sim_setup import sim_config, sim_overrides

    if args.vehicles is not None and args.vehicles < 1:
        raise ParameterError("--vehicles", "ecfleet sim", "an int >= 1", args.vehicles)
    check_speedup(args.speedup, "ecfleet sim")
    path = args.config if args.config is not None else example_path("paper.toml")
    overrides = sim_overrides(
        vehicles=args.vehicles,
        base_port=args.base_port,
        host=args.host,
        gcs_port=args.gcs_port,
        autopilot=args.autopilot,
    )
    if args.signing_key is not None:  # relative to where the command runs, not to the file
        overrides["link"] = {"signing_key": str(Path(args.signing_key).absolute())}
    try:
        spec = load_mission(path, overrides)
    except ConfigError as exc:  # a value from the command line: name the option, not the file
        option = _OPTION_OF_FIELD.get(exc.field)
        if option is None or getattr(args, option[2:].replace("-", "_")) is None:
            raise
        raise ConfigError("ecfleet sim", option, exc.problem) from None
    if args.base_port is not None and spec.vehicles.ports:
        raise ConfigError(
            spec.source,
            "vehicles.ports",
            "lists every vehicle's port, so --base-port cannot move them; drop one of the two",
        )
    gcs_port = spec.sim.gcs_port
    if args.gcs_port is None and gcs_port == 0 and PX4_GCS_PORT not in spec.ports:
        gcs_port = PX4_GCS_PORT
    cfg = sim_config(
        spec, sensor=not args.no_sensor, local_base_port=args.local_base_port, gcs_port=gcs_port
    )
    return dataclasses.replace(
        cfg, signing_key=spec.link.load_key(), faults=_faults(args), fault_seed=args.fault_seed
    )


def _faults(args: argparse.Namespace) -> Faults:
    """The link faults of ``--loss``, ``--duplicate`` and ``--latency`` (one line naming a bad one)."""
    from ecfleet.errors import ParameterError
    from ecfleet.fleet.mavlink.transport import Faults

    for flag, value in (("--loss", args.loss), ("--duplicate", args.duplicate)):
        if not 0.0 <= value <= 1.0:
            raise ParameterError(flag, "ecfleet sim", "a probability in [0, 1]", value)
    if not 0.0 <= args.latency < 60_000.0:
        raise ParameterError("--latency", "ecfleet sim", "milliseconds in [0, 60000)", args.latency)
    return Faults(args.loss, args.duplicate, args.latency / 1000.0)


def signing_state_dir(args: argparse.Namespace) -> Path:
    """Where ``ecfleet sim`` keeps the vehicles' signing state: ``--signing-state``, else the cache."""
    from ecfleet.missions.ec.reference import cache_dir

    return Path(args.signing_state) if args.signing_state else cache_dir() / "signing"


async def _serve(cfg: SimConfig, speedup: float, seed: int | None, state: Path) -> None:
    import numpy as np

    from ecfleet.fleet.mavlink.clock import ScaledClock
    from ecfleet.fleet.sim.simulator import FleetSimulator

    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    sim = FleetSimulator(
        cfg, clock=ScaledClock(speedup), rng=np.random.default_rng(seed), signing_state=state
    )
    try:
        async with sim:
            for sid in sim.vehicle_ids:
                spec = next(v for v in cfg.vehicles if v.system_id == sid)
                home = sim.home(sid)
                local = sim.local_address(sid)
                gcs_local = sim.gcs_address(sid)
                gcs_link = (
                    f", GCS link to {cfg.host}:{cfg.gcs_port} from {gcs_local[0]}:{gcs_local[1]}"
                    if gcs_local is not None
                    else ""
                )
                print(
                    f"vehicle sysid {sid}: sends to {cfg.host}:{spec.port} from {local[0]}:{local[1]}"
                    f"{gcs_link} home lat {home.latitude:.7f} lon {home.longitude:.7f}"
                    f" alt {home.altitude:.1f}"
                    f"{', ArduCopter' if spec.autopilot == 'ardupilot' else ''}",
                    flush=True,
                )
            await sim.wait_ready()
            gcs = f", GCS link to {cfg.host}:{cfg.gcs_port}" if cfg.gcs_port else ", no GCS link"
            signed = f", signed (state in {state})" if cfg.signing_key is not None else ""
            f = cfg.faults
            faults = (
                f", each way loss {f.loss:g} duplicate {f.duplicate:g} latency {f.latency * 1e3:g} ms"
                if f.active
                else ""
            )
            print(
                f"ready: {len(sim.vehicle_ids)} vehicles, speedup {speedup:g}{gcs}{signed}{faults}",
                flush=True,
            )
            await stop.wait()
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
    if sim.physics_skipped > 0:
        print(
            f"physics skipped: {sim.physics_skipped:.1f} s over all vehicles (this host was "
            f"paused, or too slow for speed-up {speedup:g}: the vehicles stood still meanwhile)"
        )
    if sim.fence_breaches > 0:
        print(f"geofence: {sim.fence_breaches} breaches of the vehicles' own fences")
    if cfg.separation > 0 and math.isfinite(sim.closest_approach):
        print(
            f"separation: closest approach {sim.closest_approach:.2f} m, "
            f"{sim.separation_breaches} closer than {cfg.separation:g} m"
        )
    stats = sim.signing_stats
    if stats is not None:
        drops = ", ".join(f"{n} {reason}" for reason, n in stats.drops.items())
        print(f"signing: {stats.signed} signed, {stats.accepted} accepted, dropped {drops}")
    print("stopped", flush=True)


def run(args: argparse.Namespace) -> int:
    """Handler of ``ecfleet sim``: returns 0 after a clean shutdown."""
    cfg = sim_config_from_args(args)
    asyncio.run(_serve(cfg, args.speedup, args.seed, signing_state_dir(args)))
    sys.stdout.flush()
    return 0
