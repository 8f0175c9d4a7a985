"""How often a process that sleeps between ticks wakes too late, per scheduling request, side by side.

The setpoint stream's process (``fleet/gcs/stream_process.py``) sleeps between ticks; a tick
that starts more than half a period after its time is a late setpoint. This measures the floor
the machine sets, with nothing but the sleep: three processes tick at ``--period`` together
for ``--seconds``, one per request of ``fleet/gcs/scheduling.py`` (the default scheduling, a
short fair-scheduler slice, real-time priority where granted), while ``--busy`` processes spin
to load the CPUs. Reported per process: what it was granted, the fraction of ticks more than
1.5 periods after the previous one (the late test of the stream), the 99th percentile and the
largest gap, and the ratio of its late fraction to the default's.

    python bench/wakeup.py [--period-ms 2.5] [--seconds 10] [--busy 2] [--json]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import time
from multiprocessing.connection import Connection

import numpy as np

from ecfleet.fleet.gcs import scheduling

REQUESTS = ("default", "short slice", "real-time")


def _tick(request: str, period: float, seconds: float, start: float, out: Connection) -> None:
    """Sleep-and-wake at ``period`` from ``start`` (monotonic) for ``seconds``; send the gaps."""
    if request == "short slice":
        got = scheduling.SHORT_SLICE if scheduling.request_short_slice() else scheduling.DEFAULT
    elif request == "real-time":
        got = scheduling.request_timely(realtime=True)
    else:
        got = scheduling.DEFAULT
    while time.monotonic() < start:
        time.sleep(0.001)
    stamps = []
    next_tick, end = start, start + seconds
    while next_tick < end:
        wait = next_tick - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        now = time.monotonic()
        stamps.append(now)
        next_tick = max(next_tick + period, now)
    out.send((got, np.diff(stamps).tolist()))


def _spin(stop: float) -> None:
    while time.monotonic() < stop:
        pass


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--period-ms", type=float, default=2.5, help="2.5: 20 Hz at speed-up 20")
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--busy", type=int, default=2, help="spinning processes loading the CPUs")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    ctx = mp.get_context("spawn")
    period = args.period_ms / 1000.0
    start = time.monotonic() + 2.0  # every process imported and set up
    spinners = [ctx.Process(target=_spin, args=(start + args.seconds,)) for _ in range(args.busy)]
    pipes, tickers = [], []
    for request in REQUESTS:
        parent, child = ctx.Pipe(duplex=False)
        pipes.append(parent)
        tickers.append(
            ctx.Process(target=_tick, args=(request, period, args.seconds, start, child))
        )
    for p in spinners + tickers:
        p.start()
    results = [pipe.recv() for pipe in pipes]
    for p in spinners + tickers:
        p.join()
    rows = []
    for request, (got, gaps) in zip(REQUESTS, results, strict=True):
        g = np.asarray(gaps)
        rows.append(
            {
                "request": request,
                "granted": scheduling.SCHEDULING_NAMES[got],
                "ticks": len(g),
                "late_fraction": float(np.mean(g > 1.5 * period)),
                "p99_gap_ms": float(np.percentile(g, 99) * 1000),
                "max_gap_ms": float(g.max() * 1000),
            }
        )
    if args.json:
        print(json.dumps({"period_ms": args.period_ms, "busy": args.busy, "rows": rows}))
        return
    base = rows[0]["late_fraction"]
    print(f"ticks every {args.period_ms:g} ms for {args.seconds:g} s, {args.busy} busy processes")
    print(
        f"{'request':>12s} {'granted':>30s} {'late':>8s} {'p99 ms':>7s} {'max ms':>7s} {'/default':>8s}"
    )
    for r in rows:
        ratio = f"{r['late_fraction'] / base:8.2f}" if base > 0 else f"{'-':>8s}"
        print(
            f"{r['request']:>12s} {r['granted']:>30s} {100 * r['late_fraction']:7.2f}% "
            f"{r['p99_gap_ms']:7.2f} {r['max_gap_ms']:7.1f} {ratio}"
        )


if __name__ == "__main__":
    main()
