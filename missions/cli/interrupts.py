"""Ctrl-C held while modules import, and raised afterwards in our own code."""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator
from types import FrameType

__all__ = ["interrupts_deferred"]


@contextlib.contextmanager
def interrupts_deferred() -> Iterator[None]:
    """Record a Ctrl-C while the block runs; raise KeyboardInterrupt once it has finished.

    A KeyboardInterrupt raised inside an import can be swallowed by a library's bare
    ``except:`` (pymavlink's ``from curses import ascii`` is one), and the command then runs
    on as if nothing had been pressed. Inside this block SIGINT only records itself; leaving
    it restores the previous handler and raises KeyboardInterrupt if one came. Outside the
    main thread (where handlers cannot be set) the block runs unchanged.
    """
    came: list[int] = []

    def record(signum: int, frame: FrameType | None) -> None:
        came.append(signum)

    try:
        previous = signal.signal(signal.SIGINT, record)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if came:
        raise KeyboardInterrupt
