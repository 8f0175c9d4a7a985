"""Ctrl-C during imports: held, then raised in our code, never swallowed by a library."""

from __future__ import annotations

import signal

import pytest

from ecfleet.missions.cli.interrupts import interrupts_deferred


def _library_import_with_a_bare_except() -> str:
    """What pymavlink does at import (``try: from curses import ascii`` / ``except:``)."""
    try:
        # Ctrl-C lands inside the guarded import. Raised in this thread, it is delivered before
        # raise_signal returns; os.kill may hand it to another of the process's threads, which
        # a loaded machine can run only after the loop below (the test then saw "imported").
        signal.raise_signal(signal.SIGINT)
        for _ in range(1000):  # the handler runs between bytecodes
            pass
        return "imported"
    except:  # noqa: E722 (the library's pattern under test)
        return "swallowed"


def test_a_ctrl_c_that_a_bare_except_would_swallow_is_raised_after_the_block() -> None:
    # As in a terminal: Python's own Ctrl-C handler, the signal not blocked in this thread.
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    assert signal.SIGINT not in signal.pthread_sigmask(signal.SIG_BLOCK, [])
    before = signal.getsignal(signal.SIGINT)
    assert _library_import_with_a_bare_except() == "swallowed"  # the problem, without the guard
    with pytest.raises(KeyboardInterrupt), interrupts_deferred():
        assert _library_import_with_a_bare_except() == "imported"
    assert signal.getsignal(signal.SIGINT) is before


def test_without_a_ctrl_c_the_block_leaves_no_trace() -> None:
    before = signal.getsignal(signal.SIGINT)
    with interrupts_deferred():
        value = sum(range(10))
    assert value == 45 and signal.getsignal(signal.SIGINT) is before
