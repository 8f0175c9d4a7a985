"""Simulator configuration: the vehicles, origin, true field and limits the simulator runs with.

A plain validated value: it reads no file. Mission files are read by
``ecfleet.missions.files.config.load_mission`` and turned into a :class:`SimConfig` by
``ecfleet.missions.run.sim_setup.sim_config``, so every command shares one reader and one set of
defaults.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ecfleet.coverage.fields import GaussianBumps
from ecfleet.coverage.validation import ConfigError, ParameterError
from ecfleet.fleet.mavlink.frames import Geodetic
from ecfleet.fleet.sim.physics import Limits

__all__ = ["Limits", "SimConfig", "VehicleSpec"]


@dataclass(frozen=True, slots=True)
class VehicleSpec:
    """One simulated vehicle.

    Attributes
    ----------
    system_id : int
        MAVLink system id (1..254, never 255).
    port : int
        UDP port its telemetry is sent to (the controller listens there).
    start_north, start_east : float
        Spawn point on the ground in the mission frame, m; its home and local NED origin.
    local_port : int
        UDP port the vehicle binds; 0 (default) picks an ephemeral port.
    """

    system_id: int
    port: int
    start_north: float
    start_east: float
    local_port: int = 0


@dataclass(frozen=True, eq=False)  # eq=False: the field holds arrays, equality would be ambiguous
class SimConfig:
    """Everything the fleet simulator needs.

    Attributes
    ----------
    origin : Geodetic
        Mission origin (a ``(lat, lon, alt)`` tuple is converted).
    host : str
        Host the vehicles send to and bind on.
    vehicles : tuple of VehicleSpec
        The vehicles, in order (at least one).
    field : GaussianBumps or None
        True field in mission-frame metres; None: the vehicles have no sensor.
    noise_std : float
        Sensor noise standard deviation (field units).
    sensor_rate_hz : float
        Sensor rate, Hz (sim time).
    limits : Limits
        Kinematic limits shared by all vehicles.
    gcs_port : int
        Second ground-station link port (PX4 SITL: 14550); 0 disables it.
    source : str
        Where the configuration came from (for messages).

    Raises
    ------
    ConfigError
        If a value is out of range; the message names ``source`` and the mission-file field.
    """

    origin: Geodetic
    host: str
    vehicles: tuple[VehicleSpec, ...]
    field: GaussianBumps | None
    noise_std: float = 0.5
    sensor_rate_hz: float = 5.0
    limits: Limits = Limits()
    gcs_port: int = 0
    source: str = "<SimConfig>"

    def __post_init__(self) -> None:
        if not isinstance(self.origin, Geodetic):
            try:
                origin = Geodetic(*map(float, self.origin))
            except (TypeError, ValueError) as exc:
                raise ConfigError(
                    self.source, "origin", f"must be (lat, lon, alt): {exc}"
                ) from None
            object.__setattr__(self, "origin", origin)
        object.__setattr__(self, "vehicles", tuple(self.vehicles))
        _validate(self)

    @property
    def system_ids(self) -> list[int]:
        """System ids of the vehicles, in order."""
        return [v.system_id for v in self.vehicles]


def _validate(cfg: SimConfig) -> None:
    src = cfg.source
    if not cfg.vehicles:
        raise ConfigError(src, "vehicles.count", "must be at least 1, got 0")
    ids = [v.system_id for v in cfg.vehicles]
    if any(not 1 <= i <= 254 for i in ids) or len(set(ids)) != len(ids):
        raise ConfigError(
            src, "vehicles.system_ids", f"must be distinct ints in [1, 254], got {ids}"
        )
    ports = [v.port for v in cfg.vehicles]
    if any(not 1 <= p <= 65535 for p in ports):
        raise ConfigError(src, "vehicles.ports", f"must be ints in [1, 65535], got {ports}")
    locals_ = [v.local_port for v in cfg.vehicles if v.local_port]
    if any(not 1 <= p <= 65535 for p in locals_) or len(set(locals_)) != len(locals_):
        raise ConfigError(
            src, "--local-base-port", f"must give distinct ports in [1, 65535], got {locals_}"
        )
    if not 0 <= cfg.gcs_port <= 65535:
        raise ConfigError(src, "sim.gcs_port", f"must be an int in [0, 65535], got {cfg.gcs_port}")
    if not (math.isfinite(cfg.noise_std) and cfg.noise_std >= 0):
        raise ConfigError(src, "truth.noise_std", f"must be a float >= 0, got {cfg.noise_std!r}")
    if not (math.isfinite(cfg.sensor_rate_hz) and cfg.sensor_rate_hz > 0):
        raise ConfigError(
            src, "truth.sensor_rate_hz", f"must be a float > 0, got {cfg.sensor_rate_hz!r}"
        )
    if cfg.field is not None and not isinstance(cfg.field, GaussianBumps):
        raise ParameterError("field", "SimConfig", "a GaussianBumps or None", cfg.field)
    for name in ("max_speed", "max_accel", "max_climb", "max_descent", "takeoff_altitude"):
        value = getattr(cfg.limits, name)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ConfigError(src, f"sim.{name}", f"must be a float > 0, got {value!r}")
