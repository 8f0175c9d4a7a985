"""Separation between vehicles: closest horizontal approach of vehicles flying in one altitude band.

Two vehicles count as flying at one altitude when their heights differ by less than the band
(vehicles layered further apart cannot collide). :class:`SeparationMonitor` takes positions as
they arrive (a telemetry stream, or a simulation step) and keeps the closest approach over the
whole mission and every pair that came closer than the separation radius.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

__all__ = ["SAME_BAND", "Approach", "SeparationMonitor", "close_pairs"]

# Vertical distance within which two vehicles fly at one altitude, m.
SAME_BAND = 1.0


def close_pairs(
    points: NDArray[np.float64],
    radius: float,
    heights: NDArray[np.float64] | None = None,
    band: float = SAME_BAND,
) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """Pairs of points closer than ``radius`` horizontally, within ``band`` vertically.

    Parameters
    ----------
    points : array of shape (N, 2)
        Horizontal positions, m.
    radius : float
        Horizontal distance, m.
    heights : array of shape (N,), optional
        Altitudes, m (default: all at one altitude).

    Returns
    -------
    pairs : int array of shape (P, 2)
        ``i < j`` rows.
    distances : array of shape (P,)
        Their horizontal distances, m.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if p.shape[0] < 2 or radius <= 0.0:
        return np.zeros((0, 2), dtype=np.intp), np.zeros(0)
    pairs = np.asarray(cKDTree(p).query_pairs(radius, output_type="ndarray"), dtype=np.intp)
    pairs = pairs.reshape(-1, 2)
    if heights is not None and pairs.size:
        h = np.asarray(heights, dtype=np.float64)
        pairs = pairs[np.abs(h[pairs[:, 0]] - h[pairs[:, 1]]) < band]
    d = np.linalg.norm(p[pairs[:, 0]] - p[pairs[:, 1]], axis=1) if pairs.size else np.zeros(0)
    return pairs, d


@dataclass(frozen=True)
class Approach:
    """Two vehicles closer than the separation radius.

    Attributes
    ----------
    time : float
        When, s.
    vehicles : tuple of int
        Their ids.
    distance : float
        Horizontal distance, m.
    """

    time: float
    vehicles: tuple[int, int]
    distance: float


@dataclass
class SeparationMonitor:
    """Closest horizontal approach of vehicles in one altitude band, from positions as they arrive.

    Parameters
    ----------
    radius : float
        The separation radius, m: a closer approach is an :class:`Approach`.
    max_age : float
        Two positions count as simultaneous when they are at most this far apart in time, s.
    band : float
        See :data:`SAME_BAND`.

    Attributes
    ----------
    closest : float
        Closest approach so far, m (inf until two vehicles were seen together).
    closest_at : Approach or None
        Where and when it happened.
    """

    radius: float
    max_age: float = 0.25
    band: float = SAME_BAND
    closest: float = math.inf
    closest_at: Approach | None = None
    _latest: dict[int, tuple[float, float, float, float]] = field(default_factory=dict)
    _inside: set[tuple[int, int]] = field(default_factory=set)

    def update(
        self, vehicle: int, time: float, north: float, east: float, altitude: float
    ) -> list[Approach]:
        """Take one position; return the pairs it brings newly inside the radius.

        A pair is reported once when it comes inside the radius and again only after it has
        been outside it.
        """
        self._latest[vehicle] = (time, north, east, altitude)
        out = []
        for other, (t, n, e, alt) in self._latest.items():
            if other == vehicle or abs(t - time) > self.max_age or abs(alt - altitude) >= self.band:
                continue
            d = math.hypot(n - north, e - east)
            key = (min(vehicle, other), max(vehicle, other))
            if d < self.closest:
                self.closest, self.closest_at = d, Approach(time, key, d)
            if d < self.radius:
                if key not in self._inside:
                    self._inside.add(key)
                    out.append(Approach(time, key, d))
            else:
                self._inside.discard(key)
        return out

    def update_all(
        self,
        time: float,
        vehicles: list[int],
        points: NDArray[np.float64],
        altitudes: NDArray[np.float64],
    ) -> list[Approach]:
        """Take the positions (N, 2) of many vehicles at one time (a simulation step)."""
        reach = max(self.radius, self.closest if math.isfinite(self.closest) else math.inf)
        pairs, d = close_pairs(points, min(reach, 1e12), altitudes, self.band)
        out = []
        near = set()
        for (i, j), dist in zip(pairs.tolist(), d.tolist(), strict=True):
            key = (min(vehicles[i], vehicles[j]), max(vehicles[i], vehicles[j]))
            if dist < self.closest:
                self.closest, self.closest_at = dist, Approach(time, key, dist)
            if dist < self.radius:
                near.add(key)
                if key not in self._inside:
                    out.append(Approach(time, key, dist))
        self._inside = near
        return out
