"""Geodesy for the fleet: the shared mission frame and each vehicle's own local NED frame (pymap3d, WGS84)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymap3d
from numpy.typing import ArrayLike, NDArray

from ecfleet.coverage.validation import ParameterError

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
        if not np.isfinite(self.altitude):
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

    def to_geodetic(self, north: float, east: float, down: float) -> Geodetic:
        """Geodetic position of a mission-frame point (metres)."""
        lat, lon, alt = pymap3d.ned2geodetic(north, east, down, *_llh(self.origin))
        return Geodetic(float(lat), float(lon), float(alt))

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
        lat, lon, alt = pymap3d.ned2geodetic(p[:, 0], p[:, 1], p[:, 2], *_llh(self.origin))
        return np.asarray(lat), np.asarray(lon), np.asarray(alt)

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
