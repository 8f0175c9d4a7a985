"""Timely wake-ups for a process that sleeps between short, periodic bursts (the setpoint stream).

Two requests, in order of strength:

- **Real-time priority** (``SCHED_FIFO``, :data:`REALTIME_PRIORITY`): the process runs as soon
  as it wakes, ahead of every ordinary process. Linux grants it to root, to a process with
  ``CAP_SYS_NICE``, or within ``ulimit -r`` (``RLIMIT_RTPRIO``, e.g. from
  ``/etc/security/limits.conf``); the kernel's real-time throttling
  (``kernel.sched_rt_runtime_us``) keeps 5 % of each CPU for the others whatever happens.
- **A short fair-scheduler slice** (Linux 6.12 and later, no privilege needed): the fair
  scheduler (EEVDF) reads a task's requested slice (``sched_setattr`` with ``sched_runtime``)
  as its latency need, and a task with a short slice may preempt the running one when it
  wakes; with the default slice it can wait several milliseconds for the current one's slice
  to end.

Elsewhere (older kernels, other systems and architectures) nothing changes.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import struct
import sys

__all__ = [
    "REALTIME_PRIORITY",
    "SCHEDULING_NAMES",
    "SHORT_SLICE_NS",
    "leave_realtime",
    "request_realtime",
    "request_short_slice",
    "request_timely",
]

# SCHED_FIFO priority asked for: low among real-time tasks (1..99; the kernel's own threads use
# 50 and up), above every ordinary process.
REALTIME_PRIORITY = 10
# The fair-scheduler slice asked for: the kernel's minimum, 0.1 ms.
SHORT_SLICE_NS = 100_000
# What a process got, as a code and a name: 0 the default, 1 a short slice, 2 real-time.
DEFAULT, SHORT_SLICE, REALTIME = 0, 1, 2
SCHEDULING_NAMES = {
    DEFAULT: "default scheduling",
    SHORT_SLICE: "a short fair-scheduler slice",
    REALTIME: f"real-time priority {REALTIME_PRIORITY}",
}
_SCHED_SETATTR = {"x86_64": 314, "aarch64": 274}  # system call numbers


def request_realtime(priority: int = REALTIME_PRIORITY) -> bool:
    """Run this process at ``SCHED_FIFO`` ``priority``; True if the kernel granted it."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError):  # not permitted, or not a POSIX scheduler
        return False
    return True


def leave_realtime() -> None:
    """Back to ordinary scheduling (``SCHED_OTHER``) after :func:`request_realtime`."""
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def request_short_slice(nanoseconds: int = SHORT_SLICE_NS) -> bool:
    """Ask for a fair-scheduler slice of ``nanoseconds``; True if the kernel took it."""
    number = _SCHED_SETATTR.get(os.uname().machine) if sys.platform == "linux" else None
    if number is None:
        return False
    # struct sched_attr (56 bytes): size, policy (SCHED_OTHER), flags, nice, priority,
    # runtime (the slice, ns), deadline, period, util_min, util_max.
    nice = os.getpriority(os.PRIO_PROCESS, 0)
    attr = struct.pack("IIQiIQQQII", 56, 0, 0, nice, 0, nanoseconds, 0, 0, 0, 0)
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.syscall(number, 0, ctypes.create_string_buffer(attr), 0)) == 0
    except (OSError, AttributeError):
        return False


def request_timely(realtime: bool) -> int:
    """The strongest of the requests this process is granted (real-time only if ``realtime``).

    Returns
    -------
    int
        ``REALTIME``, ``SHORT_SLICE`` or ``DEFAULT`` (see :data:`SCHEDULING_NAMES`).
    """
    if realtime and request_realtime():
        return REALTIME
    return SHORT_SLICE if request_short_slice() else DEFAULT
