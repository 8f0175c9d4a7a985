"""`ecfleet sweep`: Monte-Carlo runs of ``ecfleet simulate`` (seeds x planners x configs) on Dask."""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from ecfleet.estimation.factory import ESTIMATORS
from ecfleet.missions.ec.planner import PHASE2_STARTS, PLANNERS

DEFAULT_OUT = "ecfleet-sweep"


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``sweep`` to ``subparsers``."""
    p = subparsers.add_parser(
        "sweep",
        help="many `ecfleet simulate` runs (seeds x planners x configs) on a Dask cluster",
        description="Run `ecfleet simulate` for every combination of seed, source (--preset / "
        "--config), planner, Phase II start, estimator and vehicle count, on a local Dask cluster "
        "(this machine's cores) or an existing one (--scheduler). A run gives the same result as "
        "`ecfleet simulate` with the same seed and options. Rows go to DIR/runs.jsonl as they "
        "finish; DIR/sweep.json holds {runs, summary}. Options given several times multiply.",
    )
    p.add_argument(
        "--preset",
        action="append",
        default=[],
        help="built-in scenario (repeatable; default paper)",
    )
    p.add_argument("--config", action="append", default=[], metavar="FILE", help="mission TOML")
    p.add_argument("--seeds", default="0-9", help="seeds: 0-99, 1,2,5 or 0-9,20-29 (default 0-9)")
    p.add_argument("--planner", action="append", choices=PLANNERS, help="planner variant")
    p.add_argument("--phase2-start", action="append", choices=PHASE2_STARTS, help="Phase II start")
    p.add_argument("--estimator", action="append", choices=ESTIMATORS, help="estimator")
    p.add_argument("--vehicles", action="append", type=int, metavar="N", help="number of agents")
    p.add_argument(
        "--no-reference",
        action="store_true",
        help="skip the best-known cost (ratios are null)",
    )
    p.add_argument(
        "--scheduler",
        metavar="tcp://HOST:PORT",
        help="address of a running Dask scheduler (default: a local cluster)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=os.cpu_count() or 1,
        help="local cluster: worker processes (default: this machine's cores)",
    )
    p.add_argument(
        "--out",
        metavar="DIR",
        default=DEFAULT_OUT,
        help=f"output folder (default ./{DEFAULT_OUT}/)",
    )
    p.add_argument("--json", action="store_true", help='print {"runs": [...], "summary": {...}}')
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _jobs(args: argparse.Namespace) -> list[Any]:
    from ecfleet.missions.cli.simulate import load_scenario, scenario_overrides
    from ecfleet.missions.run.simulate import require_truth
    from ecfleet.missions.run.sweep import SweepJob, job_params, parse_seeds

    seeds = parse_seeds(args.seeds)
    sources = [("config", c) for c in args.config] + [("preset", p) for p in args.preset]
    jobs: list[Any] = []
    for (kind, name), planner, start, estimator, vehicles in itertools.product(
        sources or [("preset", "paper")],
        args.planner or [None],
        args.phase2_start or [None],
        args.estimator or [None],
        args.vehicles or [None],
    ):
        overrides = scenario_overrides(planner, vehicles, start, estimator)
        spec = (
            load_scenario(name, None, overrides)
            if kind == "config"
            else load_scenario(None, name, overrides)
        )
        require_truth(spec)  # refused here, in one line, not by every worker
        params = job_params(spec, name if kind == "config" else f"preset:{name}")
        jobs.extend(SweepJob(spec, seed, params) for seed in seeds)
    return jobs


def _client(args: argparse.Namespace) -> Any:
    import logging

    from distributed import Client, LocalCluster

    from ecfleet.errors import ConfigError

    logging.getLogger("distributed").setLevel(logging.ERROR)
    if args.scheduler:
        try:
            return Client(args.scheduler, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise ConfigError(
                "<command line>",
                "--scheduler",
                f"{args.scheduler} did not answer ({exc}); start one with `dask scheduler` "
                "and give the address it prints",
            ) from None
    if args.workers < 1:
        raise ConfigError("<command line>", "--workers", f"is {args.workers}; give at least 1")
    cluster = LocalCluster(
        n_workers=args.workers,
        threads_per_worker=1,
        processes=True,
        dashboard_address=None,
        silence_logs=logging.ERROR,
    )
    return Client(cluster)


class ProgressBar:
    """``[#####.....] 37/100 runs, 12 s, ETA 20 s`` on a terminal; a line per 10 % otherwise."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.tty = sys.stderr.isatty()
        self.start = time.monotonic()
        self.shown = -1

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled or total == 0:
            return
        elapsed = time.monotonic() - self.start
        eta = f", ETA {elapsed / done * (total - done):.0f} s" if done else ""
        if self.tty:
            filled = 30 * done // total
            bar = "#" * filled + "." * (30 - filled)
            end = "\n" if done == total else ""
            line = f"\r[{bar}] {done}/{total} runs, {elapsed:.0f} s{eta}"
            print(line, end=end, file=sys.stderr, flush=True)
        elif 10 * done // total > self.shown:
            self.shown = 10 * done // total
            print(f"sweep: {done}/{total} runs, {elapsed:.0f} s{eta}", file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    """Handler of ``ecfleet sweep``."""
    from ecfleet.missions.run.sweep import run_sweep, summarize_groups

    jobs = _jobs(args)  # every file read and checked before a cluster starts
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows_path = out / "runs.jsonl"
    with _client(args) as client, rows_path.open("w", encoding="utf-8") as rows_file:

        def append(row: dict[str, Any]) -> None:
            rows_file.write(json.dumps(row) + "\n")
            rows_file.flush()

        rows = run_sweep(
            jobs,
            client,
            with_reference=not args.no_reference,
            on_row=append,
            progress=ProgressBar(not args.quiet),
        )
    summary = summarize_groups(rows)
    result = {"runs": rows, "summary": summary}
    (out / "sweep.json").write_text(json.dumps(result) + "\n", encoding="utf-8")
    if args.json:
        json.dump(result, sys.stdout)
        sys.stdout.write("\n")
    else:
        _print_summary(summary, out)
    return 0


def _print_summary(summary: dict[str, Any], out: Path) -> None:
    def num(value: Any, fmt: str) -> str:
        return "-" if value is None else format(value, fmt)

    print(
        "| source | planner | start | estimator | N | runs | phase II | median H/H* | mean | max "
        "| within 1 % | median it. to II |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for g in summary["groups"]:
        within = None if g["within_1pct"] is None else 100 * g["within_1pct"]
        print(
            f"| {g['source']} | {g['planner']} | {g['phase2_start']} | {g['estimator']} "
            f"| {g['vehicles']} | {g['runs']} | {g['reached_phase2']}/{g['runs']} "
            f"| {num(g['median_ratio'], '.4f')} | {num(g['mean_ratio'], '.4f')} "
            f"| {num(g['max_ratio'], '.4f')} | {num(within, '.0f')} % "
            f"| {num(g['median_iterations_to_phase2'], 'g')} |"
        )
    print(f"rows: {out / 'runs.jsonl'}; all: {out / 'sweep.json'}")
