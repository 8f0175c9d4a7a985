"""Mission-frame telemetry snapshots built from per-vehicle state, batched per streaming tick."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ecfleet.fleet.gcs.state import VehicleState
from ecfleet.fleet.mavlink.frames import LocalTransform, MissionFrame
from ecfleet.records import Telemetry

__all__ = ["TelemetryBuilder"]

# Vehicles built one by one in plain floats up to this many; beyond, in one array product.
SCALAR_BATCH = 16


class TelemetryBuilder:
    """Caches one :class:`Telemetry` per vehicle and rebuilds it when a newer position arrived.

    Snapshots for all vehicles updated since the previous tick are built together by
    :meth:`flush`: one vectorised call for a large fleet, plain floats for up to
    :data:`SCALAR_BATCH` vehicles (where numpy's per-call cost dominates);
    :meth:`snapshot` builds a single one on demand.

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

    def marked(self, vehicle: int) -> bool:
        """True if ``vehicle`` has a position newer than its last flush."""
        return vehicle in self._dirty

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

    def _rows(
        self, known: list[tuple[VehicleState, LocalTransform]]
    ) -> tuple[list[list[float]], list[int]]:
        """Mission-frame position, velocity and geodetic fix of each vehicle's newest sample."""
        if len(known) <= SCALAR_BATCH:  # below this the array set-up costs more than it saves
            rows, stamps = [], []
            for s, tf in known:
                t, x, y, z, vx, vy, vz = s.history.samples[-1].tolist()
                position = tf.point_to_mission(x, y, z)
                fix = self.frame.to_geodetic(*position)
                velocity = tf.vector_to_mission(vx, vy, vz)
                rows.append([*position, *velocity, fix.latitude, fix.longitude, fix.altitude])
                stamps.append(int(t))
            return rows, stamps
        latest = np.array([s.history.samples[-1] for s, _ in known])  # (k, 7)
        # Each vehicle's local-to-mission map, stacked: one product for the whole batch.
        rotation = np.array([tf.rotation for _, tf in known])  # (k, 3, 3)
        offset = np.array([tf.offset for _, tf in known])  # (k, 3)
        pos = np.einsum("kij,kj->ki", rotation, latest[:, 1:4]) + offset
        vel = np.einsum("kij,kj->ki", rotation, latest[:, 4:7])
        lat, lon, alt = self.frame.to_geodetic_many(pos)
        rows = np.column_stack([pos, vel, lat, lon, alt]).tolist()
        return rows, latest[:, 0].astype(np.int64).tolist()

    def _build(self, states: list[VehicleState], now: float) -> list[Telemetry]:
        known = [(s, tf) for s in states if s.history.n > 0 and (tf := s.transform) is not None]
        if not known:
            return []
        ready = [s for s, _ in known]
        rows, stamps = self._rows(known)
        out = []
        for s, ms, (n, e, d, vn, ve, vd, lat_, lon_, alt_) in zip(ready, stamps, rows, strict=True):
            t = Telemetry(
                s.system_id,
                now,
                ms,
                n,
                e,
                d,
                vn,
                ve,
                vd,
                lat_,
                lon_,
                alt_,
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
