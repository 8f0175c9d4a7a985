"""The `ecfleet` command line: one parser, sub-commands registered by the packages that own them."""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

# The matrices here are small (hundreds to a few thousand rows) and the event loop shares two
# cores with the simulator: a multi-threaded BLAS only oversubscribes them (measured 3-20x
# slower GP updates). Set before numpy loads; an explicit setting in the environment wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

# Each module exposes ``register(subparsers)`` and keeps heavy imports inside its handlers,
# so `ecfleet --help` stays fast.
COMMAND_MODULES = (
    "ecfleet.missions.cli.simulate",
    "ecfleet.missions.cli.sweep",
    "ecfleet.missions.cli.run",
    "ecfleet.missions.cli.sim",
    "ecfleet.missions.cli.log",
)


def build_parser() -> argparse.ArgumentParser:
    """Return the top-level parser with every sub-command registered."""
    parser = argparse.ArgumentParser(
        prog="ecfleet",
        description=(
            "Fly a MAVLink drone fleet to map an unknown field with Gaussian-process regression "
            "and cover it optimally (the EC algorithm)."
        ),
    )
    parser.add_argument("--version", action="version", version=f"ecfleet {_version()}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("ecfleet")
    except PackageNotFoundError:
        return "unknown"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line and return its exit code.

    User errors (bad input, unreachable vehicles, broken log files) are printed as one
    line on stderr with a non-zero exit code; any other exception is a bug and keeps
    its traceback.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("ecfleet: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        user = _user_error(exc)
        if user is None:
            raise
        print(f"ecfleet: error: {user}", file=sys.stderr)
        return int(type(user).exit_code)  # type: ignore[attr-defined]


def _user_error(exc: BaseException) -> BaseException | None:
    """The user-facing error in ``exc``: itself, or the only kind inside a task group's exception group."""
    if isinstance(exc, BaseExceptionGroup):
        leaves = [_user_error(e) for e in exc.exceptions]
        return leaves[0] if leaves and all(leaf is not None for leaf in leaves) else None
    return exc if getattr(type(exc), "exit_code", None) is not None else None
