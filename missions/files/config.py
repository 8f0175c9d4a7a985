"""Mission files: reading the TOML, validating every field with one-line errors, the built-in presets."""

from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ecfleet.coverage.fields import GaussianBumps
from ecfleet.errors import ConfigError, ParameterError
from ecfleet.missions.ec.activation import ACTIVATIONS
from ecfleet.missions.ec.motion import TRACKING_MARGIN
from ecfleet.missions.ec.planner import (
    GRADIENTS,
    PHASE2_DENSITIES,
    PHASE2_STARTS,
    PLANNERS,
    VARIANCE_MAXIMA,
    PlannerConfig,
)
from ecfleet.missions.files import limits as lim
from ecfleet.missions.files.budget import check_memory, resolve_kind
from ecfleet.missions.files.derived import DerivedDefaults, derive, explain
from ecfleet.missions.files.sections import (
    END_ACTIONS,
    SAMPLING_MODES,
    extent_of,
    parse_domain,
    parse_estimator,
    parse_flight,
    parse_link,
    parse_sensor,
    parse_sim,
    parse_truth,
    parse_vehicles,
)
from ecfleet.missions.files.specs import (
    Bump,
    EstimatorSpec,
    FlightSpec,
    MissionSpec,
    SimSpec,
    TruthSpec,
    VehiclesSpec,
)
from ecfleet.missions.files.tables import Table, short

__all__ = [
    "END_ACTIONS",
    "PRESETS",
    "SAMPLING_MODES",
    "Bump",
    "EstimatorSpec",
    "FlightSpec",
    "MissionSpec",
    "SimSpec",
    "TruthSpec",
    "VehiclesSpec",
    "check_memory",
    "load_mission",
    "paper_preset",
    "parse_mission",
    "preset_mission",
    "truth_field",
]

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
    "link",
    "source",
    "run",
    "sensor",
}


def load_mission(path: str | Path, overrides: dict[str, Any] | None = None) -> MissionSpec:
    """Read and validate a mission TOML file (UTF-8, an optional BOM, at most 1 MiB).

    Parameters
    ----------
    path : str or Path
    overrides : dict, optional
        Tables merged over the file's before validation (command-line options).

    Raises
    ------
    ConfigError
        One line naming the file, the field and the fix.
    """
    source = str(path)
    try:
        with open(path, "rb") as f:
            raw = f.read(lim.MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        raise ConfigError(source, "file", "does not exist; check the path") from None
    except OSError as exc:
        raise ConfigError(source, "file", f"cannot be read ({exc.strerror})") from None
    if len(raw) > lim.MAX_FILE_BYTES:
        raise ConfigError(
            source, "file", f"is larger than {lim.MAX_FILE_BYTES} bytes; is it a mission file?"
        )
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            source,
            "file",
            f"is not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start}); "
            "save it as UTF-8",
        ) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, "file", f"is not valid TOML ({exc})") from None
    except RecursionError:
        raise ConfigError(
            source, "file", "nests arrays or tables too deeply; a mission needs three levels"
        ) from None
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
    """Validate a mission dict (the TOML structure) and return a :class:`MissionSpec`.

    Every field is checked against the bounds of :mod:`ecfleet.missions.files.limits`, and the
    estimator's memory is estimated before anything is allocated (:func:`check_memory`).
    """
    root = Table(data, source, "")
    root.unknown_keys(_TOP)
    area = parse_domain(root.table("domain"), root.table("origin"))
    vertices = area.vertices
    extent = extent_of(vertices)
    derived = derive(vertices)
    flight = parse_flight(root.table("mission"), derived)
    spacing = _start_spacing(flight.separation, derived.scale)
    vehicles = parse_vehicles(root.table("vehicles"), area.domain, spacing)
    _check_ceiling(source, flight, vehicles.count)
    if flight.min_vehicles > vehicles.count:
        raise ConfigError(
            source,
            "mission.min_vehicles",
            f"must be <= vehicles.count ({vehicles.count}), got {flight.min_vehicles}",
        )
    estimator = parse_estimator(root.table("estimator"), extent, derived)
    sim = parse_sim(root.table("sim"), vehicles)
    planner_t = root.table("planner")
    planner = _parse_planner(planner_t, derived, estimator, sim)
    _check_planner_scale(planner_t, planner, extent)
    truth = parse_truth(root.table("truth"), extent) if "truth" in data else None
    log = root.table("log")
    log.unknown_keys({"estimate_interval", "fsync"})
    interval = log.integer("estimate_interval", 1, minimum=1, maximum=lim.MAX_LOG_INTERVAL)
    fsync = log.data.get("fsync", False)  # os.fsync after each log flush (power-loss durability)
    if not isinstance(fsync, bool):
        raise log.fail("fsync", f"must be true or false, got {short(fsync)}")
    spec = MissionSpec(
        source,
        flight,
        area.origin,
        vertices,
        vehicles,
        estimator,
        planner,
        truth,
        sim,
        {"estimate_interval": interval, "fsync": fsync},
        parse_link(root.table("link")),
        parse_sensor(root.table("sensor"), truth, estimator),
        holes=area.holes,
    )
    check_memory(spec)
    return replace(spec, notes=explain(data, derived, _notes(data, spec)))


def _notes(data: dict[str, Any], spec: MissionSpec) -> dict[str, str]:
    """How the values a user did not give were chosen, beyond the geometry-derived lengths."""
    notes: dict[str, str] = {}
    e = spec.estimator
    for name in e.learn:
        notes[f"estimator.{name}"] = (
            "learned from the readings (maximum marginal likelihood, refitted as they arrive); "
            f"first guess {getattr(e, name):.4g}"
        )
    if e.kind == "auto":
        notes["estimator.kind"] = f"auto chose {resolve_kind(spec)!r} for this grid and readings"
    vehicles = data.get("vehicles", {})
    if isinstance(vehicles, dict) and "starts" not in vehicles:
        notes["vehicles.starts"] = (
            f"{spec.vehicles.count} start points around the domain's centroid, "
            f"{_start_spacing(spec.flight.separation, _scale(spec)):.3g} m apart "
            f"({TRACKING_MARGIN:g} x mission.separation)"
        )
    planner = data.get("planner", {})
    if not (isinstance(planner, dict) and "name" in planner):
        notes["planner.name"] = f"{spec.planner.name!r}, the default"
    notes["planner.max_speed"] = f"{spec.planner.max_speed:g} m/s and max_accel "
    notes["planner.max_speed"] += f"{spec.planner.max_accel:g} m/s^2, from [sim]"
    return notes


def _scale(spec: MissionSpec) -> float:
    """``sqrt(area)`` of the mission's domain, m."""
    return derive(spec.vertices).scale


def _start_spacing(separation: float, scale: float) -> float:
    """Distance between default start points: the references' separation (L / 50 if off)."""
    return TRACKING_MARGIN * separation if separation > 0.0 else scale / 50.0


def _check_ceiling(source: str, flight: FlightSpec, count: int) -> None:
    """Every vehicle's altitude at or below ``mission.max_altitude`` (one line naming the fix)."""
    top = flight.altitude + (count - 1) * flight.altitude_step
    if top <= flight.max_altitude:
        return
    if flight.altitude_step > 0.0:
        raise ConfigError(
            source,
            "mission.altitude_step",
            f"puts the highest of {count} vehicles at {top:g} m (altitude + (count - 1) * "
            f"altitude_step), above mission.max_altitude = {flight.max_altitude:g} m; use "
            "altitude_step = 0 (one altitude, vehicles kept apart by mission.separation) or "
            "lower it",
        )
    raise ConfigError(
        source,
        "mission.altitude",
        f"must be <= mission.max_altitude = {flight.max_altitude:g} m, got {top:g} m",
    )


def _parse_planner(
    t: Table, derived: DerivedDefaults, estimator: EstimatorSpec, sim: SimSpec
) -> PlannerConfig:
    known = {f for f in PlannerConfig.__dataclass_fields__} | {"seed"}
    t.unknown_keys(known - {"length_scale", "max_speed", "max_accel"})
    d = PlannerConfig(
        step_mean=derived["planner.step_mean"],
        step_std=derived["planner.step_std"],
        horizon=derived["planner.horizon"],
        phase2_tolerance=derived["planner.phase2_tolerance"],
        length_scale=math.sqrt(estimator.kernel_width / 2.0),
        max_speed=sim.max_speed,
        max_accel=sim.max_accel,
    )
    kwargs: dict[str, Any] = dict(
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
        max_variance_over=t.text("max_variance_over", d.max_variance_over, choices=VARIANCE_MAXIMA),
        phase2_start=t.text("phase2_start", d.phase2_start, choices=PHASE2_STARTS),
        global_starts=t.integer(
            "global_starts", d.global_starts, minimum=1, maximum=lim.MAX_GLOBAL_STARTS
        ),
        # None (null in a logged config) selects the default of the Phase II start.
        significance=(
            None if t.data.get("significance") is None else t.number("significance", minimum=0.0)
        ),
        phase2_tolerance=t.number("phase2_tolerance", d.phase2_tolerance, positive=True),
        max_iterations=t.integer("max_iterations", d.max_iterations, minimum=1),
        horizon=t.number("horizon", d.horizon, positive=True),
        plan_period=t.number("plan_period", d.plan_period, positive=True, maximum=60.0, unit="s"),
        length_scale=d.length_scale,
        max_speed=d.max_speed,
        max_accel=d.max_accel,
    )
    try:
        return PlannerConfig(**kwargs)
    except ParameterError as exc:
        raise t.fail(exc.parameter, f"must be {exc.expected}, got {exc.got!r}") from None


def _check_planner_scale(t: Table, planner: PlannerConfig, extent: float) -> None:
    """Planner lengths no larger than the domain, and a bounded number of iterations."""
    for name in ("step_mean", "step_std", "phase2_tolerance", "horizon"):
        value = getattr(planner, name)
        if value > extent:
            raise t.fail(
                name,
                f"must be <= the domain width ({extent:g} m), got {value:g}; lengths are "
                "metres in the mission frame",
            )
    if planner.max_iterations > lim.MAX_ITERATIONS:
        raise t.fail(
            "max_iterations", f"must be <= {lim.MAX_ITERATIONS}, got {planner.max_iterations}"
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
        "mission": {
            "name": "paper",
            "altitude": 10.0,
            "altitude_step": 2.0,
            "sampling": "arrival",
            "separation": 0.0,
            "arrival_tolerance": 1e-3,
        },
        "domain": {"vertices": [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]},
        "vehicles": {"count": 8, "starts": "random"},
        "estimator": {
            "kind": "exact",
            "kernel_variance": 1.0,
            "kernel_width": 0.02,
            "noise_variance": 0.25,
            "grid_step": 0.05,
            "learn": [],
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
            "phase2_start": "local",
            "max_variance_over": "grid",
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
