"""Mission-frame telemetry snapshots built from per-vehicle state, batched per streaming tick."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ecfleet.fleet.gcs.records import Telemetry
from ecfleet.fleet.gcs.state import VehicleState
from ecfleet.fleet.mavlink.frames import MissionFrame

__all__ = ["TelemetryBuilder"]


class TelemetryBuilder:
    """Caches one :class:`Telemetry` per vehicle and rebuilds it when a newer position arrived.

    The geodetic conversion (pymap3d) costs ~0.1 ms per call, so snapshots for
    all vehicles updated since the previous tick are built in one vectorised call
    by :meth:`flush`; :meth:`snapshot` builds a single one on demand.

    Parameters
    ----------
    frame : MissionFrame
        The mission frame.
    """

    def __init__(self, frame: MissionFrame) -> None:
        self.frame = frame
        self._cache: dict[int, Telemetry] = {}
        self._dirty: set[int] = set()

    def mark(self, vehicle: int) -> None:
        """Note that ``vehicle`` has a new position."""
        self._dirty.add(vehicle)

    def _fresh(self, state: VehicleState) -> bool:
        cached = self._cache.get(state.system_id)
        latest = state.history.latest
        return (
            cached is not None
            and latest is not None
            and cached.time_boot_ms == int(latest[0])
            and cached.mode == state.mode
            and cached.armed == state.armed
            and cached.landed_state == state.landed_state
            and cached.link_ok == (not state.lost)
        )

    def _build(self, states: list[VehicleState], now: float) -> list[Telemetry]:
        pairs = [(s, s.transform) for s in states if s.history.n > 0]
        known = [(s, tf) for s, tf in pairs if tf is not None]
        if not known:
            return []
        ready = [s for s, _ in known]
        latest = np.array([s.history.samples[-1] for s in ready])
        pos = np.array(
            [tf.to_mission(row[1:4]) for (_, tf), row in zip(known, latest, strict=True)]
        )
        vel = np.array(
            [tf.velocity_to_mission(row[4:7]) for (_, tf), row in zip(known, latest, strict=True)]
        )
        lat, lon, alt = self.frame.to_geodetic_many(pos)
        out = []
        for i, s in enumerate(ready):
            t = Telemetry(
                s.system_id,
                now,
                int(latest[i, 0]),
                float(pos[i, 0]),
                float(pos[i, 1]),
                float(pos[i, 2]),
                float(vel[i, 0]),
                float(vel[i, 1]),
                float(vel[i, 2]),
                float(lat[i]),
                float(lon[i]),
                float(alt[i]),
                s.mode,
                s.armed,
                s.landed_state,
                not s.lost,
            )
            self._cache[s.system_id] = t
            out.append(t)
        return out

    def flush(self, states: Mapping[int, VehicleState], now: float) -> list[Telemetry]:
        """Snapshots of every vehicle marked since the previous flush."""
        if not self._dirty:
            return []
        marked = [states[v] for v in sorted(self._dirty)]
        self._dirty.clear()
        return self._build(marked, now)

    def snapshot(self, state: VehicleState, now: float) -> Telemetry | None:
        """The latest snapshot of one vehicle (rebuilt if its state changed), or None."""
        if self._fresh(state):
            return self._cache[state.system_id]
        built = self._build([state], now)
        return built[0] if built else None
