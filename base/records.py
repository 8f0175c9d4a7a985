"""Plain records shared by the fleet link, the EC core and the mission log (mission frame, controller clock).

The link emits readings, telemetry, batteries, commands and events; the EC core emits one
:class:`IterationRecord` per iteration; the log writes them all.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True, slots=True)
class Setpoint:
    """A position target for one vehicle in the mission frame, with an optional velocity feed-forward.

    Attributes
    ----------
    vehicle : int
        System id.
    north, east : float
        Metres from the mission origin.
    down : float
        Metres below the mission origin's altitude (negative is up).
    v_north, v_east, v_down : float
        Velocity of a moving target, m/s (PX4 adds it to its position loop; 0: hold the target).
    track : int
        Id of the :class:`Track` this setpoint is a sample of (0: a fixed target).
    """

    vehicle: int
    north: float
    east: float
    down: float
    v_north: float = 0.0
    v_east: float = 0.0
    v_down: float = 0.0
    track: int = 0

    @property
    def moving(self) -> bool:
        """True when the setpoint carries a velocity feed-forward."""
        return bool(self.v_north or self.v_east or self.v_down)


@dataclass(frozen=True)
class Track:
    """A timed reference for one vehicle: the setpoint stream plays it back, sample by sample.

    Between samples the position and the velocity are interpolated linearly; after the last
    sample the vehicle holds the last position (velocity 0).

    Attributes
    ----------
    vehicle : int
        System id.
    times : tuple of float
        Controller clock times of the samples, s, increasing.
    points : tuple of (north, east, down, v_north, v_east, v_down)
        Mission-frame position (m) and velocity (m/s) at each time.
    ident : int
        A number > 0 naming this track in the setpoints it produces (set by the fleet link).
    """

    vehicle: int
    times: tuple[float, ...]
    points: tuple[tuple[float, float, float, float, float, float], ...]
    ident: int = 1

    def __post_init__(self) -> None:
        if not self.times or len(self.times) != len(self.points):
            raise ValueError("a Track needs as many points as times, at least one")

    @property
    def end(self) -> Setpoint:
        """The setpoint held after the last sample: its position, at rest."""
        n, e, d = self.points[-1][:3]
        return Setpoint(self.vehicle, n, e, d, track=self.ident)

    def sample(self, t: float) -> Setpoint:
        """The setpoint at controller time ``t``: interpolated, the first before, the end after."""
        n, e, d, vn, ve, vd = interpolate(self.times, self.points, t)
        return Setpoint(self.vehicle, n, e, d, vn, ve, vd, track=self.ident)


def interpolate(
    times: tuple[float, ...], points: tuple[tuple[float, ...], ...], t: float
) -> tuple[float, ...]:
    """Linear interpolation of ``points`` (6-tuples: position, velocity) at ``t``; velocity 0 after the end."""
    k = bisect.bisect_right(times, t) - 1
    if k >= len(times) - 1:
        last = points[-1]
        return (last[0], last[1], last[2], 0.0, 0.0, 0.0)
    if k < 0:
        return tuple(points[0])
    t0, t1 = times[k], times[k + 1]
    f = (t - t0) / (t1 - t0)
    a, b = points[k], points[k + 1]
    return tuple(x + f * (y - x) for x, y in zip(a, b, strict=True))


@dataclass(frozen=True, slots=True)
class Reading:
    """One sensor reading tagged with the telemetry position at which it was taken.

    Attributes
    ----------
    vehicle : int
        System id of the vehicle that took it.
    value : float
        The measured field value (sensor units).
    time_boot_ms : int
        The vehicle's timestamp of the reading (same clock as its LOCAL_POSITION_NED).
    received : float
        Controller clock time at which it arrived, seconds.
    north, east, down : float
        Mission-frame position at ``time_boot_ms``, interpolated from LOCAL_POSITION_NED, metres.
    name : str
        NAMED_VALUE_FLOAT name (e.g. ``"FIELD"``).
    """

    vehicle: int
    value: float
    time_boot_ms: int
    received: float
    north: float
    east: float
    down: float
    name: str = "FIELD"


@dataclass(frozen=True, slots=True)
class Telemetry:
    """A snapshot of one vehicle's state as the controller knows it.

    Attributes
    ----------
    vehicle : int
        System id.
    time : float
        Controller clock time of the snapshot, seconds.
    time_boot_ms : int
        Vehicle timestamp of the latest position.
    north, east, down : float
        Mission-frame position, metres.
    v_north, v_east, v_down : float
        Velocity, m/s.
    latitude, longitude : float
        Degrees (WGS84), from the mission-frame position.
    altitude : float
        Metres AMSL.
    mode : str
        PX4 mode name (see :mod:`ecfleet.fleet.mavlink.px4`).
    armed : bool
        Armed flag from the latest heartbeat.
    landed_state : str
        ``"ON_GROUND"``, ``"IN_AIR"``, ``"TAKEOFF"``, ``"LANDING"`` or ``"UNDEFINED"``.
    link_ok : bool
        False once no heartbeat arrived for the loss timeout.
    """

    vehicle: int
    time: float
    time_boot_ms: int
    north: float
    east: float
    down: float
    v_north: float
    v_east: float
    v_down: float
    latitude: float
    longitude: float
    altitude: float
    mode: str
    armed: bool
    landed_state: str
    link_ok: bool

    @property
    def landed(self) -> bool:
        """On the ground and disarmed: where every end action must leave a vehicle."""
        return self.landed_state == "ON_GROUND" and not self.armed


@dataclass(frozen=True, slots=True)
class Battery:
    """One vehicle's battery as its latest BATTERY_STATUS (or SYS_STATUS) reports it.

    Attributes
    ----------
    vehicle : int
        System id.
    time : float
        Controller clock time of the message, seconds.
    voltage : float
        Pack voltage, V (NaN: unknown).
    current : float
        Current drawn, A (NaN: unknown).
    remaining : float
        Remaining charge, fraction 0..1 (NaN: unknown).
    consumed_mah : float
        Charge drawn since boot, mAh (NaN: unknown).
    energy_j : float
        Energy drawn since boot, J (NaN: unknown).
    charge_state : str
        MAV_BATTERY_CHARGE_STATE without the prefix (``"OK"``, ``"LOW"``, ``"CRITICAL"``,
        ``"EMERGENCY"``, ...), ``"UNDEFINED"`` when not reported.
    source : str
        ``"BATTERY_STATUS"`` or ``"SYS_STATUS"``.
    """

    vehicle: int
    time: float
    voltage: float
    current: float
    remaining: float
    consumed_mah: float
    energy_j: float
    charge_state: str
    source: str


@dataclass(frozen=True, slots=True)
class CommandRecord:
    """A command sent (``result is None``) or its acknowledgement (``result`` set).

    Attributes
    ----------
    vehicle : int
        System id.
    time : float
        Controller clock time, seconds.
    command : int
        MAV_CMD id.
    name : str
        MAV_CMD name without the prefix, e.g. ``"COMPONENT_ARM_DISARM"``.
    params : tuple[float, ...]
        The seven parameters (NaN where unused); empty for an ACK.
    attempt : int
        1 for the first transmission, 2.. for retries.
    result : int | None
        MAV_RESULT of the ACK, or None for the sent command.
    """

    vehicle: int
    time: float
    command: int
    name: str
    params: tuple[float, ...]
    attempt: int
    result: int | None = None


@dataclass(frozen=True, slots=True)
class FleetEvent:
    """Something worth a line in the log: takeoff, mode change, vehicle lost, failsafe, ...

    Attributes
    ----------
    time : float
        Controller clock time, seconds.
    level : str
        ``"debug"``, ``"info"``, ``"warning"`` or ``"error"``.
    kind : str
        Stable machine-readable key, e.g. ``"vehicle_lost"``, ``"vehicle_recovered"``,
        ``"statustext"``, ``"foreign_source"``, ``"duplicate_system_id"``, ``"link_stall"``.
    message : str
        Human-readable text; it does not repeat ``vehicle`` (the printer names it).
    vehicle : int | None
        System id, when the event concerns one vehicle.
    """

    time: float
    level: str
    kind: str
    message: str
    vehicle: int | None = None


@dataclass(frozen=True, eq=False)  # eq=False: the fields hold arrays, equality would be ambiguous
class IterationRecord:
    """One EC iteration as logged on ``/ec/iteration``.

    Attributes
    ----------
    k : int
        Iteration number, starting at 1.
    phase : int
        1 (estimation and coverage) or 2 (Lloyd on the estimate).
    complete : bool
        Phase II converged at this iteration.
    a : float
        a(t), the activation of the variance-gradient mode.
    max_variance, mean_variance, min_variance : float
        Posterior variance over the domain (the mean is the area average), field units squared.
    estimated_cost : float
        H(x; mu_hat) at ``positions``.
    vehicles : tuple of int
        System ids of the N vehicles in the partition, in the order of the rows below.
    positions : array of shape (N, 2)
        Where the vehicles were, [north, east] m (mission frame).
    targets : array of shape (N, 2)
        Where the planner sends them next, [north, east] m.
    measurements : int
        Measurements in the estimator after this iteration.
    velocities : array of shape (N, 2), optional
        The vehicles' velocities, m/s, when an asynchronous planner planned in flight.
    goals : array of shape (N, 2), optional
        The goals they were flying to then, [north, east] m.
    flight_time : float, optional
        The controller time the new reference trajectories start at, s.
    prior : dict, optional
        The GP prior in use after the iteration's readings: ``kernel_variance``,
        ``kernel_width``, ``noise_variance``, ``prior_mean`` (learned or fixed).
    refitted : bool, default False
        The planner fitted the learned prior again on every reading held after this
        iteration's readings (a replay of the readings refits there too).
    """

    k: int
    phase: int
    complete: bool
    a: float
    max_variance: float
    mean_variance: float
    min_variance: float
    estimated_cost: float
    vehicles: tuple[int, ...]
    positions: NDArray[np.float64]
    targets: NDArray[np.float64]
    measurements: int
    velocities: NDArray[np.float64] | None = None
    goals: NDArray[np.float64] | None = None
    flight_time: float | None = None
    prior: dict[str, float] | None = None
    refitted: bool = False
