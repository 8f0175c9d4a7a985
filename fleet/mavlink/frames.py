"""Geodesy for the fleet: the shared mission frame and each vehicle's own local NED frame (pymap3d, WGS84)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pymap3d
from numpy.typing import ArrayLike, NDArray

from ecfleet.errors import ParameterError

__all__ = ["Geodetic", "LocalTransform", "MissionFrame"]


@dataclass(frozen=True, slots=True)
class Geodetic:
    """A WGS84 position.

    Attributes
    ----------
    latitude, longitude : float
        Degrees.
    altitude : float
        Metres above mean sea level (ellipsoid height as pymap3d uses it).
    """

    latitude: float
    longitude: float
    altitude: float

    def __post_init__(self) -> None:
        if not -90.0 <= self.latitude <= 90.0:
            raise ParameterError("latitude", "Geodetic", "a float in [-90, 90]", self.latitude)
        if not -180.0 <= self.longitude <= 180.0:
            raise ParameterError("longitude", "Geodetic", "a float in [-180, 180]", self.longitude)
        if not math.isfinite(self.altitude):
            raise ParameterError("altitude", "Geodetic", "a finite float", self.altitude)


def _ned_axes(origin: Geodetic) -> NDArray[np.float64]:
    """Columns are the ECEF directions of north, east and down at ``origin``, shape (3, 3)."""
    # pymap3d's vector rotation ECEF -> NED applied to the ECEF unit vectors gives the rows of R^T.
    rows = [
        np.asarray(pymap3d.ecef2nedv(*unit, origin.latitude, origin.longitude))
        for unit in np.eye(3)
    ]
    return np.array(rows)


def _llh(g: Geodetic) -> tuple[float, float, float]:
    return g.latitude, g.longitude, g.altitude


class LocalTransform:
    """Exact rigid map between one vehicle's local NED frame and the mission frame.

    Both frames are tangent planes (NED) at different WGS84 points, so the map
    between them is a rotation plus an offset through ECEF. pymap3d supplies the
    ECEF axes of both tangent planes; this class only composes them, so that
    per-message conversions are one small matrix product instead of a geodetic
    round trip.

    Parameters
    ----------
    mission_origin : Geodetic
        Origin of the mission frame.
    vehicle_origin : Geodetic
        Origin of the vehicle's LOCAL_POSITION_NED frame (its EKF / GPS_GLOBAL_ORIGIN).
    """

    def __init__(self, mission_origin: Geodetic, vehicle_origin: Geodetic) -> None:
        self.mission_origin = mission_origin
        self.vehicle_origin = vehicle_origin
        r_m = _ned_axes(mission_origin)
        r_v = _ned_axes(vehicle_origin)
        o_m = np.asarray(pymap3d.geodetic2ecef(*_llh(mission_origin)))
        o_v = np.asarray(pymap3d.geodetic2ecef(*_llh(vehicle_origin)))
        # mission = R_m^T (R_v local + o_v - o_m)
        self.rotation: NDArray[np.float64] = r_m.T @ r_v
        self.offset: NDArray[np.float64] = r_m.T @ (o_v - o_m)
        # The same map in plain floats, for one point at a time (per message).
        self._rows: tuple[tuple[float, ...], ...] = tuple(map(tuple, self.rotation.tolist()))
        self._offset: tuple[float, ...] = tuple(self.offset.tolist())

    def point_to_mission(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        """:meth:`to_mission` of one local point (metres) in plain floats, without numpy calls."""
        n, e, d = self.vector_to_mission(x, y, z)
        o = self._offset
        return n + o[0], e + o[1], d + o[2]

    def vector_to_mission(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        """:meth:`velocity_to_mission` of one local vector (e.g. m/s) in plain floats."""
        (a, b, c), (d, e, f), (g, h, i) = self._rows
        return a * x + b * y + c * z, d * x + e * y + f * z, g * x + h * y + i * z

    def to_mission(self, local: ArrayLike) -> NDArray[np.float64]:
        """Map local NED points to the mission frame.

        Parameters
        ----------
        local : array_like, shape (3,) or (n, 3)
            [x (north), y (east), z (down)] in the vehicle's local frame, metres.

        Returns
        -------
        ndarray, same shape
            [north, east, down] in the mission frame, metres.
        """
        p = np.asarray(local, dtype=np.float64)
        return p @ self.rotation.T + self.offset

    def to_local(self, mission: ArrayLike) -> NDArray[np.float64]:
        """Inverse of :meth:`to_mission`; shapes (3,) or (n, 3), metres."""
        p = np.asarray(mission, dtype=np.float64)
        return (p - self.offset) @ self.rotation

    def velocity_to_mission(self, v_local: ArrayLike) -> NDArray[np.float64]:
        """Rotate local NED velocities (shape (3,) or (n, 3), m/s) into the mission frame."""
        return np.asarray(v_local, dtype=np.float64) @ self.rotation.T


# WGS84
_A = 6378137.0
_F = 1.0 / 298.257223563
_B = _A * (1.0 - _F)
_E2 = _F * (2.0 - _F)
_EP2 = (_A**2 - _B**2) / _B**2


# The elementary functions Heikkinen's formulas need, for scalars (math) and for arrays (numpy).
_Ops = tuple[Callable[..., Any], Callable[..., Any], Callable[..., Any]]
_MATH_OPS: _Ops = (math.sqrt, math.cbrt, math.atan2)
_NUMPY_OPS: _Ops = (np.sqrt, np.cbrt, np.arctan2)


def _heikkinen(x: Any, y: Any, z: Any, ops: _Ops) -> tuple[Any, Any, Any]:
    """WGS84 ECEF (m) to latitude, longitude (radians) and ellipsoid height (m).

    Heikkinen's closed form (Zhu 1993): exact up to rounding away from the Earth's centre.
    ``x, y, z`` are floats with ``ops = _MATH_OPS`` or arrays of shape (n,) with ``_NUMPY_OPS``
    (one set of formulas for both).
    """
    sqrt, cbrt, atan2 = ops
    # Squares as products and hypot written out: numpy's array power and hypot round
    # differently from the scalar ones, products and sqrt round alike everywhere.
    x2, y2, z2 = x * x, y * y, z * z
    r2 = x2 + y2
    r = sqrt(r2)
    e2_big = _A**2 - _B**2
    f = 54.0 * _B**2 * z2
    g = r2 + (1.0 - _E2) * z2 - _E2 * e2_big
    c = _E2**2 * f * r2 / (g * g * g)
    s = cbrt(1.0 + c + sqrt(c * c + 2.0 * c))
    k = s + 1.0 / s + 1.0
    p = f / (3.0 * k * k * g * g)
    q = sqrt(1.0 + 2.0 * _E2**2 * p)
    r0 = -(p * _E2 * r) / (1.0 + q) + sqrt(
        0.5 * _A**2 * (1.0 + 1.0 / q) - p * (1.0 - _E2) * z2 / (q * (1.0 + q)) - 0.5 * p * r2
    )
    w = r - _E2 * r0
    u = sqrt(w * w + z2)
    v = sqrt(w * w + (1.0 - _E2) * z2)
    z0 = _B**2 * z / (_A * v)
    height = u * (1.0 - _B**2 / (_A * v))
    return atan2(z + _EP2 * z0, r), atan2(y, x), height


def _ecef_to_geodetic(
    x: NDArray[np.float64], y: NDArray[np.float64], z: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """WGS84 ECEF (m) to latitude, longitude (degrees) and ellipsoid height (m), shapes (n,)."""
    lat, lon, height = _heikkinen(x, y, z, _NUMPY_OPS)
    return np.degrees(lat), np.degrees(lon), height


def _ecef_to_geodetic_scalar(x: float, y: float, z: float) -> tuple[float, float, float]:
    """:func:`_ecef_to_geodetic` of one point, in plain floats (no array set-up per call)."""
    lat, lon, height = _heikkinen(x, y, z, _MATH_OPS)
    return math.degrees(lat), math.degrees(lon), height


class MissionFrame:
    """The shared mission frame: NED metres from one geodetic origin.

    Parameters
    ----------
    origin : Geodetic
        The mission origin; ``down`` is metres below its altitude.
    """

    def __init__(self, origin: Geodetic) -> None:
        if not isinstance(origin, Geodetic):
            raise ParameterError("origin", "MissionFrame", "a Geodetic", origin)
        self.origin = origin
        self._transforms: dict[Geodetic, LocalTransform] = {}
        self._ecef_origin: NDArray[np.float64] | None = None
        self._ned_to_ecef: NDArray[np.float64] | None = None
        self._scalar_ecef: tuple[tuple[float, ...], ...] | None = None  # origin, then matrix rows

    def _ecef(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """ECEF of the origin (3,) and the columns of north, east, down in ECEF (3, 3); cached."""
        if self._ecef_origin is None or self._ned_to_ecef is None:
            self._ecef_origin = np.array(
                pymap3d.geodetic2ecef(*_llh(self.origin)), dtype=np.float64
            )
            self._ned_to_ecef = _ned_axes(self.origin)
        return self._ecef_origin, self._ned_to_ecef

    def to_geodetic(self, north: float, east: float, down: float) -> Geodetic:
        """Geodetic position of a mission-frame point (metres), in plain floats.

        The same conversion as :meth:`to_geodetic_many` (NED -> ECEF, then the closed form),
        without the array set-up that dominates the cost of one point.
        """
        if self._scalar_ecef is None:
            origin, axes = self._ecef()
            self._scalar_ecef = (tuple(map(float, origin)), *(tuple(map(float, r)) for r in axes))
        (ox, oy, oz), (a, b, c), (d, e, f), (g, h, i) = self._scalar_ecef
        lat, lon, alt = _ecef_to_geodetic_scalar(
            ox + (a * north + b * east + c * down),  # the matrix product's order of sums
            oy + (d * north + e * east + f * down),
            oz + (g * north + h * east + i * down),
        )
        return Geodetic(lat, lon, alt)

    def to_geodetic_many(
        self, ned: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Vectorised :meth:`to_geodetic`.

        Parameters
        ----------
        ned : array_like, shape (n, 3)
            Mission-frame [north, east, down], metres.

        Returns
        -------
        latitude, longitude, altitude : ndarray, shape (n,)
            Degrees, degrees, metres AMSL.
        """
        p = np.asarray(ned, dtype=np.float64).reshape(-1, 3)
        origin, axes = self._ecef()
        # NED -> ECEF is a rotation and a shift; ECEF -> geodetic in closed form (the telemetry
        # stream converts every vehicle at every tick: pymap3d's general path costs ~1 ms a call).
        x, y, z = (origin + p @ axes.T).T
        return _ecef_to_geodetic(x, y, z)

    def from_geodetic(self, g: Geodetic) -> tuple[float, float, float]:
        """Mission-frame ``(north, east, down)`` of a geodetic position, metres."""
        n, e, d = pymap3d.geodetic2ned(g.latitude, g.longitude, g.altitude, *_llh(self.origin))
        return float(n), float(e), float(d)

    def transform(self, vehicle_origin: Geodetic) -> LocalTransform:
        """The (cached) rigid map between ``vehicle_origin``'s local NED frame and this frame."""
        t = self._transforms.get(vehicle_origin)
        if t is None:
            t = self._transforms[vehicle_origin] = LocalTransform(self.origin, vehicle_origin)
        return t

    def local_to_mission(
        self, vehicle_origin: Geodetic, x: float, y: float, z: float
    ) -> tuple[float, float, float]:
        """Mission-frame ``(north, east, down)`` of a point given in a vehicle's local NED frame."""
        n, e, d = self.transform(vehicle_origin).to_mission((x, y, z))
        return float(n), float(e), float(d)

    def mission_to_local(
        self, vehicle_origin: Geodetic, north: float, east: float, down: float
    ) -> tuple[float, float, float]:
        """A vehicle's local NED ``(x, y, z)`` of a mission-frame point (metres)."""
        x, y, z = self.transform(vehicle_origin).to_local((north, east, down))
        return float(x), float(y), float(z)
