"""Mission files: the TOML format, its validation with one-line errors, and the built-in presets."""

from __future__ import annotations

import copy
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import shapely

from ecfleet.coverage.fields import GaussianBumps
from ecfleet.coverage.validation import ConfigError, ParameterError
from ecfleet.estimation.factory import ESTIMATORS
from ecfleet.missions.activation import ACTIVATIONS
from ecfleet.missions.planner import GRADIENTS, PHASE2_DENSITIES, PLANNERS, PlannerConfig
from ecfleet.missions.tables import Table, short

SAMPLING_MODES = ("arrival", "continuous")
END_ACTIONS = ("land", "hold", "rtl")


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
    sensor_rate_hz: float = 5.0


@dataclass(frozen=True)
class EstimatorSpec:
    """The [estimator] table: GP kernel, noise and grid."""

    kind: str = "exact"
    kernel_variance: float = 1.0
    kernel_width: float = 0.02
    noise_variance: float = 0.25
    grid_step: float = 0.05


@dataclass(frozen=True)
class VehiclesSpec:
    """The [vehicles] table."""

    count: int = 8
    host: str = "127.0.0.1"
    base_port: int = 14540
    ports: tuple[int, ...] = ()
    system_ids: tuple[int, ...] = ()
    starts: tuple[tuple[float, float], ...] = ()


@dataclass(frozen=True)
class FlightSpec:
    """The [mission] table: flight and EC-loop settings."""

    name: str = "mission"
    altitude: float = 10.0
    altitude_step: float = 2.0
    sampling: str = "arrival"
    arrival_tolerance: float = 1.0
    step_timeout: float = 30.0
    end_action: str = "land"
    min_vehicles: int = 1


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
        Domain polygon, mission frame [north, east].
    planner : PlannerConfig
    sim : dict
        The [sim] table as given (validated by the simulator).
    log : dict
        The [log] table (``estimate_interval``).
    """

    source: str
    flight: FlightSpec
    origin: tuple[float, float, float]
    vertices: tuple[tuple[float, float], ...]
    vehicles: VehiclesSpec
    estimator: EstimatorSpec
    planner: PlannerConfig
    truth: TruthSpec | None
    sim: dict[str, Any] = field(default_factory=dict)
    log: dict[str, Any] = field(default_factory=dict)

    @property
    def vehicle_ids(self) -> list[int]:
        """System ids, default ``1 + i``."""
        return list(self.vehicles.system_ids) or [1 + i for i in range(self.vehicles.count)]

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
            "domain": {"vertices": [list(v) for v in self.vertices]},
            "vehicles": {k: v for k, v in asdict(self.vehicles).items() if k != "starts"}
            | {
                "ports": self.ports,
                "system_ids": self.vehicle_ids,
            }
            | ({"starts": [list(s) for s in self.vehicles.starts]} if self.vehicles.starts else {}),
            "estimator": asdict(self.estimator),
            "planner": asdict(self.planner),
            "sim": dict(self.sim),
            "log": dict(self.log),
            "source": self.source,
        }
        if truth is not None:
            out["truth"] = truth
        return out


# "run" records how a logged run was started (kind, seed); informational only.
_TOP = {
    "mission",
    "origin",
    "domain",
    "vehicles",
    "estimator",
    "planner",
    "truth",
    "sim",
    "log",
    "source",
    "run",
}


def load_mission(path: str | Path, overrides: dict[str, Any] | None = None) -> MissionSpec:
    """Read and validate a mission TOML file.

    Raises
    ------
    ConfigError
        One line naming the file, the field and the fix.
    """
    p = Path(path)
    source = str(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(source, "file", "does not exist; check the path") from None
    except OSError as exc:
        raise ConfigError(source, "file", f"cannot be read ({exc.strerror})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, "file", f"is not valid TOML ({exc})") from None
    return parse_mission(_merge(data, overrides or {}), source)


def _merge(base: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def parse_mission(data: dict[str, Any], source: str) -> MissionSpec:
    """Validate a mission dict (the TOML structure) and return a :class:`MissionSpec`."""
    root = Table(data, source, "")
    root.unknown_keys(_TOP)
    vertices = _parse_domain(root.table("domain"))
    flight = _parse_flight(root.table("mission"))
    origin_t = root.table("origin")
    origin_t.unknown_keys({"latitude", "longitude", "altitude"})
    origin = (
        origin_t.number("latitude", 45.4064, minimum=-90, maximum=90),
        origin_t.number("longitude", 11.8768, minimum=-180, maximum=180),
        origin_t.number("altitude", 30.0),
    )
    vehicles = _parse_vehicles(root.table("vehicles"), vertices)
    estimator = _parse_estimator(root.table("estimator"))
    planner = _parse_planner(root.table("planner"))
    truth = _parse_truth(root.table("truth")) if "truth" in data else None
    if flight.min_vehicles > vehicles.count:
        raise ConfigError(
            source,
            "mission.min_vehicles",
            f"must be <= vehicles.count ({vehicles.count}), got {flight.min_vehicles}",
        )
    sim = root.table("sim").data
    log = root.table("log")
    log.unknown_keys({"estimate_interval"})
    log_dict = {"estimate_interval": log.integer("estimate_interval", 1, minimum=1)}
    return MissionSpec(
        source, flight, origin, vertices, vehicles, estimator, planner, truth, dict(sim), log_dict
    )


def _parse_domain(t: Table) -> tuple[tuple[float, float], ...]:
    t.unknown_keys({"vertices"})
    pts = t.points("vertices", min_count=3)
    assert pts is not None
    poly = shapely.Polygon(pts)
    if not poly.is_valid:
        raise t.fail(
            "vertices",
            "must describe a simple polygon; the edges cross each other (self-intersecting)",
        )
    if poly.area <= 0:
        raise t.fail("vertices", "must enclose a non-zero area")
    hull = poly.convex_hull
    if abs(hull.area - poly.area) > 1e-9 * hull.area:
        raise t.fail(
            "vertices", "must describe a convex polygon (the EC algorithm assumes a convex domain)"
        )
    return tuple((a, b) for a, b in pts)


def _parse_flight(t: Table) -> FlightSpec:
    t.unknown_keys({f for f in FlightSpec.__dataclass_fields__})
    d = FlightSpec()
    return FlightSpec(
        name=t.text("name", d.name),
        altitude=t.number("altitude", d.altitude, positive=True),
        altitude_step=t.number("altitude_step", d.altitude_step, minimum=0),
        sampling=t.text("sampling", d.sampling, choices=SAMPLING_MODES),
        arrival_tolerance=t.number("arrival_tolerance", d.arrival_tolerance, positive=True),
        step_timeout=t.number("step_timeout", d.step_timeout, positive=True),
        end_action=t.text("end_action", d.end_action, choices=END_ACTIONS),
        min_vehicles=t.integer("min_vehicles", d.min_vehicles, minimum=1),
    )


def _parse_vehicles(t: Table, vertices: tuple[tuple[float, float], ...]) -> VehiclesSpec:
    t.unknown_keys({f for f in VehiclesSpec.__dataclass_fields__})
    count = t.integer("count", 8, minimum=1, maximum=254)
    base_port = t.integer("base_port", 14540, minimum=1, maximum=65535 - count)
    ports = t.int_list("ports", count, minimum=1, maximum=65535)
    system_ids = t.int_list("system_ids", count, minimum=1, maximum=254)
    starts = t.points("starts", required=False)
    if starts is not None:
        if len(starts) != count:
            raise t.fail("starts", f"must have {count} points (one per vehicle), got {len(starts)}")
        poly = shapely.Polygon(vertices)
        for i, (n, e) in enumerate(starts):
            if not poly.covers(shapely.Point(n, e)):
                raise t.fail(
                    f"starts[{i}]",
                    f"[{n:g}, {e:g}] lies outside the domain; move it inside domain.vertices",
                )
    return VehiclesSpec(
        count=count,
        host=t.text("host", "127.0.0.1"),
        base_port=base_port,
        ports=tuple(ports or ()),
        system_ids=tuple(system_ids or ()),
        starts=tuple((a, b) for a, b in starts) if starts else (),
    )


def _parse_estimator(t: Table) -> EstimatorSpec:
    t.unknown_keys({f for f in EstimatorSpec.__dataclass_fields__})
    d = EstimatorSpec()
    return EstimatorSpec(
        kind=t.text("kind", d.kind, choices=ESTIMATORS),
        kernel_variance=t.number("kernel_variance", d.kernel_variance, positive=True),
        kernel_width=t.number("kernel_width", d.kernel_width, positive=True),
        noise_variance=t.number("noise_variance", d.noise_variance, positive=True),
        grid_step=t.number("grid_step", d.grid_step, positive=True),
    )


def _parse_planner(t: Table) -> PlannerConfig:
    known = {f for f in PlannerConfig.__dataclass_fields__} | {"seed"}
    t.unknown_keys(known)
    d = PlannerConfig()
    kwargs = dict(
        name=t.text("name", d.name, choices=PLANNERS),
        activation=t.text("activation", d.activation, choices=ACTIVATIONS),
        activation_power=t.number("activation_power", d.activation_power, positive=True),
        threshold=t.number("threshold", d.threshold, positive=True, maximum=1.0),
        sigma_c2=t.number("sigma_c2", d.sigma_c2, positive=True),
        sigma_delta2=t.number("sigma_delta2", d.sigma_delta2, positive=True),
        step_mean=t.number("step_mean", d.step_mean, positive=True),
        step_std=t.number("step_std", d.step_std, positive=True),
        variance_gradient=t.text("variance_gradient", d.variance_gradient, choices=GRADIENTS),
        direction_floor=t.number("direction_floor", d.direction_floor, minimum=0.0, maximum=0.99),
        phase2_density=t.text("phase2_density", d.phase2_density, choices=PHASE2_DENSITIES),
        phase2_tolerance=t.number("phase2_tolerance", d.phase2_tolerance, positive=True),
        max_iterations=t.integer("max_iterations", d.max_iterations, minimum=1),
    )
    try:
        return PlannerConfig(**kwargs)
    except ParameterError as exc:
        raise t.fail(exc.parameter, f"must be {exc.expected}, got {exc.got!r}") from None


def _parse_truth(t: Table) -> TruthSpec:
    t.unknown_keys({"bumps", "noise_std", "sensor_rate_hz"})
    raw = t.data.get("bumps")
    if not isinstance(raw, list) or not raw:
        raise t.fail(
            "bumps", "must be a non-empty list of {centre = [n, e], amplitude, width} tables"
        )
    bumps = []
    for i, b in enumerate(raw):
        bt = Table(b, t.source, f"{t.name}.bumps[{i}]")
        bt.unknown_keys({"centre", "amplitude", "width"})
        c = b.get("centre")
        if not (
            isinstance(c, list)
            and len(c) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in c)
        ):
            raise bt.fail("centre", f"must be a [north, east] pair of numbers, got {short(c)}")
        bumps.append(
            Bump(
                (float(c[0]), float(c[1])),
                bt.number("amplitude"),
                bt.number("width", positive=True),
            )
        )
    return TruthSpec(
        bumps=tuple(bumps),
        noise_std=t.number("noise_std", 0.5, minimum=0),
        sensor_rate_hz=t.number("sensor_rate_hz", 5.0, positive=True),
    )


def truth_field(truth: TruthSpec) -> GaussianBumps:
    """The :class:`~ecfleet.coverage.fields.GaussianBumps` of a [truth] table."""
    return GaussianBumps(
        centres=np.array([b.centre for b in truth.bumps]),
        amplitudes=np.array([b.amplitude for b in truth.bumps]),
        widths=np.array([b.width for b in truth.bumps]),
    )


def paper_preset() -> dict[str, Any]:
    """The paper's experiment on the unit square, as a mission dict.

    N = 8, K = exp(-|x-x'|^2 / 0.02), grid step 0.05, sigma_C^2 = sigma_Delta^2 = 0.1,
    threshold 0.3, the four-Gaussian field. The paper does not state the noise variance:
    we use sigma^2 = 0.25 (sensor noise std 0.5). The step length rho is a positive
    truncated Gaussian with mean 0.1 and std 0.05 (a tenth of the side; also unstated).
    Three readings of the paper's text, see :class:`PlannerConfig`: the variance gradient
    is taken on the grid, the direction density has a 10 % uniform floor (densities
    bounded below, Proposition 1) and Phase II follows the live estimate (Algorithm EC).
    """
    return {
        "mission": {"name": "paper", "altitude": 10.0, "altitude_step": 2.0},
        "domain": {"vertices": [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]},
        "vehicles": {"count": 8},
        "estimator": {
            "kind": "exact",
            "kernel_variance": 1.0,
            "kernel_width": 0.02,
            "noise_variance": 0.25,
            "grid_step": 0.05,
        },
        "planner": {
            "name": "paper",
            "activation": "linear",
            "threshold": 0.3,
            "sigma_c2": 0.1,
            "sigma_delta2": 0.1,
            "step_mean": 0.1,
            "step_std": 0.05,
            "phase2_tolerance": 1e-3,
            "max_iterations": 600,
        },
        "truth": {
            "noise_std": 0.5,
            "sensor_rate_hz": 5.0,
            "bumps": [
                {"centre": [0.2, 0.2], "amplitude": 20.0, "width": 0.04},
                {"centre": [0.8, 0.8], "amplitude": 20.0, "width": 0.04},
                {"centre": [0.8, 0.2], "amplitude": 5.0, "width": 0.04},
                {"centre": [0.2, 0.8], "amplitude": 5.0, "width": 0.04},
            ],
        },
    }


PRESETS = {"paper": paper_preset}


def preset_mission(name: str, overrides: dict[str, Any] | None = None) -> MissionSpec:
    """A built-in preset (see :data:`PRESETS`) as a validated :class:`MissionSpec`."""
    if name not in PRESETS:
        raise ConfigError(
            f"<preset {name}>", "preset", f"is unknown; choose one of {', '.join(PRESETS)}"
        )
    return parse_mission(_merge(PRESETS[name](), overrides or {}), f"<preset {name}>")
