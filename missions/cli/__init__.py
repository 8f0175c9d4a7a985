"""The `ecfleet` command line: one parser, one module per command group in this package.

Exit codes by error class are in :mod:`~ecfleet.missions.cli.exits`.
"""

from __future__ import annotations

import os
import signal
import sys


def _interrupted_on_start(signum: int, frame: object) -> None:
    """Ctrl-C before :func:`main` runs: nothing started yet, so leave at once, quietly (130)."""
    os.write(2, b"ecfleet: interrupted\n")
    os._exit(130)


# Run as the `ecfleet` command (or `python -m ecfleet`): a Ctrl-C while this
# module and argparse load ends the command without a traceback; main() takes over from there.
_main = sys.modules.get("__main__")
if sys.argv[:1] == ["-m"] or os.path.basename(getattr(_main, "__file__", "") or "") == "ecfleet":
    try:  # noqa: SIM105 (contextlib would widen the window this closes)
        signal.signal(signal.SIGINT, _interrupted_on_start)
    except ValueError:  # imported from another thread than the main one: not the command
        pass

import argparse  # noqa: E402
import importlib  # noqa: E402
from collections.abc import Sequence  # noqa: E402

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
    try:
        if signal.getsignal(signal.SIGINT) is _interrupted_on_start:
            signal.signal(signal.SIGINT, signal.default_int_handler)
        # Inside the try: the sub-commands' modules import numpy and the rest, which takes long
        # enough for a Ctrl-C to land there; held until they have (see interrupts_deferred).
        from ecfleet.missions.cli.interrupts import interrupts_deferred

        with interrupts_deferred():
            parser = build_parser()
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help(sys.stderr)
            return 2
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("ecfleet: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        user = _user_error(exc)
        if user is None:
            raise
        print(f"ecfleet: error: {user}", file=sys.stderr)
        code = user_exit_code(user)
        assert code is not None  # _user_error keeps ecfleet errors only
        return code


def _user_error(exc: BaseException) -> BaseException | None:
    """The user-facing error in ``exc``: itself, or the only kind inside a task group's exception group."""
    if isinstance(exc, BaseExceptionGroup):
        leaves = [_user_error(e) for e in exc.exceptions]
        return leaves[0] if leaves and all(leaf is not None for leaf in leaves) else None
    return exc if user_exit_code(exc) is not None else None


def user_exit_code(exc: BaseException) -> int | None:
    """The exit code of an ecfleet error (:mod:`~ecfleet.missions.cli.exits`), None for a bug."""
    from ecfleet.missions.cli.exits import exit_code

    return exit_code(exc)
