"""Simulator configuration: the vehicles, origin, true field and limits the simulator runs with.

A plain value: it reads no file and checks no field. Mission files are read, and every field
checked once, by
``ecfleet.missions.files.config.load_mission`` and turned into a :class:`SimConfig` by
``ecfleet.missions.run.sim_setup.sim_config``, so every command shares one reader and one set of
defaults.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from ecfleet.coverage.fields import GaussianBumps
from ecfleet.errors import ConfigError
from ecfleet.fleet.mavlink.frames import Geodetic
from ecfleet.fleet.mavlink.transport import Faults
from ecfleet.fleet.sim.battery import BatteryModel
from ecfleet.fleet.sim.physics import Limits

__all__ = ["AUTOPILOTS", "Limits", "SimConfig", "VehicleSpec"]

#: The autopilot flavours of a simulated vehicle (:mod:`ecfleet.fleet.sim.flavours`).
AUTOPILOTS: tuple[str, ...] = ("px4", "ardupilot")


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
    charge : float
        Battery charge at boot, fraction 0..1.
    autopilot : str
        Autopilot flavour: ``"px4"`` (default) or ``"ardupilot"`` (ArduCopter; see
        :mod:`ecfleet.fleet.sim.flavours`).
    """

    system_id: int
    port: int
    start_north: float
    start_east: float
    local_port: int = 0
    charge: float = 1.0
    autopilot: str = "px4"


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
    battery : BatteryModel
        Battery and power draw of every vehicle (charges at boot: ``VehicleSpec.charge``).
    faults : Faults
        Loss, duplication and latency on every vehicle link, applied to what the simulator
        sends and, independently, to what it receives (default: none).
    fault_seed : int or None
        Seed of the faults; None derives them from the simulator's generator.
    separation : float
        Separation radius, m: two airborne vehicles within one altitude band closer than this
        are flagged (STATUSTEXT from both, counted); 0 (default) flags nothing.
    signing_key : bytes or None
        32-byte MAVLink 2 signing key: every vehicle signs all it sends and obeys only
        correctly signed packets with fresh timestamps; None (default): no signing.

    Raises
    ------
    ConfigError
        If ``origin`` is not a (latitude, longitude, altitude) triple.
    """

    origin: Geodetic
    host: str
    vehicles: tuple[VehicleSpec, ...]
    field: GaussianBumps | None
    noise_std: float
    sensor_rate_hz: float
    limits: Limits = Limits()
    gcs_port: int = 0
    source: str = "<SimConfig>"
    battery: BatteryModel = BatteryModel()
    faults: Faults = Faults()
    fault_seed: int | None = None
    separation: float = 0.0
    # Not in the repr: a configuration printed or logged must not show the key.
    signing_key: bytes | None = dataclasses.field(default=None, repr=False)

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

    @property
    def system_ids(self) -> list[int]:
        """System ids of the vehicles, in order."""
        return [v.system_id for v in self.vehicles]
