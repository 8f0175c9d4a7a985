"""The autopilot flavours of the simulated vehicle, by name: PX4 (the default) and ArduCopter."""

from __future__ import annotations

from ecfleet.fleet.sim.ardupilot_vehicle import ArduCopterVehicle
from ecfleet.fleet.sim.config import AUTOPILOTS
from ecfleet.fleet.sim.vehicle import Vehicle

__all__ = ["AUTOPILOTS", "vehicle_class"]

_CLASSES: dict[str, type[Vehicle]] = {"px4": Vehicle, "ardupilot": ArduCopterVehicle}
assert tuple(_CLASSES) == AUTOPILOTS  # the names the mission-file reader checks


def vehicle_class(autopilot: str) -> type[Vehicle]:
    """The vehicle class of flavour ``autopilot`` (a name of :data:`AUTOPILOTS`).

    Raises
    ------
    KeyError
        For a name that is not a flavour (the mission-file reader checks names first).
    """
    return _CLASSES[autopilot]
