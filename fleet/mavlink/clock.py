"""Clocks: real monotonic time, and a scaled clock whose seconds run faster than real time."""

from __future__ import annotations

import asyncio
import time
from typing import Protocol

from ecfleet.checks import check_positive


class Clock(Protocol):
    """A monotonic clock in (sim) seconds that can also sleep in its own seconds."""

    def now(self) -> float:
        """Current time in seconds; only differences are meaningful."""
        ...

    async def sleep(self, seconds: float) -> None:
        """Sleep ``seconds`` of this clock's time."""
        ...

    @property
    def speedup(self) -> float:
        """How many clock seconds pass per real second."""
        ...


def loop_time() -> float:
    """The running event loop's time (virtual under a virtual-time loop), else ``time.monotonic()``.

    asyncio's own loops read ``time.monotonic()``, so outside a virtual-time loop
    both sources are one clock.
    """
    try:
        return asyncio.get_running_loop().time()
    except RuntimeError:
        return time.monotonic()


class ScaledClock:
    """Monotonic clock running ``speedup`` times faster than the event loop's time.

    ``speedup=1`` is real time. All simulator and controller timing (rates,
    timeouts, ``time_boot_ms``) reads one of these, so a whole mission can run
    several times faster than the wall clock. The clock reads the running loop's
    :meth:`~asyncio.AbstractEventLoop.time` (:func:`loop_time`), so under a
    :class:`~ecfleet.fleet.mavlink.virtual_time.VirtualTimeLoop` it is virtual and
    its sleeps take no real time. It starts at 0 on its first reading, which may
    come before the loop runs (then from ``time.monotonic()``, the normal loop's
    time); a clock used under a virtual-time loop must first be read there.

    Parameters
    ----------
    speedup : float
        Clock seconds per real second, > 0.
    """

    def __init__(self, speedup: float = 1.0) -> None:
        self._speedup = check_positive(speedup, "speedup", "ScaledClock")
        self._t0: float | None = None

    @property
    def speedup(self) -> float:
        return self._speedup

    def now(self) -> float:
        t = loop_time()
        if self._t0 is None:
            self._t0 = t
        return (t - self._t0) * self._speedup

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(max(0.0, seconds) / self._speedup)

    async def sleep_until(self, deadline: float) -> None:
        """Sleep until ``now() >= deadline``."""
        await self.sleep(deadline - self.now())

    def real_seconds(self, seconds: float) -> float:
        """Convert a duration of this clock into real seconds (event-loop seconds)."""
        return seconds / self._speedup

    def loop_time_at(self, clock_time: float) -> float:
        """The event-loop time at which this clock reads ``clock_time`` (it starts if not yet)."""
        self.now()
        assert self._t0 is not None
        return self._t0 + clock_time / self._speedup
