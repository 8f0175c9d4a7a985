"""`ecfleet simulate`: a mission flown in-process by simulated vehicles, without MAVLink."""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

from ecfleet.estimation.factory import ESTIMATORS
from ecfleet.missions.cli.figures import metres_text, prior_text, seconds_text
from ecfleet.missions.ec.planner import PHASE2_STARTS, PLANNERS


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``simulate`` to ``subparsers``."""
    p = subparsers.add_parser(
        "simulate",
        help="fly a mission in-process with simulated vehicles (no MAVLink)",
        description="Fly the EC algorithm in-process: the simulator's vehicles under the mission's "
        "[sim] limits, reading the [truth] field as they fly. Prints the result; --json emits it "
        "as one object.",
    )
    src = p.add_mutually_exclusive_group()
    src.add_argument("--preset", default=None, help="built-in scenario (default: paper)")
    src.add_argument(
        "--config",
        metavar="FILE",
        help="mission TOML with [domain], [truth], [estimator], [planner]",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="random seed (default 0); a seed reproduces a run bit for bit",
    )
    p.add_argument(
        "--planner",
        choices=PLANNERS,
        help="planner variant (default: the file's, paper for the preset)",
    )
    p.add_argument(
        "--estimator",
        choices=ESTIMATORS,
        help="estimator (default: the file's, exact for the preset)",
    )
    p.add_argument(
        "--vehicles",
        type=int,
        metavar="N",
        help="number of agents (default: the file's, 8 for the preset)",
    )
    p.add_argument("--log", metavar="FILE", help="write the run to an MCAP log")
    p.add_argument(
        "--phase2-start",
        choices=PHASE2_STARTS,
        help="Phase II start: local (the paper: Lloyd from where the agents are) or global "
        "(multi-start Lloyd on the estimate, then the agents reassigned); default: the file's",
    )
    p.add_argument(
        "--no-reference",
        action="store_true",
        help="skip the best-known cost (coverage_cost_ratio, final_cost, best_known_cost are null)",
    )
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument(
        "--explain",
        action="store_true",
        help="say on stderr which values were derived from the mission's geometry, and why",
    )
    p.set_defaults(func=run)


def scenario_overrides(
    planner: str | None = None,
    vehicles: int | None = None,
    phase2_start: str | None = None,
    estimator: str | None = None,
) -> dict[str, Any]:
    """Mission tables for the command-line options that override a file or preset."""
    out: dict[str, Any] = {}
    if planner:
        out["planner"] = {"name": planner}
    if vehicles is not None:
        out["vehicles"] = {"count": vehicles}
    if phase2_start:
        out["planner"] = out.get("planner", {}) | {"phase2_start": phase2_start}
    if estimator:  # through the reader, so its memory estimate covers the estimator used
        out["estimator"] = {"kind": estimator}
    return out


def load_scenario(config: str | None, preset: str | None, overrides: dict[str, Any]) -> Any:
    """The validated mission of ``--config FILE`` or ``--preset NAME`` (default: paper)."""
    from ecfleet.missions.files.config import load_mission, preset_mission

    if config:
        return load_mission(config, overrides)
    return preset_mission(preset or "paper", overrides)


def run(args: argparse.Namespace) -> int:
    """Handler of ``ecfleet simulate``."""
    import numpy as np

    from ecfleet.missions.run.simulate import run_simulation

    overrides = scenario_overrides(args.planner, args.vehicles, args.phase2_start, args.estimator)
    spec = load_scenario(args.config, args.preset, overrides)
    if args.explain:
        for line in spec.explain():
            print(line, file=sys.stderr)
    rng = np.random.default_rng(args.seed)
    reference = None if args.no_reference else best_known_with_progress
    start = time.perf_counter()
    if args.log:
        from ecfleet.logs.writer import MissionLog
        from ecfleet.missions.files.build import log_config

        config = log_config(spec, None, {"kind": "simulate", "seed": args.seed})
        with MissionLog(args.log, config, start_time_ns=time.time_ns()) as log:
            result = run_simulation(spec, rng, log=log, reference=reference)
            summary = result.as_dict() | {"wall_s": time.perf_counter() - start}
            log.summary(summary)
        summary["log_path"] = str(args.log)
    else:
        result = run_simulation(spec, rng, reference=reference)
        summary = result.as_dict() | {"wall_s": time.perf_counter() - start}
    if args.json:
        json.dump(summary, sys.stdout)
        sys.stdout.write("\n")
    else:
        _print_summary(summary)
    return 0


def best_known_with_progress(domain: Any, field: Any, n_agents: int) -> Any:
    """The best-known coverage (:func:`~ecfleet.missions.ec.reference.best_known`), with progress on stderr.

    A new field takes a few seconds (the result is cached): on a terminal one line counts the
    Lloyd runs; otherwise one line says what is being computed.
    """
    from ecfleet.missions.ec.reference import best_known

    tty = sys.stderr.isatty()
    shown = False

    def say(message: str) -> None:
        nonlocal shown
        if tty:
            print("\r" + message, end="", file=sys.stderr, flush=True)
        elif not shown:
            print(
                f"{message.split(':')[0]}: computing for this field (cached afterwards)",
                file=sys.stderr,
            )
        shown = True

    reference = best_known(domain, field, n_agents, progress=say)
    if shown and tty:
        print(file=sys.stderr)
    return reference


def _print_summary(s: dict[str, Any]) -> None:
    phase2 = s["iterations_to_phase2"]

    def num(key: str, fmt: str) -> str:
        return "(skipped: --no-reference)" if s[key] is None else format(s[key], fmt)

    lines = [
        f"phase II reached at iteration   {phase2 if phase2 is not None else 'never'}",
        f"iterations (total)              {s['iterations_total']}"
        + ("" if s["completed"] else " (stopped at max_iterations)"),
        f"measurements                    {s['measurements']}",
        f"coverage cost ratio (H / H*)    {num('coverage_cost_ratio', '.4f')}",
        f"final cost H                    {num('final_cost', '.6g')}",
        f"best-known cost H*              {num('best_known_cost', '.6g')}",
        f"estimate RMSE                   {s['rmse']:.4g}",
        f"max posterior variance          {s['max_variance']:.4g}",
        f"mission time                    {seconds_text(s['mission_time_s'])}",
        f"distance travelled              {s['distance_travelled']:.4g} m",
        f"readings                        {s['readings']}",
        f"closest approach                {metres_text(s['min_separation_m'])}",
        f"GP prior at the end             {prior_text(s.get('prior', {}))}",
        f"wall time                       {s['wall_s']:.2f} s",
    ]
    if "log_path" in s:
        lines.append(f"log                             {s['log_path']}")
    print("\n".join(lines))
