"""The fleet link's configuration for a simulator configuration."""

from __future__ import annotations

from typing import Any

from ecfleet.fleet.gcs.link import FleetConfig, VehicleEndpoint
from ecfleet.fleet.sim.config import SimConfig


def endpoints(cfg: SimConfig) -> tuple[VehicleEndpoint, ...]:
    """One endpoint per simulated vehicle, at the host and port the simulator serves it on.

    Parameters
    ----------
    cfg : SimConfig
        The simulator's configuration.

    Returns
    -------
    tuple of VehicleEndpoint
        In the configuration's vehicle order.
    """
    return tuple(VehicleEndpoint(v.system_id, cfg.host, v.port) for v in cfg.vehicles)


def fleet_config(cfg: SimConfig, **kwargs: Any) -> FleetConfig:
    """A fleet link that talks to every vehicle of ``cfg``, in ``cfg``'s mission frame.

    Parameters
    ----------
    cfg : SimConfig
        The simulator's configuration: vehicles, host and ports, origin.
    **kwargs
        Further :class:`~ecfleet.fleet.gcs.link.FleetConfig` fields (timeouts, retries, key, ...).

    Returns
    -------
    FleetConfig
    """
    return FleetConfig(endpoints(cfg), cfg.origin, **kwargs)
