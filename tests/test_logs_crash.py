"""A SIGKILLed writer loses at most its last flush interval: `recover` salvages every older reading."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from ecfleet.logs.integrity import doctor
from ecfleet.logs.recover import recover

CHILD = textwrap.dedent(
    """
    import sys, time
    from ecfleet.records import Reading
    from ecfleet.logs.writer import MissionLog

    path, interval = sys.argv[1], float(sys.argv[2])
    log = MissionLog(path, {"mission": {"name": "crash"}}, 1_700_000_000_000_000_000, flush_interval=interval)
    log.__enter__()
    i = 0
    while True:
        log.reading(Reading(1, float(i), i, i * 0.001, 0.0, 0.0, -10.0))
        if i % 50 == 0:
            print(i, time.monotonic(), flush=True)
        i += 1
        time.sleep(0.0005)
    """
)


@pytest.mark.slow  # a writer process, SIGKILLed
def test_sigkill_loses_at_most_the_last_second(tmp_path: Path) -> None:
    path = tmp_path / "crash.mcap"
    # The child flushes every 0.5 s, so the 1 s bound holds with room for scheduler delays.
    child = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(path), "0.5"], stdout=subprocess.PIPE, text=True
    )
    progress: list[tuple[int, float]] = []
    assert child.stdout is not None
    try:
        while not progress or progress[-1][1] - progress[0][1] < 3.0:
            line = child.stdout.readline()
            assert line, "child exited early"
            i, t = line.split()
            progress.append((int(i), float(t)))
        killed_at = time.monotonic()
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.kill()
        child.wait()
    part = tmp_path / "crash.mcap.part"
    assert part.exists() and not path.exists()
    older = [i for i, t in progress if t < killed_at - 1.0]
    assert older, "no progress older than 1 s before the kill"

    assert not doctor(part).ok
    result = recover(part)
    assert result.out == path and result.lossy
    with path.open("rb") as f:
        reader = make_reader(f)
        values = {
            int(json.loads(m.data)["value"]) for _, _, m in reader.iter_messages(topics="/readings")
        }
        config = {m.name: m.metadata for m in reader.iter_metadata()}["config"]
    assert set(range(max(older) + 1)) <= values
    assert json.loads(config["json"]) == {"mission": {"name": "crash"}}
    assert result.messages == len(values)
    assert doctor(path).ok
