"""Starting the child processes a mission runs beside its own (the setpoint stream, the EC worker).

A terminal sends Ctrl-C and SIGTERM to the whole process group; the mission's own process answers
both with a safe stop, during which its children must go on. Both children therefore start with
the two signals blocked and ignore them once they run.

The interpreter's exit sends SIGTERM to daemonic children and then joins them without a bound,
so a child of ours still running then (a path that failed to end it) would hold the command
forever: the children started here that still run at exit are killed first.
"""

from __future__ import annotations

import atexit
import multiprocessing.process
import multiprocessing.resource_tracker
import os
import signal
import weakref

__all__ = ["SHUTDOWN_SIGNALS", "end_child", "ignore_shutdown_signals", "start_child"]


SHUTDOWN_SIGNALS = frozenset({signal.SIGINT, signal.SIGTERM})

# Each child started here, with the process id of its parent (a forked copy of this process
# inherits the table, not the children).
_started: weakref.WeakKeyDictionary[multiprocessing.process.BaseProcess, int] = (
    weakref.WeakKeyDictionary()
)


def ignore_shutdown_signals() -> None:
    """Leave Ctrl-C and SIGTERM to the mission's process (a terminal sends them to the whole group).

    The mission's process answers both with a safe stop, during which the stream must go on
    until it stops each vehicle's; it then ends this child, whose pipe also closes if it dies.
    The child was started with both blocked (:func:`start_child`), so one sent while it
    imported its modules is pending: ignored now, it is dropped when they are unblocked.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, SHUTDOWN_SIGNALS)


def start_child(process: multiprocessing.process.BaseProcess) -> None:
    """Start a spawned child with Ctrl-C and SIGTERM blocked until its first instruction.

    A spawned child imports its modules before its target runs; the signal mask survives
    fork and exec, so a Ctrl-C in that second cannot raise KeyboardInterrupt there (the target
    calls :func:`ignore_shutdown_signals` first). As CPython's own resource tracker does; that
    tracker is started first, since starting it unblocks both signals in this thread.
    """
    multiprocessing.resource_tracker.ensure_running()
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, SHUTDOWN_SIGNALS)
    try:
        process.start()
        _started[process] = os.getpid()
    finally:  # a signal that came meanwhile is delivered to this process now
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def end_child(process: multiprocessing.process.BaseProcess, timeout: float) -> None:
    """Wait up to ``timeout`` real seconds for a child told to stop, then kill it.

    The child was asked to end (its pipe closed, or a stop request); one that does not within
    ``timeout`` is hung, and a mission must end whatever its children do.
    """
    process.join(timeout)
    if process.is_alive():
        process.kill()
        process.join()


def _end_children_left_at_exit() -> None:
    """Kill the children :func:`start_child` started that still run when the interpreter exits.

    They ignore the SIGTERM that multiprocessing's own exit handler sends its daemonic
    children before it joins them with no bound.
    """
    for process, parent in list(_started.items()):
        if parent == os.getpid() and process.is_alive():
            end_child(process, timeout=0.0)


# Registered after multiprocessing's exit handler (imported above), so it runs before it.
atexit.register(_end_children_left_at_exit)
