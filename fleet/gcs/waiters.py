"""Coroutines waiting for a condition on vehicle state, woken at most once per streaming tick."""

from __future__ import annotations

import asyncio
from collections.abc import Callable

from ecfleet.fleet.mavlink.clock import ScaledClock

__all__ = ["Waiters"]

# Clock seconds between two checks of a waiting predicate when nothing wakes it.
RECHECK = 0.25


class Waiters:
    """The pending :meth:`wait_until` calls of a fleet link and when to wake them.

    Messages only note that vehicle state changed (:meth:`changed`); the streaming tick
    wakes the waiters once for all of them (:meth:`wake_if_changed`): 200 vehicles' telemetry
    times 200 waiting vehicles would otherwise be 10^6 wake-ups per second.

    Parameters
    ----------
    clock : ScaledClock
        Timeouts are in its seconds.
    """

    def __init__(self, clock: ScaledClock) -> None:
        self._clock = clock
        # Insertion-ordered (a dict, not a set), so waiters wake in the same order on every run.
        self._futures: dict[asyncio.Future[None], None] = {}
        self._changed = False

    def changed(self) -> None:
        """Note that vehicle state changed: the waiters wake at the next tick."""
        self._changed = True

    def wake(self) -> None:
        """Wake every waiter now, to re-check its predicate."""
        for fut in self._futures:
            if not fut.done():
                fut.set_result(None)

    def wake_if_changed(self) -> None:
        """Wake every waiter if vehicle state changed since they last woke."""
        if self._changed:
            self._changed = False
            self.wake()

    def cancel(self) -> None:
        """Cancel every pending wait (the link is closing)."""
        for fut in self._futures:
            if not fut.done():
                fut.cancel()

    async def wait_until(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Wait until ``predicate()`` holds; False if ``timeout`` clock seconds pass first.

        The predicate is re-checked whenever the waiters wake and at least every
        :data:`RECHECK` clock seconds.
        """
        deadline = self._clock.now() + timeout
        loop = asyncio.get_running_loop()
        while not predicate():
            remaining = deadline - self._clock.now()
            if remaining <= 0:
                return False
            fut: asyncio.Future[None] = loop.create_future()
            self._futures[fut] = None
            try:
                await asyncio.wait({fut}, timeout=self._clock.real_seconds(min(remaining, RECHECK)))
            finally:
                self._futures.pop(fut, None)
        return True
