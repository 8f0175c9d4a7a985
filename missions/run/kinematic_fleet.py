"""The vehicles of ``ecfleet simulate``: the simulator's physics tracking the streamed references, with a sensor.

Each vehicle is the simulated quadrotor of ``ecfleet sim`` (:func:`ecfleet.fleet.sim.physics.step`,
the same code and limits) flying at its altitude and tracking the reference trajectory the
ground station would stream to it: position setpoints with velocity feed-forward, one per
setpoint period. Its sensor reads the true field with Gaussian noise at ``sensor_rate_hz``, each
reading tagged with the position where it was taken. So ``simulate`` flies the mission the
way ``mission run`` does, without MAVLink, sockets or a clock.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ecfleet.coverage.fields import GaussianBumps
from ecfleet.coverage.separation import Approach, SeparationMonitor
from ecfleet.fleet.sim.physics import KinematicCommand, KinematicState, Limits, step
from ecfleet.missions.ec.motion import SAMPLE_STEP, Trajectory

__all__ = ["KinematicFleet", "Readings"]

# The ground station's setpoint period, s (20 Hz), also the physics step here.
SETPOINT_PERIOD = SAMPLE_STEP


@dataclass(frozen=True, eq=False)
class Readings:
    """Readings taken while flying: who, where, when and what.

    Attributes
    ----------
    vehicles : int array of shape (b,)
        Index of the vehicle (into the fleet) that took each reading.
    points : array of shape (b, 2)
        Where, [north, east].
    times : array of shape (b,)
        When, mission seconds.
    values : array of shape (b,)
        The measured values.
    """

    vehicles: NDArray[np.intp]
    points: NDArray[np.float64]
    times: NDArray[np.float64]
    values: NDArray[np.float64]


class KinematicFleet:
    """N simulated vehicles at one altitude each, tracking references and reading the field.

    Parameters
    ----------
    starts : array of shape (N, 2)
        Where the vehicles are when the first EC step starts, [north, east] (in the air, at rest).
    altitudes : array of shape (N,)
        Flight altitude of each vehicle, m (the vertical separation band).
    limits : Limits
        The simulator's kinematic limits.
    field : GaussianBumps
        The true field.
    noise_std : float
        Sensor noise standard deviation.
    sensor_rate_hz : float
        Readings per second per vehicle.
    rng : numpy.random.Generator
        The sensor's noise stream.
    separation : float
        The mission's separation radius, m: closer approaches are kept in :attr:`approaches`.

    Attributes
    ----------
    monitor : SeparationMonitor
        Closest approach of two vehicles at one altitude so far (every physics step).
    approaches : list of Approach
        Every time two vehicles came closer than ``separation``.
    """

    def __init__(
        self,
        starts: NDArray[np.float64],
        altitudes: NDArray[np.float64],
        limits: Limits,
        field: GaussianBumps,
        noise_std: float,
        sensor_rate_hz: float,
        rng: np.random.Generator,
        separation: float = 0.0,
    ) -> None:
        self.limits, self.field, self.noise_std, self.rng = limits, field, noise_std, rng
        self.altitudes = np.asarray(altitudes, dtype=np.float64)
        self._states = [
            KinematicState(float(n), float(e), -float(alt), on_ground=False)
            for (n, e), alt in zip(starts, self.altitudes, strict=True)
        ]
        self.time = 0.0
        self.distance = np.zeros(len(self._states))
        self.readings_taken = 0
        self._read_period = 1.0 / sensor_rate_hz
        self._next_read = 0.0
        self.monitor = SeparationMonitor(separation)
        self.approaches: list[Approach] = []
        self._track_separation()

    @property
    def positions(self) -> NDArray[np.float64]:
        """Where the vehicles are, (N, 2) [north, east]."""
        return np.array([(s.north, s.east) for s in self._states], dtype=np.float64)

    @property
    def velocities(self) -> NDArray[np.float64]:
        """Their horizontal velocities, (N, 2) m/s."""
        return np.array([(s.v_north, s.v_east) for s in self._states], dtype=np.float64)

    def read(self) -> Readings:
        """One reading per vehicle now, at its position (the paper's measurement on arrival)."""
        x = self.positions
        return self._readings(np.arange(x.shape[0]), x, np.full(x.shape[0], self.time))

    def fly(self, trajectory: Trajectory, until: float, *, sensing: bool) -> Readings:
        """Track ``trajectory`` from now to ``until`` (mission s); readings along the way if ``sensing``.

        The reference is sampled once per setpoint period, as the ground station's stream
        sends it (at the middle of the period it is held for), and held for the physics step.
        """
        who, where, when = [], [], []
        n = len(self._states)
        while self.time < until - 1e-9:
            ref_p, ref_v = trajectory.at(self.time + 0.5 * SETPOINT_PERIOD)
            for i, s in enumerate(self._states):
                command = KinematicCommand(
                    "position",
                    float(ref_p[i, 0]),
                    float(ref_p[i, 1]),
                    -float(self.altitudes[i]),
                    float(ref_v[i, 0]),
                    float(ref_v[i, 1]),
                    0.0,
                )
                new = step(s, command, SETPOINT_PERIOD, self.limits)
                self.distance[i] += float(np.hypot(new.north - s.north, new.east - s.east))
                self._states[i] = new
            self.time += SETPOINT_PERIOD
            self._track_separation()
            if sensing and self.time >= self._next_read - 1e-9:
                self._next_read += self._read_period
                who.append(np.arange(n))
                where.append(self.positions)
                when.append(np.full(n, self.time))
        if not who:
            return self._readings(np.zeros(0, np.intp), np.zeros((0, 2)), np.zeros(0))
        return self._readings(np.concatenate(who), np.concatenate(where), np.concatenate(when))

    def _readings(
        self, who: NDArray[np.intp], where: NDArray[np.float64], when: NDArray[np.float64]
    ) -> Readings:
        if where.shape[0] == 0:  # nothing read: the field refuses an empty batch
            return Readings(who, where, when, np.zeros(0))
        values = self.field(where) + self.noise_std * self.rng.standard_normal(where.shape[0])
        self.readings_taken += where.shape[0]
        return Readings(who, where, when, values)

    def _track_separation(self) -> None:
        """Feed the separation monitor the positions of this step."""
        n = len(self._states)
        self.approaches += self.monitor.update_all(
            self.time, list(range(n)), self.positions, self.altitudes
        )
