"""`ecfleet log ...`: review, export, replay, check and recover MCAP mission logs."""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys
from collections.abc import Callable

Handler = Callable[[argparse.Namespace], int]
MAX_SKIPPED_LINES = 20  # skipped ranges `log recover` lists, one per line


# Over 60 lines: one declarative argparse block per `ecfleet log` sub-command; splitting it would
# only scatter the command-line reference.
def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``log`` and its sub-commands (info, plot, export, replay, doctor, recover) to ``subparsers``."""
    log = subparsers.add_parser(
        "log",
        help="review, export, replay, check and recover MCAP mission logs",
        description="Tools for MCAP mission logs written by `ecfleet simulate --log` and `ecfleet mission run`.",
    )
    sub = log.add_subparsers(dest="log_command", metavar="SUBCOMMAND")
    log.set_defaults(func=lambda args: (log.print_help(sys.stderr), 2)[1])

    p = sub.add_parser(
        "info", help="duration, vehicles, topics and rates, phases, final metrics, gaps, drops"
    )
    p.add_argument("file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_quiet_when_stdout_closes(_info))

    p = sub.add_parser(
        "plot", help="PNG figures: variance and gradient, variance history, Voronoi, trajectories"
    )
    p.add_argument("file")
    p.add_argument("--out", required=True, metavar="DIR", help="directory for the PNG files")
    p.add_argument(
        "--iteration",
        type=int,
        metavar="K",
        help="iteration of the variance/gradient figure (default: the first logged)",
    )
    p.set_defaults(func=_quiet_when_stdout_closes(_plot))

    p = sub.add_parser("export", help="one topic as CSV (flattened a.b / a.0 columns) or NDJSON")
    p.add_argument("file")
    p.add_argument("--topic", required=True)
    p.add_argument("--format", choices=("csv", "ndjson"), default="csv")
    p.add_argument("--out", metavar="PATH", help="output file (default: stdout)")
    p.set_defaults(func=_quiet_when_stdout_closes(_export))

    p = sub.add_parser(
        "replay", help="rebuild the estimate from the logged measurements and compare"
    )
    p.add_argument("file")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_quiet_when_stdout_closes(_replay))

    p = sub.add_parser("doctor", help="structural check, past damage; exit 1 listing every problem")
    p.add_argument("file")
    p.add_argument("--json", action="store_true")
    p.add_argument(
        "--strict-message-order",
        action="store_true",
        help="treat a channel whose log_time decreases as a problem, not a warning",
    )
    p.set_defaults(func=_quiet_when_stdout_closes(_doctor))

    p = sub.add_parser(
        "recover",
        help="salvage a damaged, truncated or crashed log (exit 0 all data, 3 lossy, 1 nothing)",
    )
    p.add_argument("file")
    p.add_argument(
        "-o",
        "--out",
        metavar="OUT",
        help="output (default: FILE without .part, else NAME.recovered.mcap)",
    )
    p.set_defaults(func=_quiet_when_stdout_closes(_recover))


def _quiet_when_stdout_closes(handler: Handler) -> Handler:
    """``handler`` that ends quietly when its reader goes away mid-output.

    ``ecfleet log export F | head`` closes the pipe early; like a Unix tool stopped by
    SIGPIPE the command stops writing, with no traceback. Output streamed by the command
    ends it with exit 0; a report printed with :func:`_write` keeps the command's exit code.
    """

    @functools.wraps(handler)
    def run(args: argparse.Namespace) -> int:
        try:
            code = handler(args)
            sys.stdout.flush()
        except BrokenPipeError:
            _silence_stdout()
            return 0
        return code

    return run


def _silence_stdout() -> None:
    """Point stdout at /dev/null: the interpreter's flush at exit must not fail a second time."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)


def _write(lines: list[str]) -> None:
    """Print ``lines``; a closed stdout (``| head``) only ends the output, the command goes on."""
    try:
        sys.stdout.write("".join(line + "\n" for line in lines))
        sys.stdout.flush()
    except BrokenPipeError:
        _silence_stdout()


def _json_line(obj: object) -> str:
    return json.dumps(obj, indent=None)


def _info(args: argparse.Namespace) -> int:
    from ecfleet.logs.reader import MissionLogReader
    from ecfleet.logs.review import format_info, info

    with MissionLogReader(args.file) as reader:
        result = info(reader)
    _write([_json_line(result) if args.json else format_info(result)])
    return 0


def _plot(args: argparse.Namespace) -> int:
    from ecfleet.logs.reader import MissionLogReader
    from ecfleet.missions.review.plots import plot_log

    with MissionLogReader(args.file) as reader:
        paths = plot_log(reader, args.out, args.iteration)
    _write([str(path) for path in paths])
    return 0


def _export(args: argparse.Namespace) -> int:
    from ecfleet.logs.reader import MissionLogReader
    from ecfleet.logs.review import export

    with MissionLogReader(args.file) as reader:
        reader.require_topic(args.topic)
        if args.out:
            with open(args.out, "w", newline="") as out:
                n = export(reader, args.topic, args.format, out)
            print(f"{n} messages written to {args.out}", file=sys.stderr)
        else:
            export(reader, args.topic, args.format, sys.stdout)
    return 0


def _replay(args: argparse.Namespace) -> int:
    from ecfleet.logs.reader import MissionLogReader
    from ecfleet.missions.review.replay import format_replay, replay

    with MissionLogReader(args.file) as reader:
        result = replay(reader)
    _write([_json_line(result) if args.json else format_replay(result)])
    return 0


def _doctor(args: argparse.Namespace) -> int:
    from ecfleet.logs.integrity import doctor

    report = doctor(args.file, strict_message_order=args.strict_message_order)
    if args.json:
        _write([_json_line(report.as_dict())])
    else:
        verdict = "OK" if report.ok else "PROBLEMS"
        _write(
            [f"{report.path}: {verdict} ({report.messages} messages, {report.chunks} chunks)"]
            + [f"  problem: {line}" for line in report.problems]
            + [f"  warning: {line}" for line in report.warnings]
        )
    return 0 if report.ok else 1


def _recover(args: argparse.Namespace) -> int:
    from ecfleet.logs.recover import recover

    result = recover(args.file, args.out)
    of = f" of {result.expected}" if result.expected is not None else ""
    if result.lossy:
        state = f"lossy: {result.reason}"
    else:
        state = f"complete; {result.reason}" if result.reason else "complete"
    lines = [f"recovered {result.messages}{of} messages into {result.out} ({state})"]
    lines += [f"  skipped {s.describe()}" for s in result.skipped[:MAX_SKIPPED_LINES]]
    if len(result.skipped) > MAX_SKIPPED_LINES:
        lines.append(f"  ... and {len(result.skipped) - MAX_SKIPPED_LINES} more skipped ranges")
    _write(lines)
    return 3 if result.lossy else 0
