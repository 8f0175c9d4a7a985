"""Free UDP ports for tests that bind real loopback sockets, also when pytest-xdist runs the suite
in several worker processes at once.

A port handed out here is checked free, then bound a moment later by the test or the process it
starts. Two things could take it in between, and both are ruled out:

* another worker choosing the same port: each worker draws from its own slice of the range (the
  workers share the run's seed, so their generators draw the same numbers);
* a socket of any of the run's processes bound to port 0, which the kernel gives an ephemeral
  port: the range lies below the ephemeral ports (``/proc/sys/net/ipv4/ip_local_port_range``).

Nor does one test get overlapping ports from two calls (vehicle ports, then local ports, then a
GCS port, all checked free before any is bound): the last handed-out ranges are not drawn again.
"""

from __future__ import annotations

import os
from collections import deque
from pathlib import Path

import numpy as np

from ecfleet.fleet.mavlink.errors import PortInUse
from ecfleet.fleet.mavlink.transport import first_busy_udp_port

HOST = "127.0.0.1"
LOW = 20000
_recent: deque[range] = deque(maxlen=64)  # this process's last handed-out port ranges


def _ephemeral_low() -> int:
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def worker_port_range() -> tuple[int, int]:
    """``[low, high)``: this worker's slice of the ports from 20000 to the ephemeral range."""
    high = max(_ephemeral_low(), LOW + 4096)
    worker = os.environ.get("PYTEST_XDIST_WORKER")  # "gw0", "gw1", ... under pytest-xdist
    if not worker:
        return LOW, high
    count = int(os.environ["PYTEST_XDIST_WORKER_COUNT"])
    width = (high - LOW) // count
    index = int(worker.removeprefix("gw"))
    return LOW + index * width, LOW + (index + 1) * width


def free_udp_base(count: int, rng: np.random.Generator | None = None) -> int:
    """A base port such that ``base .. base + count - 1`` are free loopback UDP ports now.

    ``rng`` draws the candidates (default: a fresh generator); the ports come from this worker's
    :func:`worker_port_range`.
    """
    low, high = worker_port_range()
    draw = rng if rng is not None else np.random.default_rng()
    for _ in range(200):
        base = int(draw.integers(low, high - count))
        ports = range(base, base + count)
        if any(p.start < ports.stop and ports.start < p.stop for p in _recent):
            continue
        if first_busy_udp_port(HOST, ports) is None:
            _recent.append(ports)
            return base
    raise PortInUse(HOST, low)


def free_udp_port() -> int:
    """One free loopback UDP port (see :func:`free_udp_base`)."""
    return free_udp_base(1)
