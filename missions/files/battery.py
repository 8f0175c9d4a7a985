"""The [sim.battery] table of a mission file: the simulated packs, with bounds and one-line errors.

.. code-block:: toml

    [sim.battery]
    capacity_wh = 150.0   # usable energy of a full pack, Wh
    cells = 4             # cells in series
    hover_w = 350.0       # power drawn hovering, W
    speed_w = 8.0         # extra power per m/s of speed, W s/m
    charge = 1.0          # charge of every vehicle at boot, fraction
    [[sim.battery.per_vehicle]]
    vehicle = 3           # system id
    charge = 0.2          # this vehicle boots with 20 %
"""

from __future__ import annotations

from dataclasses import dataclass

from ecfleet.fleet.sim.battery import BatteryModel
from ecfleet.missions.files.tables import Table, short

__all__ = ["BatterySpec", "VehicleCharge", "parse_battery"]

MAX_CAPACITY_WH = 10_000.0  # a 10 kWh pack is far beyond any multirotor
MAX_CELLS = 14  # 14S, the largest common pack
MAX_POWER_W = 50_000.0  # W, hover of a heavy-lift octocopter is ~10 kW
MAX_SPEED_W = 5_000.0  # W per m/s
_MODEL = BatteryModel()


@dataclass(frozen=True)
class VehicleCharge:
    """One vehicle's charge at boot (a ``[[sim.battery.per_vehicle]]`` entry)."""

    vehicle: int
    charge: float


@dataclass(frozen=True)
class BatterySpec:
    """The [sim.battery] table (defaults: the simulator's :class:`BatteryModel`)."""

    capacity_wh: float = _MODEL.capacity_wh
    cells: int = _MODEL.cells
    hover_w: float = _MODEL.hover_w
    speed_w: float = _MODEL.speed_w
    charge: float = 1.0
    per_vehicle: tuple[VehicleCharge, ...] = ()

    @property
    def model(self) -> BatteryModel:
        """The simulator's battery model of this table."""
        return BatteryModel(self.capacity_wh, self.cells, self.hover_w, self.speed_w)

    def charge_of(self, vehicle: int) -> float:
        """Charge at boot of system id ``vehicle``."""
        return next((c.charge for c in self.per_vehicle if c.vehicle == vehicle), self.charge)


def _charge(t: Table, default: float | None) -> float:
    return t.number(
        "charge", default, minimum=0.0, maximum=1.0, why="fraction of a full pack at boot"
    )


def parse_battery(t: Table, vehicle_ids: list[int]) -> BatterySpec:
    """Validate [sim.battery]; ``vehicle_ids`` are the mission's system ids."""
    t.unknown_keys({f for f in BatterySpec.__dataclass_fields__})
    d = BatterySpec()
    raw = t.data.get("per_vehicle", [])
    if not isinstance(raw, (list, tuple)):  # a tuple: MissionSpec.to_dict() read back
        raise t.fail(
            "per_vehicle", f"must be a list of {{vehicle, charge}} tables, got {short(raw)}"
        )
    per_vehicle: list[VehicleCharge] = []
    for i, entry in enumerate(raw):
        et = Table(entry, t.source, f"{t.name}.per_vehicle[{i}]")
        et.unknown_keys({"vehicle", "charge"})
        vehicle = et.integer("vehicle", minimum=1, maximum=254)
        if vehicle not in vehicle_ids:
            raise et.fail(
                "vehicle", f"must be one of the mission's system ids {vehicle_ids}, got {vehicle}"
            )
        if any(c.vehicle == vehicle for c in per_vehicle):
            raise et.fail("vehicle", f"{vehicle} already has a charge; give each vehicle one entry")
        per_vehicle.append(VehicleCharge(vehicle, _charge(et, None)))
    return BatterySpec(
        capacity_wh=t.number(
            "capacity_wh", d.capacity_wh, positive=True, maximum=MAX_CAPACITY_WH, unit="Wh"
        ),
        cells=t.integer("cells", d.cells, minimum=1, maximum=MAX_CELLS),
        hover_w=t.number("hover_w", d.hover_w, positive=True, maximum=MAX_POWER_W, unit="W"),
        speed_w=t.number("speed_w", d.speed_w, minimum=0.0, maximum=MAX_SPEED_W, unit="W s/m"),
        charge=_charge(t, d.charge),
        per_vehicle=tuple(per_vehicle),
    )
