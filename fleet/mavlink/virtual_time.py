"""A virtual-time event loop: whenever nothing is ready, time jumps straight to the next timer."""

from __future__ import annotations

import asyncio
import selectors
from collections.abc import Coroutine, Mapping
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from _typeshed import FileDescriptorLike

__all__ = ["VirtualTimeLoop", "VirtualTimeSelector", "run"]

T = TypeVar("T")

# Virtual seconds one pass of the event loop costs (see VirtualTimeSelector).
ITERATION_COST = 1e-6


class VirtualTimeSelector(selectors.BaseSelector):
    """A selector that polls real file descriptors without blocking and advances virtual time instead.

    ``select(timeout)`` returns the descriptors ready right now; if there are none
    it adds ``timeout`` to :attr:`now` (the loop's next timer is then due) and
    returns nothing. Only with no timer at all (``timeout=None``) does it block for
    real, so a thread that wakes the loop (an executor job) still can.

    Every call also advances :attr:`now` by :data:`ITERATION_COST`, as each pass of
    a real loop takes time: a wait that re-arms a timer for the few ulps still left
    before its deadline (which round to "now") then ends instead of spinning forever.
    """

    def __init__(self) -> None:
        self._inner = selectors.DefaultSelector()
        self.now = 0.0

    def register(
        self, fileobj: FileDescriptorLike, events: int, data: Any = None
    ) -> selectors.SelectorKey:
        return self._inner.register(fileobj, events, data)

    def unregister(self, fileobj: FileDescriptorLike) -> selectors.SelectorKey:
        return self._inner.unregister(fileobj)

    def modify(
        self, fileobj: FileDescriptorLike, events: int, data: Any = None
    ) -> selectors.SelectorKey:
        return self._inner.modify(fileobj, events, data)

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        self.now += ITERATION_COST
        ready = self._inner.select(0)
        if ready or timeout == 0:
            return ready
        if timeout is None:
            return self._inner.select(None)
        self.now += max(0.0, timeout - ITERATION_COST)
        return []

    def get_map(self) -> Mapping[FileDescriptorLike, selectors.SelectorKey]:
        return self._inner.get_map()

    def close(self) -> None:
        self._inner.close()


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """An event loop whose :meth:`time` is virtual: seconds start at 0 and pass only while idle.

    Everything that reads the loop's time (``asyncio.sleep``, ``asyncio.timeout``,
    ``call_later``, :class:`~ecfleet.fleet.mavlink.clock.ScaledClock`) then runs as
    fast as the CPU allows and in the same order on every run, so a whole fleet
    flight is deterministic. Sockets still work, but their datagrams arrive at
    whatever virtual time the loop has reached: use an in-memory network.
    """

    def __init__(self) -> None:
        self._virtual = VirtualTimeSelector()
        super().__init__(self._virtual)

    def time(self) -> float:
        return self._virtual.now


def run(main: Coroutine[Any, Any, T], *, debug: bool | None = None) -> T:
    """Run ``main`` to completion on a fresh :class:`VirtualTimeLoop` (like :func:`asyncio.run`)."""
    with asyncio.Runner(debug=debug, loop_factory=VirtualTimeLoop) as runner:
        return runner.run(main)
