"""Parsers of the mission file's tables other than [planner]: bounds checked, one-line errors."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import shapely

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.errors import GeometryError
from ecfleet.coverage.sampling import start_formation
from ecfleet.errors import ParameterError
from ecfleet.estimation.factory import ESTIMATORS
from ecfleet.fleet.mavlink.frames import Geodetic
from ecfleet.fleet.sim.config import AUTOPILOTS
from ecfleet.missions.files import limits as lim
from ecfleet.missions.files.area_file import load_area
from ecfleet.missions.files.battery import parse_battery
from ecfleet.missions.files.derived import DerivedDefaults, narrowest_width
from ecfleet.missions.files.geo_area import AreaFileError
from ecfleet.missions.files.specs import (
    LEARNABLE,
    SENSOR_RATE_HZ,
    Bump,
    EstimatorSpec,
    FlightSpec,
    LinkSpec,
    SensorSpec,
    SimSpec,
    TruthSpec,
    VehiclesSpec,
)
from ecfleet.missions.files.tables import Table, short

SAMPLING_MODES = ("arrival", "continuous")
#: The mission origin when [origin] gives none and the area is not drawn on a map (Padova).
DEFAULT_ORIGIN = (45.4064, 11.8768, 30.0)
END_ACTIONS = ("land", "hold", "rtl")


Ring = tuple[tuple[float, float], ...]


def extent_of(vertices: tuple[tuple[float, float], ...]) -> float:
    """Largest side of the domain's bounding box (the domain width used by the bounds)."""
    v = np.asarray(vertices)
    return float(np.ptp(v, axis=0).max())


@dataclass(frozen=True)
class Area:
    """The survey area and the mission frame it is given in ([domain] with [origin]).

    Attributes
    ----------
    origin : tuple of 3 floats
        Latitude, longitude (degrees) and altitude (m AMSL) of the mission frame's origin.
    vertices : tuple of (north, east)
        The outline, metres in the mission frame.
    holes : tuple of tuples of (north, east)
        The no-fly zones, metres in the mission frame.
    domain : Domain
        The validated area (outline and holes).
    """

    origin: tuple[float, float, float]
    vertices: Ring
    holes: tuple[Ring, ...]
    domain: Domain


def parse_domain(t: Table, origin: Table) -> Area:
    """The [domain] table, with [origin]: inline ``vertices`` and ``holes`` or an area ``file``.

    ``vertices`` and ``holes`` are ``[north, east]`` metres in the mission frame of
    [origin]. ``file`` names a GeoJSON or QGroundControl plan file (relative to the mission
    file) drawn in latitude and longitude (:func:`~ecfleet.missions.files.area_file.load_area`);
    it is converted to the mission frame of [origin], or of the outline's centroid when
    [origin] gives no latitude and longitude. Non-convex outlines and holes are accepted; the
    geometry is checked by :class:`~ecfleet.coverage.domain.Domain`.
    """
    t.unknown_keys({"vertices", "holes", "file"})
    if t.has("file"):
        for key in ("vertices", "holes"):
            if t.has(key):
                raise t.fail(
                    key,
                    "cannot be given with domain.file (the file holds the outline and the "
                    "holes); give one or the other",
                )
        path = t.path("file", what="a .geojson or .plan file")
        try:
            geo = load_area(path, lim.MAX_COORDINATE)
        except AreaFileError as exc:
            raise t.fail("file", exc.problem) from None
        place = parse_origin(origin, centre=geo.centroid)
        vertices, holes = geo.to_mission(Geodetic(*place))
        _check_counts(t, "file", vertices, holes)
        for ring in (vertices, *holes):
            far = max(max(abs(n), abs(e)) for n, e in ring)
            if far > lim.MAX_COORDINATE:
                raise t.fail(
                    "file",
                    f"reaches {far / 1000:.4g} km from the origin (at most "
                    f"{lim.MAX_COORDINATE / 1000:g} km); move [origin] nearer the area or drop "
                    "it to use the area's centroid",
                )
        width = narrowest_width(vertices)
        if width < lim.MIN_DRAWN_WIDTH:
            raise t.fail(
                "file",
                f"must enclose a non-zero area; the outline is {width:.3g} m wide (its "
                "vertices lie on one line)",
            )
        field = "file"
    else:
        pts = t.points(
            "vertices", min_count=3, max_count=lim.MAX_VERTICES, magnitude=lim.MAX_COORDINATE
        )
        assert pts is not None
        vertices = tuple((a, b) for a, b in pts)
        holes = _parse_holes(t)
        _check_counts(t, "holes", vertices, holes)
        place = parse_origin(origin)
        field = ""
    extent = extent_of(vertices)
    if extent < lim.MIN_EXTENT:
        raise t.fail(
            field or "vertices",
            f"must span at least {lim.MIN_EXTENT:g} m, the polygon spans {extent:g} m",
        )
    try:
        domain = Domain.from_vertices(np.asarray(vertices), holes=[np.asarray(h) for h in holes])
    except GeometryError as exc:
        raise t.fail(
            field or exc.parameter, f"must describe {exc.expected}, got {exc.got}"
        ) from None
    return Area(place, vertices, holes, domain)


def _parse_holes(t: Table) -> tuple[Ring, ...]:
    """``domain.holes``: a list of polygons, each a list of ``[north, east]`` pairs."""
    if not t.has("holes"):
        return ()
    raw = t.data["holes"]
    if not isinstance(raw, list):
        raise t.fail(
            "holes",
            f"must be a list of polygons, each a list of [north, east] pairs, got {short(raw)}",
        )
    if len(raw) > lim.MAX_HOLES:
        raise t.fail("holes", f"must have at most {lim.MAX_HOLES} holes, got {len(raw)}")
    holes = []
    for i, ring in enumerate(raw):
        key = f"holes[{i}]"  # a table of one key, so that its messages name domain.holes[i]
        pts = Table({key: ring}, t.source, t.name).points(
            key, min_count=3, max_count=lim.MAX_VERTICES, magnitude=lim.MAX_COORDINATE
        )
        assert pts is not None
        holes.append(tuple((a, b) for a, b in pts))
    return tuple(holes)


def _check_counts(t: Table, field: str, vertices: Ring, holes: tuple[Ring, ...]) -> None:
    """At most ``MAX_HOLES`` holes and ``MAX_VERTICES`` vertices over the outline and holes."""
    if len(holes) > lim.MAX_HOLES:
        raise t.fail(field, f"must have at most {lim.MAX_HOLES} holes, got {len(holes)}")
    total = len(vertices) + sum(len(h) for h in holes)
    if total > lim.MAX_VERTICES:
        raise t.fail(
            field,
            f"must have at most {lim.MAX_VERTICES} vertices over the outline and the holes, "
            f"got {total}",
        )


def parse_flight(t: Table, derived: DerivedDefaults) -> FlightSpec:
    t.unknown_keys({f for f in FlightSpec.__dataclass_fields__})
    d = FlightSpec()
    ceiling = t.number(
        "max_altitude",
        d.max_altitude,
        positive=True,
        maximum=lim.MAX_ALTITUDE,
        unit="m",
        why="the ceiling above the origin (120 m: EU open category, US Part 107)",
    )
    return FlightSpec(
        name=t.text("name", d.name),
        altitude=t.number(
            "altitude",
            d.altitude,
            positive=True,
            maximum=lim.MAX_ALTITUDE,
            unit="m",
            why="height above the origin",
        ),
        altitude_step=t.number(
            "altitude_step", d.altitude_step, minimum=0, maximum=lim.MAX_ALTITUDE_STEP, unit="m"
        ),
        max_altitude=ceiling,
        separation=t.number(
            "separation",
            d.separation,
            minimum=0.0,
            maximum=lim.MAX_SEPARATION,
            unit="m",
            why="smallest horizontal distance between two vehicles at one altitude; 0 = off",
        ),
        sampling=t.text("sampling", d.sampling, choices=SAMPLING_MODES),
        arrival_tolerance=t.number(
            "arrival_tolerance",
            min(derived["mission.arrival_tolerance"], lim.MAX_ARRIVAL_TOLERANCE),
            positive=True,
            maximum=lim.MAX_ARRIVAL_TOLERANCE,
            unit="m",
        ),
        step_timeout=t.number(
            "step_timeout",
            d.step_timeout,
            minimum=lim.STEP_TIMEOUT[0],
            maximum=lim.STEP_TIMEOUT[1],
            unit="s",
            why="time a vehicle gets to reach its next point",
        ),
        end_action=t.text("end_action", d.end_action, choices=END_ACTIONS),
        min_vehicles=t.integer("min_vehicles", d.min_vehicles, minimum=1, maximum=254),
        battery_reserve=t.number(
            "battery_reserve",
            d.battery_reserve,
            minimum=0.0,
            maximum=0.9,
            why="charge fraction at which the controller sends a vehicle home; 0 = never",
        ),
        upload_fence=t.boolean("upload_fence", d.upload_fence),
    )


def parse_origin(
    t: Table, centre: Callable[[float], tuple[float, float]] | None = None
) -> tuple[float, float, float]:
    """The [origin] table: latitude, longitude (degrees) and altitude (m AMSL).

    ``centre`` maps the altitude to the latitude and longitude used when the table gives
    neither (the centroid of an area drawn on a map); without it they default to
    :data:`DEFAULT_ORIGIN`'s.
    """
    t.unknown_keys({"latitude", "longitude", "altitude"})
    low, high = lim.ORIGIN_ALTITUDE
    lat0, lon0, alt0 = DEFAULT_ORIGIN
    altitude = t.number("altitude", alt0, minimum=low, maximum=high, unit="m AMSL")
    given = [key for key in ("latitude", "longitude") if t.has(key)]
    if centre is not None and len(given) == 1:
        missing = ({"latitude", "longitude"} - set(given)).pop()
        raise t.fail(
            missing,
            "is missing; give both origin.latitude and origin.longitude, or neither to put "
            "the origin at the centroid of domain.file's area",
        )
    if centre is not None and not given:
        lat0, lon0 = centre(altitude)
    return (
        t.number("latitude", lat0, minimum=-90, maximum=90, unit="deg"),
        t.number("longitude", lon0, minimum=-180, maximum=180, unit="deg"),
        altitude,
    )


def parse_vehicles(t: Table, domain: Domain, spacing: float) -> VehiclesSpec:
    """The [vehicles] table; without ``starts`` the fleet starts in :func:`start_formation`.

    ``domain`` is the survey area: start points must lie in it, outside its holes.

    ``spacing`` is the distance between default start points (a margin over the separation).
    ``starts = "random"`` draws uniform random start points for each run (the paper's choice).
    """
    t.unknown_keys({f for f in VehiclesSpec.__dataclass_fields__} - {"random_starts"})
    d = VehiclesSpec()
    count = t.integer("count", d.count, minimum=1, maximum=254)
    low, high = lim.PORTS
    base_port = t.integer("base_port", d.base_port, minimum=low, maximum=high - count + 1)
    ports = t.int_list("ports", count, minimum=low, maximum=high)
    system_ids = t.int_list("system_ids", count, minimum=1, maximum=254)
    random_starts = t.data.get("starts") == "random"
    starts = (
        None
        if random_starts
        else t.points("starts", required=False, max_count=254, magnitude=lim.MAX_COORDINATE)
    )
    if starts is None and not random_starts:
        try:
            formation = start_formation(domain, count, spacing)
        except ParameterError as exc:
            raise t.fail(
                "count",
                f"does not fit the domain with the start points {spacing:g} m apart "
                f"({exc.expected}); give vehicles.starts or a smaller mission.separation",
            ) from None
        starts = [[float(a), float(b)] for a, b in formation]
    elif starts is not None:
        if len(starts) != count:
            raise t.fail("starts", f"must have {count} points (one per vehicle), got {len(starts)}")
        seen: dict[tuple[float, float], int] = {}
        for i, (n, e) in enumerate(starts):
            if not domain.contains([n, e])[0]:
                holes = [shapely.Polygon(h) for h in domain.holes]
                hole = next((j for j, h in enumerate(holes) if h.covers(shapely.Point(n, e))), None)
                where = "outside the domain" if hole is None else f"in hole {hole} of the domain"
                raise t.fail(
                    f"starts[{i}]",
                    f"[{n:g}, {e:g}] lies {where}; move it inside domain.vertices, outside "
                    "the holes",
                )
            if (n, e) in seen:
                raise t.fail(
                    f"starts[{i}]",
                    f"[{n:g}, {e:g}] is also starts[{seen[n, e]}]; two vehicles cannot spawn "
                    "at one point",
                )
            seen[n, e] = i
    return VehiclesSpec(
        count=count,
        autopilots=parse_autopilots(t, count),
        host=t.host("host", d.host),
        base_port=base_port,
        ports=tuple(ports or ()),
        system_ids=tuple(system_ids or ()),
        starts=tuple((a, b) for a, b in starts) if starts else (),
        random_starts=random_starts,
    )


def parse_autopilots(t: Table, count: int) -> tuple[str, ...]:
    """``vehicles.autopilots``: one flavour for all (a string) or one per vehicle (a list)."""
    if not t.has("autopilots"):
        return ()
    value = t.data["autopilots"]
    names = ", ".join(f'"{a}"' for a in AUTOPILOTS)
    if isinstance(value, str):
        value = [value] * count
    elif not isinstance(value, list) or not all(isinstance(a, str) for a in value):
        raise t.fail("autopilots", f"must be one of {names} or a list of them, got {short(value)}")
    if len(value) != count:
        raise t.fail(
            "autopilots",
            f"must have {count} entries (one per vehicle) or be one string for all, "
            f"got {len(value)}",
        )
    bad = [a for a in value if a not in AUTOPILOTS]
    if bad:
        raise t.fail("autopilots", f"entries must be one of {names}, got {short(bad[0])}")
    return tuple(value)


def parse_estimator(t: Table, extent: float, derived: DerivedDefaults) -> EstimatorSpec:
    """The [estimator] table; the prior values the file leaves out are learned from the readings.

    ``learn`` (a list of names of :data:`LEARNABLE`) overrides that choice: a value given
    with its name in ``learn`` is a first guess, ``learn = []`` fixes every value.
    """
    t.unknown_keys({f for f in EstimatorSpec.__dataclass_fields__})
    d = EstimatorSpec(
        kernel_width=derived["estimator.kernel_width"], grid_step=derived["estimator.grid_step"]
    )
    learn = _learned(t)
    lam = t.number(
        "kernel_variance",
        d.kernel_variance,
        minimum=lim.KERNEL_VARIANCE[0],
        maximum=lim.KERNEL_VARIANCE[1],
        why="prior variance, field units squared",
    )
    step = t.number(
        "grid_step",
        d.grid_step,
        minimum=extent / lim.MAX_CELLS_ACROSS,
        maximum=extent / lim.MIN_CELLS_ACROSS,
        why=f"{lim.MIN_CELLS_ACROSS} to {lim.MAX_CELLS_ACROSS} cells across a domain "
        f"{extent:g} m wide",
    )
    k_low, k_high = lim.KERNEL_LENGTH
    return EstimatorSpec(
        kind=t.text("kind", d.kind, choices=ESTIMATORS),
        kernel_variance=lam,
        kernel_width=t.number(
            "kernel_width",
            d.kernel_width,
            minimum=(k_low * step) ** 2,
            maximum=(k_high * extent) ** 2,
            why=f"length scale sqrt(w) from grid_step/{1 / k_low:g} to {k_high:g}x the domain "
            "width",
        ),
        noise_variance=t.number(
            "noise_variance",
            d.noise_variance,
            minimum=lim.MIN_NOISE_RATIO * lam,
            maximum=lim.MAX_NOISE_VARIANCE,
            why=f"at least {lim.MIN_NOISE_RATIO:g} x kernel_variance keeps the GP solve stable",
        ),
        prior_mean=t.number(
            "prior_mean",
            d.prior_mean,
            minimum=-lim.MAX_AMPLITUDE,
            maximum=lim.MAX_AMPLITUDE,
            why="constant prior mean of the field, field units",
        ),
        grid_step=step,
        learn=learn,
    )


def _learned(t: Table) -> tuple[str, ...]:
    """``estimator.learn``, or the :data:`LEARNABLE` names the table does not give."""
    if "learn" not in t.data:
        return tuple(name for name in LEARNABLE if name not in t.data)
    raw = t.data["learn"]
    if not isinstance(raw, list) or any(name not in LEARNABLE for name in raw):
        raise t.fail(
            "learn", f"must be a list of names among {', '.join(LEARNABLE)}, got {short(raw)}"
        )
    return tuple(name for name in LEARNABLE if name in raw)


def parse_truth(t: Table, extent: float) -> TruthSpec:
    t.unknown_keys({"bumps", "noise_std", "sensor_rate_hz"})
    raw = t.data.get("bumps")
    if not isinstance(raw, list) or not raw:
        raise t.fail(
            "bumps", "must be a non-empty list of {centre = [n, e], amplitude, width} tables"
        )
    if len(raw) > lim.MAX_BUMPS:
        raise t.fail("bumps", f"must have at most {lim.MAX_BUMPS} bumps, got {len(raw)}")
    low, high = lim.BUMP_LENGTH
    bumps = []
    for i, b in enumerate(raw):
        bt = Table(b, t.source, f"{t.name}.bumps[{i}]")
        bt.unknown_keys({"centre", "amplitude", "width"})
        bumps.append(
            Bump(
                bt.pair("centre", magnitude=lim.MAX_COORDINATE),
                bt.number(
                    "amplitude",
                    positive=True,
                    maximum=lim.MAX_AMPLITUDE,
                    why="peak of a density, field units",
                ),
                bt.number(
                    "width",
                    minimum=(low * extent) ** 2,
                    maximum=(high * extent) ** 2,
                    unit="m^2",
                    why=f"sqrt(width) from {low:g} to {high:g}x the domain width",
                ),
            )
        )
    d = SENSOR_RATE_HZ
    return TruthSpec(
        bumps=tuple(bumps),
        noise_std=t.number("noise_std", 0.5, minimum=0, maximum=lim.MAX_NOISE_STD),
        sensor_rate_hz=t.number(
            "sensor_rate_hz",
            d,
            minimum=lim.SENSOR_RATE_HZ[0],
            maximum=lim.SENSOR_RATE_HZ[1],
            unit="Hz",
        ),
    )


def default_sensor_range(truth: TruthSpec | None, estimator: EstimatorSpec) -> tuple[float, float]:
    """The [sensor] range a mission gets when it names none.

    With [truth]: the field lies in [0, sum of amplitudes] (positive bumps), and a reading adds
    Gaussian noise, so the range is that interval widened by ``RANGE_NOISE_STDS`` noise
    standard deviations plus ``RANGE_PEAK_MARGIN`` of the peak. Without: ``RANGE_PRIOR_STDS``
    prior standard deviations of a reading, ``sqrt(kernel_variance + noise_variance)``, either
    side of 0 (the GP's prior mean).
    """
    if truth is not None:
        peak = sum(b.amplitude for b in truth.bumps)
        margin = lim.RANGE_NOISE_STDS * truth.noise_std + lim.RANGE_PEAK_MARGIN * peak
        return -margin, peak + margin
    spread = lim.RANGE_PRIOR_STDS * math.sqrt(estimator.kernel_variance + estimator.noise_variance)
    return -spread, spread


def parse_sensor(t: Table, truth: TruthSpec | None, estimator: EstimatorSpec) -> SensorSpec:
    """The [sensor] table: ``range = [min, max]``, finite, min < max, covering the [truth] field."""
    t.unknown_keys({"range"})
    if not t.has("range"):
        return SensorSpec(default_sensor_range(truth, estimator))
    value = t.data["range"]
    if not (
        isinstance(value, list)
        and len(value) == 2
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
    ):
        raise t.fail("range", f"must be [min, max], two numbers, got {short(value)}")
    low, high = (float(v) for v in value)
    if not all(math.isfinite(v) and abs(v) <= lim.MAX_READING for v in (low, high)):
        raise t.fail(
            "range",
            f"must be two finite numbers within +-{lim.MAX_READING:g}, got {short(value)}",
        )
    if not low < high:
        raise t.fail("range", f"must be [min, max] with min < max, got {short(value)}")
    if truth is not None:
        peak = sum(b.amplitude for b in truth.bumps)
        if low > 0.0 or high < peak:
            raise t.fail(
                "range",
                f"must cover the [truth] field's values, 0 to {peak:g} (the sum of the bump "
                f"amplitudes), got {short(value)}; widen it or drop it for the default",
            )
    return SensorSpec((low, high))


def parse_link(t: Table) -> LinkSpec:
    """The [link] table; a relative ``signing_key`` path is taken from the mission file's folder.

    The key file itself is read when the link opens (:meth:`LinkSpec.load_key`), so a mission
    logged with a key can be reviewed where the key is not.
    """
    t.unknown_keys({"signing_key", "position_rate_hz", "realtime_stream"})
    d = LinkSpec()
    rate = t.number("position_rate_hz", d.position_rate_hz, minimum=1.0, maximum=50.0, unit="Hz")
    realtime = t.boolean("realtime_stream", d.realtime_stream)
    if not t.has("signing_key"):
        return LinkSpec(position_rate_hz=rate, realtime_stream=realtime)
    path = t.path("signing_key", what="a key file")
    return LinkSpec(signing_key=str(path), position_rate_hz=rate, realtime_stream=realtime)


def parse_sim(t: Table, vehicles: VehiclesSpec) -> SimSpec:
    t.unknown_keys({f for f in SimSpec.__dataclass_fields__})
    d = SimSpec()
    vertical = lim.MAX_VERTICAL_SPEED

    def rate(key: str, maximum: float, unit: str) -> float:
        return t.number(key, getattr(d, key), positive=True, maximum=maximum, unit=unit)

    sim = SimSpec(
        max_speed=rate("max_speed", lim.MAX_SPEED, "m/s"),
        max_accel=rate("max_accel", lim.MAX_ACCEL, "m/s^2"),
        max_climb=rate("max_climb", vertical, "m/s"),
        max_descent=rate("max_descent", vertical, "m/s"),
        takeoff_altitude=rate("takeoff_altitude", lim.MAX_TAKEOFF_ALTITUDE, "m"),
        gcs_port=t.integer("gcs_port", d.gcs_port, minimum=0, maximum=lim.PORTS[1]),
        battery=parse_battery(t.table("battery"), vehicles.ids),
    )
    ports = list(vehicles.ports) or [vehicles.base_port + i for i in range(vehicles.count)]
    if 0 < sim.gcs_port < lim.PORTS[0] or sim.gcs_port in ports:
        raise t.fail(
            "gcs_port",
            f"must be 0 (off) or a free port in {lim.PORTS[0]}..{lim.PORTS[1]} other than the "
            f"vehicles' ports, got {sim.gcs_port}",
        )
    return sim
