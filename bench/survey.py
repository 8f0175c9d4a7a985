"""Lawnmower survey geometry: boustrophedon tracks over a convex domain, split among a fleet.

The tracks run along the longer side of the domain's bounding box (north-south on a square),
``spacing`` apart across it, centred so that the margin at either side is at most half a
spacing, each one the chord of its line through the (convex) polygon. They are flown as one
serpentine path (track 1 forward, track 2 backward, ...); the path is cut into one piece per
vehicle with equal track length (the connecting legs between track ends are flown but not
counted), so with as many tracks as vehicles each vehicle gets one track, and with more
vehicles than tracks the tracks are cut.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from numpy.typing import NDArray

from ecfleet.coverage.domain import Domain

__all__ = ["SPACING_PER_LENGTH_SCALE", "boustrophedon", "split_tracks", "track_spacing"]

# Track spacing per kernel length scale sqrt(w / 2): 12.5 m for the paper's 10 m (w = 200 m^2),
# so no point is farther than 0.63 length scales from a track.
SPACING_PER_LENGTH_SCALE = 1.25
# Cut points within this fraction of the total track length of a track end are put on it.
_SNAP = 1e-9


def track_spacing(kernel_width: float, per_length_scale: float = SPACING_PER_LENGTH_SCALE) -> float:
    """Distance between tracks, m: ``per_length_scale`` kernel length scales ``sqrt(kernel_width / 2)``.

    The default, 1.25, is the survey an operator flies (:data:`SPACING_PER_LENGTH_SCALE`).
    """
    return per_length_scale * math.sqrt(kernel_width / 2.0)


def boustrophedon(domain: Domain, spacing: float) -> list[NDArray[np.float64]]:
    """The survey's tracks in flying order, each a (2, 2) array [start, end] inside ``domain``.

    Parameters
    ----------
    domain : Domain
        Convex.
    spacing : float
        Distance between neighbouring tracks, m (> 0).

    Returns
    -------
    list of arrays of shape (2, 2)
        ``k = ceil(width / spacing)`` tracks ([north, east] endpoints), ``width`` the
        bounding box's shorter side, offsets ``spacing`` apart and centred across it;
        consecutive tracks run in opposite directions.
    """
    lo = np.array(domain.bounds[:2])
    hi = np.array(domain.bounds[2:])
    span = hi - lo
    along = 0 if span[0] >= span[1] else 1  # north-south when the box is square
    across = 1 - along
    k = max(1, math.ceil(span[across] / spacing - 1e-9))
    offsets = lo[across] + 0.5 * span[across] + spacing * (np.arange(k) - 0.5 * (k - 1))
    ends = np.zeros((k, 2, 2))
    ends[:, :, across] = offsets[:, None]
    ends[:, 0, along] = lo[along] - 1.0  # lines through the whole box, clipped below
    ends[:, 1, along] = hi[along] + 1.0
    chords = np.asarray(shapely.intersection(shapely.linestrings(ends), domain.polygon))
    tracks = []
    for j, chord in enumerate(chords):
        xy = shapely.get_coordinates(chord)
        if xy.shape[0] < 2:
            continue  # a line that only touches a vertex
        order = np.argsort(xy[:, along])
        seg = xy[order[[0, -1]]]
        tracks.append(seg if j % 2 == 0 else seg[::-1].copy())
    return tracks


def split_tracks(tracks: list[NDArray[np.float64]], n: int) -> list[NDArray[np.float64]]:
    """Cut the serpentine path of ``tracks`` into ``n`` contiguous pieces of equal track length.

    Parameters
    ----------
    tracks : list of arrays of shape (2, 2)
        In flying order (:func:`boustrophedon`).
    n : int
        Pieces (vehicles), >= 1.

    Returns
    -------
    list of n arrays of shape (K_i, 2)
        Each piece's waypoints in flying order: where it starts (a track end or a point on a
        track), the track ends it turns at, and where it stops.
    """
    starts = np.array([t[0] for t in tracks])
    ends = np.array([t[1] for t in tracks])
    lengths = np.linalg.norm(ends - starts, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    total = float(cum[-1])
    cuts = total * np.arange(n + 1) / n
    near = np.abs(cuts[:, None] - cum[None, :]) <= _SNAP * total
    hit = near.any(axis=1)
    cuts[hit] = cum[near.argmax(axis=1)[hit]]

    def point(j: int, s: float) -> NDArray[np.float64]:
        f = (s - cum[j]) / lengths[j] if lengths[j] > 0.0 else 0.0
        return np.asarray(starts[j] + f * (ends[j] - starts[j]), dtype=np.float64)

    last = len(tracks) - 1
    pieces = []
    for u, w in zip(cuts[:-1], cuts[1:], strict=True):
        j0 = min(int(np.searchsorted(cum, u, side="right")) - 1, last)  # u on track j0's span
        j1 = max(int(np.searchsorted(cum, w, side="left")) - 1, j0)  # w on track j1's span
        points = [point(j0, u)]
        for j in range(j0, j1):
            points += [ends[j], starts[j + 1]]
        points.append(point(j1, w))
        pieces.append(np.array(points, dtype=np.float64))
    return pieces
