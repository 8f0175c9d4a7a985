"""The simulator's configuration built from a parsed mission, with the defaults every command shares."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.sampling import start_formation
from ecfleet.errors import ConfigError
from ecfleet.fleet.mavlink.frames import Geodetic
from ecfleet.fleet.sim.config import SimConfig, VehicleSpec
from ecfleet.fleet.sim.physics import Limits
from ecfleet.missions.files.config import MissionSpec, load_mission, truth_field
from ecfleet.missions.files.limits import PORTS
from ecfleet.missions.files.specs import SENSOR_RATE_HZ

__all__ = ["SPAWN_SPACING", "default_starts", "example_sim_config", "sim_config", "sim_overrides"]

SPAWN_SPACING = 3.0  # m between default spawn points


def default_starts(area: Domain | ArrayLike, count: int) -> NDArray[np.float64]:
    """Default spawn points: ``count`` points 3 m apart around the area's centroid, in the area.

    The east-west line through the centroid when it lies in the area (outside its holes),
    else the lattice points nearest the centroid that do
    (:func:`~ecfleet.coverage.sampling.start_formation`).

    Parameters
    ----------
    area : Domain or array_like of shape (k, 2)
        The survey area, or its outline polygon, [north, east] m.
    count : int
        Number of vehicles.

    Returns
    -------
    starts : array of shape (count, 2)
        Typically ``[centroid_north, centroid_east + 3 (i - (count - 1) / 2)]``.
    """
    domain = area if isinstance(area, Domain) else Domain.from_vertices(area)
    return start_formation(domain, count, SPAWN_SPACING)


def sim_overrides(
    *,
    vehicles: int | None = None,
    base_port: int | None = None,
    host: str | None = None,
    gcs_port: int | None = None,
    autopilot: str | None = None,
) -> dict[str, Any]:
    """Command-line options of ``ecfleet sim`` as mission-table overrides for :func:`load_mission`.

    ``autopilot`` is one flavour for every vehicle (``vehicles.autopilots`` as a string).

    A vehicle count also lowers ``mission.min_vehicles`` to 1: that is the controller's
    abort threshold, which the simulator does not use.
    """
    table: dict[str, Any] = {}
    if vehicles is not None:
        table["count"] = vehicles
    if base_port is not None:
        table["base_port"] = base_port
    if host is not None:
        table["host"] = host
    if autopilot is not None:
        table["autopilots"] = autopilot
    out: dict[str, Any] = {"vehicles": table} if table else {}
    if vehicles is not None:
        out["mission"] = {"min_vehicles": 1}
    if gcs_port is not None:
        out["sim"] = {"gcs_port": gcs_port}
    return out


def sim_config(
    spec: MissionSpec,
    *,
    sensor: bool = True,
    local_base_port: int | None = None,
    gcs_port: int | None = None,
) -> SimConfig:
    """The simulator for ``spec``: its vehicles, ports, host, origin, [truth] field and [sim] limits.

    Vehicles spawn at ``vehicles.starts``, or on :func:`default_starts` when the file has none.

    Parameters
    ----------
    spec : MissionSpec
    sensor : bool, default True
        False runs the vehicles without a sensor (no readings), with or without [truth].
    local_base_port : int, optional
        Vehicle i binds ``local_base_port + i``; default ephemeral ports.
    gcs_port : int, optional
        Where the GCS link sends (0: off); default the file's ``[sim] gcs_port``.

    Raises
    ------
    ConfigError
        If ``sensor`` is asked for and the mission has no [truth] table (a simulator without a
        field would report nothing to measure), or the local ports do not fit.
    """
    if sensor and spec.truth is None:
        raise ConfigError(
            spec.source,
            "truth",
            "is missing; the simulator needs a field to measure: add a [truth] table with "
            "bumps, or pass --no-sensor to fly without a sensor",
        )
    count = spec.vehicles.count
    gcs = spec.sim.gcs_port if gcs_port is None else gcs_port
    if local_base_port:
        _check_local_ports(spec, local_base_port, gcs)
    starts = spec.vehicles.starts or default_starts(spec.domain(), count)
    vehicles = tuple(
        VehicleSpec(
            sid,
            port,
            float(north),
            float(east),
            local_base_port + i if local_base_port else 0,
            spec.sim.battery.charge_of(sid),
            autopilot,
        )
        for i, (sid, port, (north, east), autopilot) in enumerate(
            zip(spec.vehicle_ids, spec.ports, starts, spec.vehicles.flavours, strict=True)
        )
    )
    s = spec.sim
    limits = Limits(s.max_speed, s.max_accel, s.max_climb, s.max_descent, s.takeoff_altitude)
    truth = spec.truth if sensor else None
    return SimConfig(
        origin=Geodetic(*spec.origin),
        host=spec.vehicles.host,
        vehicles=vehicles,
        field=truth_field(truth) if truth is not None else None,
        noise_std=truth.noise_std if truth is not None else 0.0,
        sensor_rate_hz=truth.sensor_rate_hz if truth is not None else SENSOR_RATE_HZ,
        limits=limits,
        gcs_port=gcs,
        source=spec.source,
        battery=s.battery.model,
        separation=spec.flight.separation,
    )


def _check_local_ports(spec: MissionSpec, base: int, gcs_port: int) -> None:
    """``--local-base-port``: room for every vehicle, clear of the ports they send to.

    A vehicle bound on a port the ground station listens on (or the GCS link's) would take it
    from the ground station, or talk to itself.
    """
    count = spec.vehicles.count
    if not PORTS[0] <= base <= PORTS[1] - count + 1:
        raise ConfigError(
            "ecfleet sim",
            "--local-base-port",
            f"must leave room for {count} ports in {PORTS[0]}..{PORTS[1]}, got {base}",
        )
    local = set(range(base, base + count))
    taken = sorted(local & ({*spec.ports} | ({gcs_port} - {0})))
    if taken:
        raise ConfigError(
            "ecfleet sim",
            "--local-base-port",
            f"binds ports {base}..{base + count - 1}, which include {taken[0]}, a port the "
            "vehicles send to; choose a base clear of vehicles.base_port and the GCS port "
            "(PX4 SITL: 14580)",
        )


def example_sim_config(
    n_vehicles: int | None = None,
    base_port: int | None = None,
    *,
    host: str | None = None,
    gcs_port: int | None = None,
    local_base_port: int | None = None,
    **fields: Any,
) -> SimConfig:
    """The simulator of the shipped paper example (``missions/examples/paper.toml``).

    Parameters
    ----------
    n_vehicles, base_port, host, gcs_port :
        Overrides, as ``ecfleet sim`` takes them (default: the file's).
    local_base_port : int, optional
        Vehicle i binds ``local_base_port + i``.
    **fields
        Replace any other :class:`SimConfig` field (``noise_std``, ``limits``, ...).
    """
    from ecfleet.missions.examples import example_path

    overrides = sim_overrides(
        vehicles=n_vehicles, base_port=base_port, host=host, gcs_port=gcs_port
    )
    spec = load_mission(example_path("paper.toml"), overrides)
    cfg = sim_config(spec, local_base_port=local_base_port)
    return replace(cfg, **fields) if fields else cfg
