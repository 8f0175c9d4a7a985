"""`ecfleet mission resume LOG`: continue a mission whose controller died, from its log."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from ecfleet.missions.cli.options import add_link_options, add_speedup_option, check_speedup
from ecfleet.missions.files.specs import LinkSpec


def register(msub: argparse._SubParsersAction) -> None:
    """Add ``resume`` to the ``mission`` sub-commands ``msub``."""
    resume = msub.add_parser(
        "resume",
        help="continue a mission from its log (finished or .mcap.part) after the controller died",
        description="Rebuild the estimator and planner from LOG (a finished .mcap, or the "
        ".mcap.part a killed controller left, read through `log recover`) by replaying its "
        "iterations, reconnect to the vehicles where they are (airborne ones are not launched "
        "again), continue the EC iterations and write DIR/mission.mcap: the old iterations at "
        "their original times, then the new ones. Exit codes as `mission run`.",
    )
    resume.add_argument("log", metavar="LOG", help="the mission log to continue")
    resume.add_argument(
        "--out",
        metavar="DIR",
        default="ecfleet-resume",
        help="output folder (default ./ecfleet-resume/); must not hold LOG",
    )
    add_speedup_option(resume)
    resume.add_argument(
        "--connect-timeout", type=float, default=30.0, help="wait for every vehicle, s"
    )
    resume.add_argument(
        "--json", action="store_true", help="print the final summary as one JSON object"
    )
    resume.add_argument("--quiet", action="store_true", help="no live progress lines")
    add_link_options(resume, "the logged", " (a demo's temporary key is gone after the demo)")
    # The planner stream and the estimator are the logged ones; `mission run`'s
    # other options do not apply.
    resume.set_defaults(func=_resume, seed=None, estimator=None)


def _resume(args: argparse.Namespace) -> int:
    from ecfleet.logs.errors import LogUsageError
    from ecfleet.missions.cli.run import _finish, _fly
    from ecfleet.missions.run.resume import load_continuation

    check_speedup(args.speedup, "ecfleet mission resume")
    source, out = Path(args.log), Path(args.out)
    if (out / "mission.mcap").resolve() in (
        source.resolve(),
        source.resolve().with_name(source.name.removesuffix(".part")),
    ):
        raise LogUsageError(
            f"--out {out}: the new log would overwrite {source}; choose another --out"
        )
    cont = load_continuation(source, args.speedup)
    spec = cont.spec
    if args.signing_key is not None:
        spec = replace(spec, link=LinkSpec(str(Path(args.signing_key).absolute())))
    spec.link.load_key()  # a missing or bad key file fails before anything is written
    if cont.complete:
        print(
            f"{source}: the mission already completed at iteration {cont.k} "
            "(Phase II converged); nothing to resume",
            file=sys.stderr,
        )
        return 0
    print(
        f"{source}: resuming after iteration {cont.k} (phase {cont.core.model.planner.phase}, "
        f"{cont.measurements} measurements"
        + (f", {cont.orphans} of an unfinished iteration" if cont.orphans else "")
        + ")",
        file=sys.stderr,
    )
    summary = _fly(
        spec, args, speedup=args.speedup, connect_timeout=args.connect_timeout, resume=cont
    )
    return _finish(summary, spec, args)
