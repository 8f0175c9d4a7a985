"""`ecfleet log ...`: review, export, replay, check and recover MCAP mission logs."""

from __future__ import annotations

import argparse
import json
import os
import sys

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
    p.set_defaults(func=_info)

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
    p.set_defaults(func=_plot)

    p = sub.add_parser("export", help="one topic as CSV (flattened a.b / a.0 columns) or NDJSON")
    p.add_argument("file")
    p.add_argument("--topic", required=True)
    p.add_argument("--format", choices=("csv", "ndjson"), default="csv")
    p.add_argument("--out", metavar="PATH", help="output file (default: stdout)")
    p.set_defaults(func=_export)

    p = sub.add_parser(
        "replay", help="rebuild the estimate from the logged measurements and compare"
    )
    p.add_argument("file")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_replay)

    p = sub.add_parser("doctor", help="structural check, past damage; exit 1 listing every problem")
    p.add_argument("file")
    p.add_argument("--json", action="store_true")
    p.add_argument(
        "--strict-message-order",
        action="store_true",
        help="treat a channel whose log_time decreases as a problem, not a warning",
    )
    p.set_defaults(func=_doctor)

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
    p.set_defaults(func=_recover)


def _print_json(obj: object) -> None:
    json.dump(obj, sys.stdout, indent=None)
    sys.stdout.write("\n")


def _info(args: argparse.Namespace) -> int:
    from ecfleet.logs.reader import MissionLogReader
    from ecfleet.logs.review import format_info, info

    with MissionLogReader(args.file) as reader:
        result = info(reader)
    if args.json:
        _print_json(result)
    else:
        print(format_info(result))
    return 0


def _plot(args: argparse.Namespace) -> int:
    from ecfleet.logs.reader import MissionLogReader
    from ecfleet.missions.review.plots import plot_log

    with MissionLogReader(args.file) as reader:
        paths = plot_log(reader, args.out, args.iteration)
    for path in paths:
        print(path)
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
            try:
                export(reader, args.topic, args.format, sys.stdout)
                sys.stdout.flush()
            except BrokenPipeError:  # `| head`: the reader went away; that is not an error
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0


def _replay(args: argparse.Namespace) -> int:
    from ecfleet.logs.reader import MissionLogReader
    from ecfleet.missions.review.replay import format_replay, replay

    with MissionLogReader(args.file) as reader:
        result = replay(reader)
    if args.json:
        _print_json(result)
    else:
        print(format_replay(result))
    return 0


def _doctor(args: argparse.Namespace) -> int:
    from ecfleet.logs.integrity import doctor

    report = doctor(args.file, strict_message_order=args.strict_message_order)
    if args.json:
        _print_json(report.as_dict())
    else:
        print(
            f"{report.path}: {'OK' if report.ok else 'PROBLEMS'} ({report.messages} messages, {report.chunks} chunks)"
        )
        for line in report.problems:
            print(f"  problem: {line}")
        for line in report.warnings:
            print(f"  warning: {line}")
    return 0 if report.ok else 1


def _recover(args: argparse.Namespace) -> int:
    from ecfleet.logs.recover import recover

    result = recover(args.file, args.out)
    of = f" of {result.expected}" if result.expected is not None else ""
    if result.lossy:
        state = f"lossy: {result.reason}"
    else:
        state = f"complete; {result.reason}" if result.reason else "complete"
    print(f"recovered {result.messages}{of} messages into {result.out} ({state})")
    for skipped in result.skipped[:MAX_SKIPPED_LINES]:
        print(f"  skipped {skipped.describe()}")
    if len(result.skipped) > MAX_SKIPPED_LINES:
        print(f"  ... and {len(result.skipped) - MAX_SKIPPED_LINES} more skipped ranges")
    return 3 if result.lossy else 0
