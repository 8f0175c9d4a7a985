"""The fleet link's streaming tick: due at the setpoint rate, taken by whichever code runs when it is due."""

from __future__ import annotations

import asyncio
import math
import sys
from collections.abc import Callable

from ecfleet.fleet.mavlink.clock import ScaledClock

__all__ = ["HEARTBEAT_INTERVAL", "MAX_SWITCH_INTERVAL", "TickLoop"]

# Clock seconds between two of our GCS heartbeats.
HEARTBEAT_INTERVAL = 1.0
# Whenever the loop blocks in a socket call, another thread of the process (the live view's
# publisher, an executor thread waiting on the EC worker, a caller's own) may take the GIL and
# keep it for the interpreter's switch interval (5 ms by default, longer than a setpoint period
# at speed-up 20): while the fleet runs, the interval is a tenth of a setpoint period in real
# seconds, at most 1 ms.
MAX_SWITCH_INTERVAL = 1e-3

# ``tick(now, gap)``: one streaming tick at clock time ``now``, ``gap`` clock s after the previous.
Tick = Callable[[float, float], None]


class TickLoop:
    """Calls ``tick`` once per setpoint period, never in a burst to catch up after a stall.

    Under load the event loop's queue holds a turn of every endpoint (200 at 200 vehicles)
    ahead of the loop task's wake-up; the endpoints therefore also call :meth:`tick_if_due`
    between datagrams, so the stream stays on time whatever that queue holds.

    Parameters
    ----------
    clock : ScaledClock
        The controller clock.
    rate_hz : float
        Ticks per clock second (the setpoint rate).
    tick : callable
        ``tick(now, gap)``, see :data:`Tick`.
    """

    def __init__(self, clock: ScaledClock, rate_hz: float, tick: Tick) -> None:
        self.clock = clock
        self.period = 1.0 / rate_hz  # clock s
        self._tick = tick
        self._next = math.inf  # :meth:`run` starts the ticks
        self._last = self._next_heartbeat = 0.0
        self._task: asyncio.Task[None] | None = None
        self._switch_interval = sys.getswitchinterval()

    def hurry_threads(self) -> None:
        """Shorten the interpreter's thread switch interval while the fleet runs (see above)."""
        self._switch_interval = sys.getswitchinterval()
        period = self.clock.real_seconds(self.period)
        sys.setswitchinterval(min(self._switch_interval, MAX_SWITCH_INTERVAL, period / 10))

    def restore_threads(self) -> None:
        """Put back the switch interval :meth:`hurry_threads` found."""
        sys.setswitchinterval(self._switch_interval)

    def start(self, tasks: asyncio.TaskGroup) -> None:
        """Run :meth:`run` in ``tasks``."""
        self._task = tasks.create_task(self.run())

    def cancel(self) -> None:
        """Stop the loop task (the endpoints may still take due ticks until their links close)."""
        if self._task is not None:
            self._task.cancel()

    async def run(self) -> None:
        """Tick at the rate from now on."""
        self._next = self._last = self._next_heartbeat = self.clock.now()
        while True:
            self.tick_if_due()
            await self.clock.sleep_until(self._next)

    def tick_if_due(self) -> None:
        """One tick if its time has come."""
        now = self.clock.now()
        if now < self._next:
            return
        gap, self._last = now - self._last, now
        self._tick(now, gap)
        # Never burst to catch up after a stall: the next tick is one period from the later of both.
        self._next = max(self._next + self.period, self.clock.now())

    def heartbeat_due(self, now: float) -> bool:
        """True once per :data:`HEARTBEAT_INTERVAL`: this tick sends our heartbeat."""
        if now < self._next_heartbeat:
            return False
        self._next_heartbeat = now + HEARTBEAT_INTERVAL
        return True
