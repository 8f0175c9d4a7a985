"""The validated contents of a mission file (:class:`MissionSpec`).

Most TOML tables have a frozen dataclass here; [domain] and [origin] are plain tuples on
:class:`MissionSpec`, [log] is a dict and [planner] is the EC planner's own
:class:`~ecfleet.missions.ec.planner.PlannerConfig`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from ecfleet.coverage.domain import Domain
from ecfleet.fleet.gcs.rates import DEFAULT_POSITION_RATE_HZ
from ecfleet.fleet.gcs.readings import MAX_READING
from ecfleet.fleet.sim.physics import Limits
from ecfleet.missions.ec.planner import PlannerConfig
from ecfleet.missions.files.battery import BatterySpec

# Readings per second of a vehicle's sensor when the mission has no [truth] table.
SENSOR_RATE_HZ = 5.0
_LIMITS = Limits()


@dataclass(frozen=True)
class Bump:
    """One Gaussian bump ``amplitude * exp(-|x - centre|^2 / width)`` of the simulated truth."""

    centre: tuple[float, float]
    amplitude: float
    width: float


@dataclass(frozen=True)
class TruthSpec:
    """The simulated field and sensor (the [truth] table)."""

    bumps: tuple[Bump, ...]
    noise_std: float = 0.5
    sensor_rate_hz: float = SENSOR_RATE_HZ


# The hyper-parameters a mission can learn, by their [estimator] names.
LEARNABLE = ("kernel_variance", "kernel_width", "noise_variance", "prior_mean")


@dataclass(frozen=True)
class SensorSpec:
    """The [sensor] table: what the vehicles' sensors can report.

    Attributes
    ----------
    range : tuple of float
        ``(low, high)`` in field units; readings outside it are dropped at the link and
        counted. Default (see :func:`~ecfleet.missions.files.sections.parse_sensor`): from
        the [truth] field when there is one, else 1000 prior standard deviations.
    """

    range: tuple[float, float] = (-MAX_READING, MAX_READING)


@dataclass(frozen=True)
class EstimatorSpec:
    """The [estimator] table: GP prior (kernel, noise, constant mean), what is learned, the grid.

    Attributes
    ----------
    kind : str
        Estimator, ``"auto"`` resolved by :func:`~ecfleet.missions.files.budget.resolve_kind`.
    kernel_variance, kernel_width, noise_variance, prior_mean : float
        The prior in use: the file's values, or the first guesses of the learned ones.
    grid_step : float
        Estimation grid, m.
    learn : tuple of str
        The names of :data:`LEARNABLE` fitted to the readings (default: those the file does
        not give); the others stay fixed.
    """

    kind: str = "auto"
    kernel_variance: float = 1.0
    kernel_width: float = 0.02
    noise_variance: float = 0.25
    prior_mean: float = 0.0
    grid_step: float = 0.05
    learn: tuple[str, ...] = ()

    def as_values(self) -> dict[str, float]:
        """The learnable values by their [estimator] names."""
        return {name: float(getattr(self, name)) for name in LEARNABLE}


@dataclass(frozen=True)
class VehiclesSpec:
    """The [vehicles] table."""

    count: int = 8
    host: str = "127.0.0.1"
    base_port: int = 14540
    ports: tuple[int, ...] = ()
    system_ids: tuple[int, ...] = ()
    starts: tuple[tuple[float, float], ...] = ()
    random_starts: bool = False  # ``starts = "random"``: uniform random points, drawn per run
    autopilots: tuple[str, ...] = ()  # one flavour per vehicle; () all PX4

    @property
    def ids(self) -> list[int]:
        """System ids, default ``1 + i``."""
        return list(self.system_ids) or [1 + i for i in range(self.count)]

    @property
    def flavours(self) -> list[str]:
        """The autopilot flavour of each vehicle, in order (default ``"px4"``)."""
        return list(self.autopilots) or ["px4"] * self.count


@dataclass(frozen=True)
class FlightSpec:
    """The [mission] table: flight and EC-loop settings."""

    name: str = "mission"
    altitude: float = 10.0
    altitude_step: float = 0.0
    max_altitude: float = 120.0
    separation: float = 5.0
    sampling: str = "continuous"
    arrival_tolerance: float = 1.0
    step_timeout: float = 30.0
    end_action: str = "land"
    min_vehicles: int = 1
    battery_reserve: float = 0.0
    upload_fence: bool = True


@dataclass(frozen=True)
class SimSpec:
    """The [sim] table: the simulator's kinematic limits (defaults: the simulator's), GCS port, batteries."""

    max_speed: float = _LIMITS.max_speed
    max_accel: float = _LIMITS.max_accel
    max_climb: float = _LIMITS.max_climb
    max_descent: float = _LIMITS.max_descent
    takeoff_altitude: float = _LIMITS.takeoff_altitude
    gcs_port: int = 0
    battery: BatterySpec = BatterySpec()


@dataclass(frozen=True)
class LinkSpec:
    """The [link] table: MAVLink 2 signing of the vehicle links and the position rate asked for.

    Attributes
    ----------
    signing_key : str or None
        Absolute path of the signing key file (64 hex characters, mode 0600); None: unsigned.
    position_rate_hz : float
        LOCAL_POSITION_NED rate asked of every vehicle before launch, Hz (see
        :mod:`ecfleet.fleet.gcs.rates`).
    realtime_stream : bool
        Let the setpoint stream's process ask for real-time priority (see
        :mod:`ecfleet.fleet.gcs.scheduling`); it is granted only where the system allows it.
    """

    signing_key: str | None = None
    position_rate_hz: float = DEFAULT_POSITION_RATE_HZ
    realtime_stream: bool = True

    def load_key(self) -> bytes | None:
        """The signing key, read and checked now; None without one.

        Raises
        ------
        SigningKeyError
            One line naming the key file and the fix (missing, readable by others, malformed).
        """
        from ecfleet.fleet.mavlink.signing import load_signing_key

        return None if self.signing_key is None else load_signing_key(self.signing_key)


@dataclass(frozen=True)
class MissionSpec:
    """A validated mission file.

    Attributes
    ----------
    source : str
        Where it came from (a path or ``"<preset NAME>"``).
    flight, vehicles, estimator, truth : see the section dataclasses
    origin : tuple[float, float, float]
        Geodetic mission origin (latitude deg, longitude deg, altitude m AMSL).
    vertices : tuple[tuple[float, float], ...]
        Domain outline, mission frame [north, east], metres.
    holes : tuple[tuple[tuple[float, float], ...], ...]
        No-fly zones inside the outline, each a polygon in the mission frame; empty when the
        area has none.
    planner : PlannerConfig
    sim : SimSpec
    log : dict
        The [log] table (``estimate_interval``, ``fsync``).
    link : LinkSpec
        The [link] table (signing).
    sensor : SensorSpec
        The [sensor] table (the range of plausible readings).
    """

    source: str
    flight: FlightSpec
    origin: tuple[float, float, float]
    vertices: tuple[tuple[float, float], ...]
    vehicles: VehiclesSpec
    estimator: EstimatorSpec
    planner: PlannerConfig
    truth: TruthSpec | None
    sim: SimSpec = field(default_factory=SimSpec)
    log: dict[str, Any] = field(default_factory=dict)
    link: LinkSpec = field(default_factory=LinkSpec)
    sensor: SensorSpec = field(default_factory=SensorSpec)
    notes: tuple[str, ...] = ()
    holes: tuple[tuple[tuple[float, float], ...], ...] = ()

    def domain(self) -> Domain:
        """The survey area as a :class:`~ecfleet.coverage.domain.Domain` (outline and holes)."""
        return Domain.from_vertices(
            np.asarray(self.vertices, dtype=np.float64),
            holes=[np.asarray(h, dtype=np.float64) for h in self.holes],
        )

    def explain(self) -> tuple[str, ...]:
        """One line per value the reader derived rather than read (``simulate --explain``)."""
        return self.notes

    @property
    def vehicle_ids(self) -> list[int]:
        """System ids, default ``1 + i``."""
        return self.vehicles.ids

    @property
    def altitudes(self) -> list[float]:
        """Flight altitude of each vehicle, m above the origin: ``altitude + i * altitude_step``."""
        f = self.flight
        return [f.altitude + i * f.altitude_step for i in range(self.vehicles.count)]

    @property
    def ports(self) -> list[int]:
        """UDP ports, default ``base_port + i``."""
        return list(self.vehicles.ports) or [
            self.vehicles.base_port + i for i in range(self.vehicles.count)
        ]

    def to_dict(self) -> dict[str, Any]:
        """The fully expanded mission as a JSON-able dict in the TOML file's structure."""
        truth = None
        if self.truth is not None:
            truth = {
                "noise_std": self.truth.noise_std,
                "sensor_rate_hz": self.truth.sensor_rate_hz,
                "bumps": [asdict(b) | {"centre": list(b.centre)} for b in self.truth.bumps],
            }
        out: dict[str, Any] = {
            "mission": asdict(self.flight),
            "origin": dict(zip(("latitude", "longitude", "altitude"), self.origin, strict=True)),
            "domain": {"vertices": [list(v) for v in self.vertices]}
            | ({"holes": [[list(v) for v in h] for h in self.holes]} if self.holes else {}),
            "vehicles": {
                k: v
                for k, v in asdict(self.vehicles).items()
                if k not in ("starts", "random_starts")
            }
            | {
                "ports": self.ports,
                "system_ids": self.vehicle_ids,
                "autopilots": self.vehicles.flavours,
                "starts": (
                    "random"
                    if self.vehicles.random_starts
                    else [list(s) for s in self.vehicles.starts]
                ),
            },
            "estimator": asdict(self.estimator) | {"learn": list(self.estimator.learn)},
            # length_scale and the speeds are derived from [estimator] and [sim] at parse.
            "planner": {
                k: v
                for k, v in asdict(self.planner).items()
                if k not in ("length_scale", "max_speed", "max_accel")
            },
            "sim": asdict(self.sim),
            "log": dict(self.log),
            "sensor": {"range": list(self.sensor.range)},
            "source": self.source,
        }
        if truth is not None:
            out["truth"] = truth
        if self.link.signing_key is not None:  # the path only: a key never reaches a log
            out["link"] = {"signing_key": self.link.signing_key}
        return out
