"""`ecfleet mission run` and `ecfleet demo`: fly EC over MAVLink against real or simulated vehicles."""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path
from typing import Any

from ecfleet.estimation.factory import ESTIMATORS
from ecfleet.missions.cli import resume as resume_cli
from ecfleet.missions.cli.figures import metres_text, prior_text, seconds_text
from ecfleet.missions.cli.options import add_link_options, add_speedup_option, check_speedup
from ecfleet.missions.examples import example_path


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``mission`` and ``demo`` to ``subparsers``."""
    mission = subparsers.add_parser("mission", help="fly a mission file over MAVLink")
    msub = mission.add_subparsers(dest="mission_command", metavar="COMMAND")
    run = msub.add_parser(
        "run",
        help="fly the EC algorithm on the vehicles of a mission file",
        description="Connect to every vehicle of FILE, arm, take off, run EC until Phase II "
        "converges, then the end action. Logs everything to DIR/mission.mcap.",
    )
    run.add_argument("file", metavar="FILE", help="mission TOML (see missions/examples/paper.toml)")
    _common(run, default_out="ecfleet-mission")
    add_speedup_option(run)
    run.add_argument(
        "--connect-timeout", type=float, default=30.0, help="pre-flight wait for every vehicle, s"
    )
    run.set_defaults(func=_run)
    resume_cli.register(msub)
    mission.set_defaults(func=lambda a: _missing_sub(mission))

    demo = subparsers.add_parser(
        "demo",
        help="start the built-in simulator and fly the paper example against it",
        description="Start `ecfleet sim` for the paper example on loopback UDP, fly the mission "
        "against it as a real MAVLink client, write the MCAP log and the review plots to DIR.",
    )
    demo.add_argument("--vehicles", type=int, default=8, help="number of vehicles (default 8)")
    demo.add_argument("--speedup", type=float, default=5.0, help="simulation speed-up (default 5)")
    demo.add_argument(
        "--base-port", type=int, default=14540, help="vehicle i uses UDP base-port + i"
    )
    _common(demo, default_out="ecfleet-demo")
    demo.set_defaults(func=_demo)


def _missing_sub(parser: argparse.ArgumentParser) -> int:
    parser.print_help(sys.stderr)
    return 2


def _common(p: argparse.ArgumentParser, default_out: str) -> None:
    p.add_argument(
        "--out",
        metavar="DIR",
        default=default_out,
        help=f"output folder (default ./{default_out}/)",
    )
    p.add_argument("--seed", type=int, default=0, help="planner seed (default 0)")
    p.add_argument("--estimator", choices=ESTIMATORS, help="override the file's estimator")
    p.add_argument("--json", action="store_true", help="print the final summary as one JSON object")
    p.add_argument("--quiet", action="store_true", help="no live progress lines")
    add_link_options(p, "the file's")


def _run(args: argparse.Namespace) -> int:
    from ecfleet.missions.files.config import load_mission

    check_speedup(args.speedup, "ecfleet mission run")
    overrides = {"estimator": {"kind": args.estimator}} if args.estimator else {}
    overrides |= _signing_override(args.signing_key)
    spec = load_mission(args.file, overrides)
    spec.link.load_key()  # a bad key file fails before anything is written
    summary = _fly(spec, args, speedup=args.speedup, connect_timeout=args.connect_timeout)
    return _finish(summary, spec, args)


def _fly(
    spec: Any,
    args: argparse.Namespace,
    speedup: float,
    connect_timeout: float,
    resume: Any = None,
) -> dict[str, Any]:
    """Fly ``spec``; on any exit but success the summary is still printed with ``--json`` first.

    ``resume``: a :class:`~ecfleet.missions.run.resume.Continuation` to continue instead.
    Stopped before the mission could account for anything (Ctrl-C while modules load, a
    worker that cannot start), the summary is that of nothing flown.
    """
    stopped_by: list[str] = []  # "interrupted" (Ctrl-C) or "terminated" (SIGTERM), once
    outcome: dict[str, Any] = {}
    try:
        return _fly_mission(spec, args, speedup, connect_timeout, resume, outcome, stopped_by)
    except BaseException as exc:
        import asyncio

        from ecfleet.missions.run.outcome import VehiclesNotDown, early_summary

        if isinstance(exc, SystemExit):
            raise
        interrupt = isinstance(exc, (asyncio.CancelledError, KeyboardInterrupt))
        why = stopped_by[0] if stopped_by else ("interrupted" if interrupt else None)
        summary = outcome.get("summary") or early_summary(
            spec, Path(args.out) / "mission.mcap", exc
        )
        if args.json:
            _print_json(summary)
        if summary["vehicles_not_down"]:
            # Whatever stopped the mission, vehicles it armed may still be flying: exit 4.
            stopped = summary.get("error") or why
            action = spec.flight.end_action
            raise VehiclesNotDown(summary["vehicles_not_down"], action, stopped) from None
        if why == "terminated":
            print("ecfleet: terminated", file=sys.stderr)
            raise SystemExit(143) from None
        if interrupt:
            raise KeyboardInterrupt from None  # `ecfleet: interrupted`, exit 130
        raise


def _fly_mission(
    spec: Any,
    args: argparse.Namespace,
    speedup: float,
    connect_timeout: float,
    resume: Any,
    outcome: dict[str, Any],
    stopped_by: list[str],
) -> dict[str, Any]:
    """The mission itself: ``outcome["summary"]`` is set whenever it got as far as a log."""
    from ecfleet.missions.cli.interrupts import interrupts_deferred

    with interrupts_deferred():  # a Ctrl-C in these imports is raised here, not lost in them
        import asyncio

        import numpy as np

        from ecfleet.fleet.mavlink.clock import ScaledClock
        from ecfleet.logs.live import serving
        from ecfleet.missions.run.progress import Progress
        from ecfleet.missions.run.runner import run_mission

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    progress = Progress(quiet=args.quiet)

    async def fly() -> dict[str, Any]:
        # Ctrl-C and SIGTERM stop the mission the same way: safe stop, log finished, summary.
        # Once: another one while the vehicles are told to hold and land (every wait bounded)
        # must not cut that short.
        task = asyncio.current_task()
        assert task is not None

        def on_signal(why: str) -> None:
            if stopped_by:
                progress.message(
                    "already stopping: the vehicles are told to hold, then to "
                    f"{spec.flight.end_action} (every wait is bounded); the summary follows"
                )
                return
            stopped_by.append(why)
            task.cancel()

        loop = asyncio.get_running_loop()
        loop.add_signal_handler(signal.SIGINT, on_signal, "interrupted")
        loop.add_signal_handler(signal.SIGTERM, on_signal, "terminated")
        return await run_mission(
            spec,
            out_dir=out,
            clock=ScaledClock(speedup),
            rng=np.random.default_rng(args.seed),
            progress=progress,
            connect_timeout=connect_timeout,
            outcome=outcome,
            resume=resume,
        )

    with serving(args.live, progress.message):
        return asyncio.run(fly())


def _finish(summary: dict[str, Any], spec: Any, args: argparse.Namespace) -> int:
    """Report ``summary``; the exit code says whether Phase II converged and every vehicle is down."""
    from ecfleet.missions.run.outcome import VehiclesNotDown

    _report(summary, args)
    if summary["vehicles_not_down"]:
        raise VehiclesNotDown(summary["vehicles_not_down"], spec.flight.end_action)
    return 0 if summary.get("completed") else 1


def _signing_override(key_file: str | None) -> dict[str, Any]:
    """The [link] override of ``--signing-key`` (a path relative to where the command runs)."""
    if key_file is None:
        return {}
    return {"link": {"signing_key": str(Path(key_file).absolute())}}


def _demo(args: argparse.Namespace) -> int:
    """``ecfleet demo``: always signed, with ``--signing-key`` or a fresh key in a 0600 temp file."""
    import tempfile

    from ecfleet.fleet.mavlink.signing import create_key_file, load_signing_key

    check_speedup(args.speedup, "ecfleet demo")
    if args.signing_key is not None:
        load_signing_key(args.signing_key)
        return _demo_signed(args, Path(args.signing_key).absolute())
    # The simulator is a child process: both sides read the key from the one file, which lives
    # in a private folder removed with the demo.
    with tempfile.TemporaryDirectory(prefix="ecfleet-demo-key-") as folder:
        key_file = Path(folder) / "signing.key"
        create_key_file(key_file)
        # A key used once: its vehicles' signing state goes with it, not to the cache.
        return _demo_signed(args, key_file, Path(folder) / "signing-state")


def _demo_signed(args: argparse.Namespace, key_file: Path, state: Path | None = None) -> int:
    from ecfleet.missions.files.config import load_mission
    from ecfleet.missions.run.demo import SimulatorProcess, check_ports_free, write_plots

    if args.vehicles < 1:
        from ecfleet.errors import ParameterError

        raise ParameterError("--vehicles", "ecfleet demo", "an int >= 1", args.vehicles)
    path = example_path("paper.toml")
    spec = load_mission(
        path,
        {
            "vehicles": {"count": args.vehicles, "base_port": args.base_port},
            "mission": {"min_vehicles": 1},
        }
        | ({"estimator": {"kind": args.estimator}} if args.estimator else {})
        | _signing_override(str(key_file)),
    )
    check_ports_free(spec.vehicles.host, spec.ports)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    simulator = SimulatorProcess(
        path,
        vehicles=args.vehicles,
        base_port=args.base_port,
        speedup=args.speedup,
        seed=args.seed,
        log_dir=out,
    )
    simulator.args += ["--signing-key", str(key_file)]
    if state is not None:
        simulator.args += ["--signing-state", str(state)]
    with simulator:
        summary = _fly(spec, args, speedup=args.speedup, connect_timeout=30.0)
    summary["plots"] = [str(p) for p in write_plots(Path(summary["log_path"]), out)]
    return _finish(summary, spec, args)


def _report(summary: dict[str, Any], args: argparse.Namespace) -> None:
    if args.json:
        _print_json(summary)
        return
    ratio = summary.get("coverage_cost_ratio")
    lines = [
        "mission " + ("complete" if summary.get("completed") else "NOT complete"),
        f"  phase II at iteration     {summary['iterations_to_phase2']}",
        f"  iterations                {summary['iterations_total']}",
        f"  measurements              {summary['measurements']}",
        f"  coverage cost ratio       {ratio:.4f}"
        if ratio is not None
        else "  coverage cost ratio       (no simulated truth)",
        f"  vehicles dropped          {summary['vehicles_lost'] or 'none'}",
        f"  vehicles                  {_states(summary['vehicles'])}",
        f"  late setpoints            {100 * summary['late_setpoint_fraction']:.2f} %",
        f"  mission time              {seconds_text(summary.get('mission_time_s'))}",
        f"  distance travelled        {summary['distance_travelled']:.4g} m",
        f"  readings                  {summary.get('readings', 0)}",
        f"  closest approach          {metres_text(summary.get('min_separation_m'))}",
        f"  GP prior at the end       {prior_text(summary.get('prior', {}))}",
        f"  wall time                 {summary['wall_s']:.1f} s",
        f"  log                       {summary['log_path']}",
    ]
    lines += [f"  plot                      {p}" for p in summary.get("plots", [])]
    print("\n".join(lines))


def _states(vehicles: dict[str, dict[str, Any]]) -> str:
    """``"8 landed"`` or ``"6 landed; unknown: 3, 5"``: the vehicles that flew or are armed."""
    by_state: dict[str, list[str]] = {}
    for v, st in vehicles.items():
        if st["launched"] or st["armed"]:
            by_state.setdefault(st["state"], []).append(v)
    landed = len(by_state.pop("landed", []))
    rest = "; ".join(f"{state}: {', '.join(ids)}" for state, ids in sorted(by_state.items()))
    return f"{landed} landed" + (f"; {rest}" if rest else "")


def _print_json(summary: dict[str, Any]) -> None:
    json.dump(summary, sys.stdout)
    sys.stdout.write("\n")
    sys.stdout.flush()
