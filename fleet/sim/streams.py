"""Telemetry stream schedule of one MAVLink link: which message ids are due when (PX4 keeps one per instance)."""

from __future__ import annotations

import heapq

__all__ = ["StreamSchedule"]


class StreamSchedule:
    """The stream intervals of one link and the sim time each stream is next due.

    Parameters
    ----------
    defaults : dict
        ``message id -> interval`` (sim seconds) of every stream, in sending order; the
        intervals at boot, and what a SET_MESSAGE_INTERVAL of 0 restores.
    now : float
        Boot time, s: every stream is due at once.

    Attributes
    ----------
    intervals : dict
        ``message id -> interval`` (s), None for a stream turned off.
    """

    def __init__(self, defaults: dict[int, float], now: float) -> None:
        self._defaults = defaults
        self._order = {msg_id: i for i, msg_id in enumerate(defaults)}
        self.intervals: dict[int, float | None] = dict(defaults)
        # (due time, sending order, message id) of every stream that is on, as a heap.
        self._heap = [(now, i, msg_id) for i, msg_id in enumerate(defaults)]

    def set_interval(self, msg_id: int, micros: float, now: float) -> bool:
        """SET_MESSAGE_INTERVAL: ``micros`` > 0 the interval in us, 0 the default, < 0 off.

        A stream turned on (or changed) is due at ``now``. False for a message id that is
        not streamed.
        """
        if msg_id not in self.intervals:
            return False
        heap = [entry for entry in self._heap if entry[2] != msg_id]
        if micros < 0:
            self.intervals[msg_id] = None
        else:
            self.intervals[msg_id] = self._defaults[msg_id] if micros == 0 else micros / 1e6
            heap.append((now, self._order[msg_id], msg_id))
        heapq.heapify(heap)
        self._heap = heap
        return True

    def interval_us(self, msg_id: int) -> int:
        """MESSAGE_INTERVAL's ``interval_us``: the interval in us, -1 off, 0 not streamed."""
        if msg_id not in self.intervals:
            return 0
        interval = self.intervals[msg_id]
        return -1 if interval is None else round(interval * 1e6)

    def pop_due(self, now: float) -> list[int]:
        """The message ids due at ``now``, each once, earliest first (then in sending order).

        Each moves on by its interval; a stream late by more than its interval restarts
        from ``now`` instead of catching up.
        """
        heap = self._heap
        if not heap or heap[0][0] > now:
            return []
        popped = []
        while heap and heap[0][0] <= now:
            popped.append(heapq.heappop(heap))
        out = []
        intervals = self.intervals
        for at, order, msg_id in popped:
            out.append(msg_id)
            interval = intervals[msg_id]
            assert interval is not None  # only streams that are on are in the heap
            at += interval
            if at <= now - interval:
                at = now + interval
            heapq.heappush(heap, (at, order, msg_id))
        return out
