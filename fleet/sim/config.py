"""Simulator configuration: vehicles, origin, true field and limits, from defaults or the mission TOML."""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from shapely.geometry import Polygon

from ecfleet.coverage.fields import GaussianBumps, paper_field
from ecfleet.coverage.validation import ConfigError, ParameterError
from ecfleet.fleet.sim.physics import Limits
from ecfleet.missions.tables import Table, short

__all__ = [
    "DEFAULT_DOMAIN",
    "DEFAULT_ORIGIN",
    "GeoPoint",
    "Limits",
    "SimConfig",
    "VehicleSpec",
    "default_starts",
    "load_sim_config",
]


class GeoPoint(NamedTuple):
    """A geodetic point: latitude and longitude in degrees (WGS84), altitude in metres AMSL."""

    latitude: float
    longitude: float
    altitude: float


DEFAULT_ORIGIN = GeoPoint(45.4064, 11.8768, 30.0)
DEFAULT_DOMAIN = ((0.0, 0.0), (100.0, 0.0), (100.0, 100.0), (0.0, 100.0))
SPAWN_SPACING = 3.0  # m between default spawn points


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
    origin : GeoPoint
        Mission origin (lat, lon, alt).
    host : str
        Host the vehicles send to and bind on.
    vehicles : tuple of VehicleSpec
        The vehicles, in order.
    field : GaussianBumps or None
        True field in mission-frame metres; None disables the sensor.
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
    """

    origin: GeoPoint = DEFAULT_ORIGIN
    host: str = "127.0.0.1"
    vehicles: tuple[VehicleSpec, ...] = ()
    field: GaussianBumps | None = None
    noise_std: float = 0.5
    sensor_rate_hz: float = 5.0
    limits: Limits = Limits()
    gcs_port: int = 0
    source: str = "<default>"

    def __post_init__(self) -> None:
        object.__setattr__(self, "origin", GeoPoint(*map(float, self.origin)))
        object.__setattr__(self, "vehicles", tuple(self.vehicles))
        _validate(self)

    @classmethod
    def default(
        cls,
        n_vehicles: int = 4,
        base_port: int = 14540,
        *,
        host: str = "127.0.0.1",
        gcs_port: int = 0,
        local_base_port: int = 0,
        **overrides: Any,
    ) -> SimConfig:
        """The paper example on a 100 m x 100 m square with ``n_vehicles`` on ports ``base_port + i``.

        ``overrides`` replace any other field (``noise_std``, ``limits``, ``field``, ...).
        """
        if isinstance(n_vehicles, bool) or not isinstance(n_vehicles, int) or n_vehicles < 1:
            raise ParameterError("n_vehicles", "SimConfig.default", "an int >= 1", n_vehicles)
        starts = default_starts(np.asarray(DEFAULT_DOMAIN), n_vehicles)
        vehicles = _specs(
            range(1, n_vehicles + 1),
            [base_port + i for i in range(n_vehicles)],
            starts,
            local_base_port,
        )
        base = {"field": paper_field().scaled(100.0), "host": host, "gcs_port": gcs_port}
        base.update(overrides)
        return cls(vehicles=vehicles, **base)

    @property
    def system_ids(self) -> list[int]:
        """System ids of the vehicles, in order."""
        return [v.system_id for v in self.vehicles]

    def with_overrides(
        self,
        *,
        n_vehicles: int | None = None,
        base_port: int | None = None,
        host: str | None = None,
        gcs_port: int | None = None,
        local_base_port: int | None = None,
    ) -> SimConfig:
        """A copy with the vehicle count, ports or host replaced (command-line overrides).

        A new count keeps the listed vehicles' ids and starts where there are enough of
        them and extends with the defaults (ids ``1 + i``, spawns 3 m apart east of the last).
        """
        vehicles = list(self.vehicles)
        if n_vehicles is not None:
            if isinstance(n_vehicles, bool) or not isinstance(n_vehicles, int) or n_vehicles < 1:
                raise ParameterError("n_vehicles", "SimConfig", "an int >= 1", n_vehicles)
            vehicles = vehicles[:n_vehicles]
            used = {v.system_id for v in vehicles}
            while len(vehicles) < n_vehicles:
                last = vehicles[-1]
                sid = next(i for i in range(1, 255) if i not in used)
                used.add(sid)
                vehicles.append(
                    VehicleSpec(
                        sid, last.port + 1, last.start_north, last.start_east + SPAWN_SPACING
                    )
                )
        if base_port is not None:
            vehicles = [replace(v, port=base_port + i) for i, v in enumerate(vehicles)]
        if local_base_port is not None:
            vehicles = [
                replace(v, local_port=local_base_port + i if local_base_port else 0)
                for i, v in enumerate(vehicles)
            ]
        return replace(
            self,
            vehicles=tuple(vehicles),
            host=self.host if host is None else host,
            gcs_port=self.gcs_port if gcs_port is None else gcs_port,
        )


def _specs(
    ids: Any, ports: list[int], starts: np.ndarray, local_base_port: int = 0
) -> tuple[VehicleSpec, ...]:
    return tuple(
        VehicleSpec(
            int(sid),
            int(port),
            float(s[0]),
            float(s[1]),
            local_base_port + i if local_base_port else 0,
        )
        for i, (sid, port, s) in enumerate(zip(ids, ports, starts, strict=True))
    )


def default_starts(vertices: np.ndarray, count: int) -> np.ndarray:
    """Default spawn points: ``count`` points 3 m apart on the east-west line through the centroid.

    Parameters
    ----------
    vertices : array of shape (k, 2)
        Domain polygon, [north, east] m.
    count : int
        Number of vehicles.

    Returns
    -------
    starts : array of shape (count, 2)
        ``[centroid_north, centroid_east + 3 (i - (count - 1) / 2)]``.
    """
    c = Polygon(vertices).centroid
    offsets = SPAWN_SPACING * (np.arange(count) - (count - 1) / 2.0)
    return np.column_stack([np.full(count, c.x), c.y + offsets])


def _validate(cfg: SimConfig) -> None:
    src = cfg.source
    lat, lon, alt = cfg.origin
    if not (math.isfinite(lat) and -90.0 <= lat <= 90.0):
        raise ConfigError(src, "origin.latitude", f"must be a float in [-90, 90], got {lat!r}")
    if not (math.isfinite(lon) and -180.0 <= lon <= 180.0):
        raise ConfigError(src, "origin.longitude", f"must be a float in [-180, 180], got {lon!r}")
    if not math.isfinite(alt):
        raise ConfigError(src, "origin.altitude", f"must be a finite float, got {alt!r}")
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
            src, "vehicles.local_ports", f"must be distinct ints in [1, 65535], got {locals_}"
        )
    if not 0 <= cfg.gcs_port <= 65535:
        raise ConfigError(src, "sim.gcs_port", f"must be an int in [0, 65535], got {cfg.gcs_port}")
    if not (math.isfinite(cfg.noise_std) and cfg.noise_std >= 0):
        raise ConfigError(src, "truth.noise_std", f"must be a float >= 0, got {cfg.noise_std!r}")
    if not (math.isfinite(cfg.sensor_rate_hz) and cfg.sensor_rate_hz > 0):
        raise ConfigError(
            src, "truth.sensor_rate_hz", f"must be a float > 0, got {cfg.sensor_rate_hz!r}"
        )
    for name in ("max_speed", "max_accel", "max_climb", "max_descent", "takeoff_altitude"):
        value = getattr(cfg.limits, name)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ConfigError(src, f"sim.{name}", f"must be a float > 0, got {value!r}")


# --------------------------------------------------------------------------- TOML loading
def _load_truth(truth: Table, vertices: np.ndarray) -> GaussianBumps | None:
    if not truth.has("bumps"):
        # No bumps given: the paper's field scaled to the domain's bounding box.
        lo, hi = vertices.min(axis=0), vertices.max(axis=0)
        return paper_field().scaled(float((hi - lo).max()), origin=(float(lo[0]), float(lo[1])))
    bumps = truth.data["bumps"]
    if not isinstance(bumps, list) or not all(isinstance(b, dict) for b in bumps):
        raise truth.fail("bumps", "must be an array of tables [[truth.bumps]]")
    if not bumps:
        return None
    centres, amplitudes, widths = [], [], []
    for k, bump in enumerate(bumps):
        r = Table(bump, truth.source, f"truth.bumps[{k}]")
        centre = bump.get("centre")
        if not (
            isinstance(centre, list)
            and len(centre) == 2
            and all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in centre)
        ):
            raise r.fail("centre", f"must be a [north, east] pair of numbers, got {short(centre)}")
        centres.append([float(c) for c in centre])
        amplitudes.append(r.number("amplitude"))
        widths.append(r.number("width", positive=True))
    return GaussianBumps(np.array(centres), np.array(amplitudes), np.array(widths))


def load_sim_config(
    path: str | Path,
    *,
    n_vehicles: int | None = None,
    base_port: int | None = None,
    host: str | None = None,
    gcs_port: int | None = None,
    local_base_port: int | None = None,
) -> SimConfig:
    """Read the simulator's sections of a mission TOML ([origin], [domain], [vehicles], [truth], [sim]).

    Keyword arguments override the file (as the command line does). Absent sections
    take the defaults of :meth:`SimConfig.default`; a [truth] without bumps samples the
    paper's field scaled to the domain's bounding box, ``bumps = []`` disables the sensor.

    Raises
    ------
    ConfigError
        If the file cannot be read or a field is invalid; the message names the file and field.
    """
    source = str(path)
    try:
        data = tomllib.loads(Path(path).read_text())
    except OSError as exc:
        raise ConfigError(source, "file", f"cannot be read ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, "file", f"is not valid TOML ({exc})") from None
    root = Table(data, source, "")
    o = root.table("origin")
    origin = GeoPoint(
        o.number("latitude", DEFAULT_ORIGIN.latitude, minimum=-90.0, maximum=90.0),
        o.number("longitude", DEFAULT_ORIGIN.longitude, minimum=-180.0, maximum=180.0),
        o.number("altitude", DEFAULT_ORIGIN.altitude),
    )
    given = root.table("domain").points("vertices", min_count=3, required=False)
    vertices = np.asarray(DEFAULT_DOMAIN if given is None else given, dtype=np.float64)
    if not Polygon(vertices).is_valid or Polygon(vertices).area <= 0:
        raise ConfigError(
            source, "domain.vertices", "must form a simple polygon with positive area"
        )
    v = root.table("vehicles")
    count = n_vehicles if n_vehicles is not None else v.integer("count", 4, minimum=1, maximum=254)
    ports = v.int_list("ports", count, minimum=1, maximum=65535, at_least=True)
    if ports is None:
        first = v.integer("base_port", 14540, minimum=1, maximum=65535 - count)
        ports = [first + i for i in range(count)]
    ids = v.int_list("system_ids", count, minimum=1, maximum=254, at_least=True) or list(
        range(1, count + 1)
    )
    starts_given = v.points("starts", min_count=count, required=False)
    starts = (
        default_starts(vertices, count)
        if starts_given is None
        else np.asarray(starts_given[:count])
    )
    vhost = v.text("host", "127.0.0.1")
    t = root.table("truth")
    s = root.table("sim")
    limits = Limits(
        max_speed=s.number("max_speed", 10.0, positive=True),
        max_accel=s.number("max_accel", 4.0, positive=True),
        max_climb=s.number("max_climb", 3.0, positive=True),
        max_descent=s.number("max_descent", 2.0, positive=True),
        takeoff_altitude=s.number("takeoff_altitude", 2.5, positive=True),
    )
    cfg = SimConfig(
        origin=origin,
        host=vhost,
        vehicles=_specs(ids, ports, starts),
        field=_load_truth(t, vertices),
        noise_std=t.number("noise_std", 0.5, minimum=0.0),
        sensor_rate_hz=t.number("sensor_rate_hz", 5.0, positive=True),
        limits=limits,
        gcs_port=s.integer("gcs_port", 0, minimum=0, maximum=65535),
        source=source,
    )
    if (
        base_port is not None
        or host is not None
        or gcs_port is not None
        or local_base_port is not None
    ):
        cfg = cfg.with_overrides(
            base_port=base_port, host=host, gcs_port=gcs_port, local_base_port=local_base_port
        )
    return cfg
