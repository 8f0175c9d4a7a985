"""Command-line options shared by the commands that fly a mission (`mission run`, `mission resume`, `demo`)."""

from __future__ import annotations

import argparse

from ecfleet.logs.live import DEFAULT_PORT as LIVE_PORT

# The fastest clock any command runs: beyond it a simulator's physics and a controller's
# setpoint stream (20 Hz of mission time, 2000 a second at 100) cannot keep up on any machine.
MAX_SPEEDUP = 100.0


def add_link_options(p: argparse.ArgumentParser, key_source: str, note: str = "") -> None:
    """``--signing-key FILE`` (overriding ``key_source``'s [link] signing_key) and ``--live [PORT]``."""
    p.add_argument(
        "--signing-key",
        default=None,
        metavar="FILE",
        help="MAVLink 2 signing with the key in FILE (mode 0600, 64 hex characters); overrides "
        f"{key_source} [link] signing_key{note}",
    )
    p.add_argument(
        "--live",
        nargs="?",
        type=int,
        const=LIVE_PORT,
        metavar="PORT",
        help=f"serve the log's topics live to Foxglove on ws://127.0.0.1:PORT (default {LIVE_PORT})",
    )


def check_speedup(value: float, command: str) -> float:
    """``value`` if it is a speed-up in (0, :data:`MAX_SPEEDUP`]; else one-line ParameterError (exit 2)."""
    from ecfleet.errors import ParameterError

    if not 0.0 < value <= MAX_SPEEDUP:  # NaN fails too
        raise ParameterError("--speedup", command, f"a float in (0, {MAX_SPEEDUP:g}]", value)
    return value


def add_speedup_option(p: argparse.ArgumentParser) -> None:
    """``--speedup S``: the vehicles' clock rate (default 1, real vehicles)."""
    p.add_argument(
        "--speedup",
        type=float,
        default=1.0,
        help="clock rate of the vehicles: 1 for real vehicles, the simulator's --speedup for "
        f"`ecfleet sim` (at most {MAX_SPEEDUP:g})",
    )
