"""The bench's peers (bench/peers.py): survey geometry, flight, the GP-UCB schedule, Lloyd and determinism."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

import peers
import scenarios
import survey

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.errors import ConfigError
from ecfleet.missions.ec.reference import best_known
from ecfleet.missions.files.config import MissionSpec, parse_mission, truth_field
from ecfleet.missions.run.simulate import run_simulation

DOMAINS = {
    "square": [[0.0, 0.0], [100.0, 0.0], [100.0, 100.0], [0.0, 100.0]],
    "strip": [[0.0, 0.0], [20.0, 0.0], [20.0, 200.0], [0.0, 200.0]],
    "triangle": [[0.0, 0.0], [150.0, 0.0], [40.0, 130.0]],
    "pentagon": [[90.0, 0.0], [27.8, -85.6], [-72.8, -52.9], [-72.8, 52.9], [27.8, 85.6]],
}


def small_mission(**extra: object) -> MissionSpec:
    """A 60 m square, three vehicles, two bumps: every peer flies it in a few seconds."""
    data = {
        "domain": {"vertices": [[0.0, 0.0], [60.0, 0.0], [60.0, 60.0], [0.0, 60.0]]},
        "vehicles": {"count": 3},
        "truth": {
            "bumps": [
                {"centre": [15.0, 20.0], "amplitude": 10.0, "width": 150.0},
                {"centre": [45.0, 40.0], "amplitude": 5.0, "width": 200.0},
            ]
        },
    } | extra
    return parse_mission(data, "<test>")


def cross_offsets(tracks: list[np.ndarray]) -> tuple[int, np.ndarray]:
    """The axis the tracks run along and each track's coordinate across it."""
    along = int(np.argmax(np.abs(tracks[0][1] - tracks[0][0])))
    return along, np.array([t[0, 1 - along] for t in tracks])


@pytest.mark.parametrize("name", DOMAINS)
@pytest.mark.parametrize("spacing", [6.0, 12.5, 17.3])
def test_tracks_cover_the_domain_at_the_spacing_and_stay_inside(name: str, spacing: float) -> None:
    domain = Domain.from_vertices(np.array(DOMAINS[name]))
    tracks = survey.boustrophedon(domain, spacing)
    ends = np.concatenate(tracks)
    assert np.all(domain.distance_outside(ends) < 1e-9)  # convex: the segments are inside too
    along, offsets = cross_offsets(tracks)
    lo, hi = domain.bounds[:2], domain.bounds[2:]
    assert hi[along] - lo[along] >= hi[1 - along] - lo[1 - along]  # along the longer side
    np.testing.assert_allclose(np.diff(offsets), spacing)
    # Consecutive tracks run in opposite directions (one serpentine path).
    runs = np.array([np.sign(t[1, along] - t[0, along]) for t in tracks])
    assert np.all(runs[1:] == -runs[:-1])
    # Every point of the domain is within half a spacing across of a track, and near one.
    q = QuadratureGrid.from_domain(domain, spacing / 8.0).points
    assert np.abs(q[:, 1 - along, None] - offsets[None]).min(axis=1).max() <= spacing / 2 + 1e-9
    a, b = np.array([t[0] for t in tracks]), np.array([t[1] for t in tracks])
    f = np.clip(
        np.einsum("qtd,td->qt", q[:, None] - a[None], b - a) / np.sum((b - a) ** 2, axis=1), 0, 1
    )
    gap = np.linalg.norm(q[:, None] - (a[None] + f[..., None] * (b - a)[None]), axis=2).min(axis=1)
    assert gap.max() <= spacing


def test_the_paper_example_has_one_track_per_vehicle_12_5_m_apart() -> None:
    assert survey.track_spacing(200.0) == pytest.approx(12.5)
    tracks = survey.boustrophedon(Domain.square(100.0), 12.5)
    assert len(tracks) == 8
    np.testing.assert_allclose(cross_offsets(tracks)[1], 6.25 + 12.5 * np.arange(8))
    assert all(len(p) == 2 for p in survey.split_tracks(tracks, 8))


@pytest.mark.parametrize("name", DOMAINS)
@pytest.mark.parametrize("n", [1, 3, 8, 13, 32])
def test_pieces_are_contiguous_with_equal_track_length(name: str, n: int) -> None:
    tracks = survey.boustrophedon(Domain.from_vertices(np.array(DOMAINS[name])), 12.5)
    pieces = survey.split_tracks(tracks, n)
    assert len(pieces) == n
    total = sum(float(np.linalg.norm(t[1] - t[0])) for t in tracks)
    # Waypoints alternate track segments and connectors: (0, 1) track, (1, 2) connector, ...
    lengths = [
        sum(float(np.linalg.norm(p[k + 1] - p[k])) for k in range(0, len(p) - 1, 2)) for p in pieces
    ]
    np.testing.assert_allclose(lengths, total / n, rtol=1e-9)
    for before, after in zip(pieces[:-1], pieces[1:], strict=True):
        # The next piece starts where this one stopped, or at the next track's start.
        joined = np.allclose(before[-1], after[0]) or any(
            np.allclose(before[-1], t[1]) and np.allclose(after[0], u[0])
            for t, u in zip(tracks[:-1], tracks[1:], strict=True)
        )
        assert joined


def test_the_beta_schedule_decreases_to_zero_and_stays_there() -> None:
    betas = np.array([peers.ucb_beta(t) for t in range(200)])
    assert betas[0] == peers.BETA_START
    live = betas > 0.0
    k = int(np.argmin(live))  # the first zero
    assert k > 0 and not np.any(live[k:])
    assert np.all(np.diff(betas[:k]) < 0.0)
    assert betas[k - 1] >= peers.BETA_FLOOR > peers.BETA_START * peers.BETA_DECAY**k


@pytest.mark.parametrize("starts", ["line", "random"])
def test_true_field_lloyd_is_never_worse_than_its_start(seed: int, starts: str) -> None:
    extra = {"vehicles": {"count": 3, "starts": "random"}} if starts == "random" else {}
    spec = small_mission(**extra)
    for s in range(seed, seed + 3):
        result = peers.true_field_lloyd(spec, np.random.default_rng(s))
        assert spec.truth is not None
        ref = best_known(Domain.from_vertices(np.array(spec.vertices)), truth_field(spec.truth), 3)
        x0 = result.trace_positions[0]
        assert result.coverage_cost_ratio <= ref.cost_of(x0) / ref.cost * (1 + 1e-12)
        assert result.readings == 0 and result.completed


def readings_on_paths(result: peers.PeerResult, max_speed: float) -> None:
    """Each vehicle's readings are where that vehicle was, along a path it could fly."""
    log = result.log
    for i in range(result.final_positions.shape[0]):
        mine = log.vehicles == i
        points, times = log.points[mine], log.times[mine]
        assert np.all(np.diff(times) > 0.0)
        step = np.linalg.norm(np.diff(points, axis=0), axis=1)
        assert np.all(step <= max_speed * np.diff(times) + 1e-9)
        # At the recorded formations' times the reading is the vehicle's position itself.
        k = np.searchsorted(result.trace_times, times)
        k = np.minimum(k, len(result.trace_times) - 1)
        same = np.abs(result.trace_times[k] - times) < 1e-9
        assert same.any()
        np.testing.assert_allclose(points[same], result.trace_positions[k[same], i], atol=1e-12)


def route_offsets(result: peers.PeerResult, spec: MissionSpec) -> np.ndarray:
    """Each reading's distance (m) from its vehicle's planned route: start, then its waypoints."""
    domain = Domain.from_vertices(np.array(spec.vertices))
    x0 = result.trace_positions[0]
    routes = peers.lawnmower_routes(domain, x0, spec.estimator.kernel_width)
    log, out = result.log, np.zeros(result.log.points.shape[0])
    for i, route in enumerate(routes):
        path = np.concatenate([x0[i][None], route])
        a, b = path[:-1], path[1:]
        mine = log.vehicles == i
        q = log.points[mine]
        f = np.einsum("qsd,sd->qs", q[:, None] - a[None], b - a) / np.maximum(
            np.sum((b - a) ** 2, axis=1), 1e-12
        )
        near = a[None] + np.clip(f, 0.0, 1.0)[..., None] * (b - a)[None]
        out[mine] = np.linalg.norm(q[:, None] - near, axis=2).min(axis=1)
    return out


@pytest.mark.parametrize("separation", [0.0, 5.0])
def test_lawnmower_readings_lie_on_each_vehicles_route(seed: int, separation: float) -> None:
    spec = small_mission(mission={"separation": separation})
    result = peers.lawnmower(spec, np.random.default_rng(seed))
    readings_on_paths(result, spec.sim.max_speed)
    assert result.readings == result.log.points.shape[0] > 0
    # Off the route by the simulated vehicle's tracking error (it overshoots a stop at full
    # speed by ~0.6 m) and, with separation, by the buffered cells' avoidance in transit.
    assert route_offsets(result, spec).max() < 1.0 + separation / 2


@pytest.mark.slow
def test_gp_ucb_readings_lie_on_each_vehicles_path(seed: int) -> None:
    spec = small_mission()
    result = peers.gp_ucb(spec, np.random.default_rng(seed))
    readings_on_paths(result, spec.sim.max_speed)
    assert result.iterations_to_lloyd == 62  # the first iteration with beta_t = 0
    assert result.completed and result.iterations >= result.iterations_to_lloyd


@pytest.mark.parametrize(
    "method",
    [
        "true-lloyd",
        pytest.param("lawnmower", marks=pytest.mark.slow),
        pytest.param("gp-ucb", marks=pytest.mark.slow),
    ],
)
def test_peers_are_deterministic_for_a_seed(method: str, seed: int) -> None:
    spec = small_mission(vehicles={"count": 3, "starts": "random"})
    a, b = (peers.PEERS[method](spec, np.random.default_rng(seed)) for _ in range(2))
    assert a.as_dict() == b.as_dict()
    np.testing.assert_array_equal(a.log.values, b.log.values)
    np.testing.assert_array_equal(a.trace_positions, b.trace_positions)


def test_peers_start_where_the_product_starts(seed: int) -> None:
    spec = small_mission(vehicles={"count": 3, "starts": "random"}, planner={"max_iterations": 1})
    rounds: list[tuple[float, np.ndarray]] = []

    def trace(t: float, x: np.ndarray) -> None:
        rounds.append((t, x.copy()))

    run_simulation(spec, np.random.default_rng(seed), trace=trace, reference=None)
    assert len(rounds) == 1 and rounds[0][0] == 0.0
    for method in ("true-lloyd", "lawnmower"):  # GP-UCB's start: the slow tests above
        result = peers.PEERS[method](spec, np.random.default_rng(seed))
        np.testing.assert_array_equal(result.trace_positions[0], rounds[0][1])


def test_every_scenario_is_a_valid_minimal_mission() -> None:
    names = scenarios.scenario_names()
    for required in ("paper-n4", "paper-n8", "paper-n16", "paper-n32", "strip", "triangle"):
        assert required in names
    for name in names:
        spec = scenarios.mission(name)
        assert spec.truth is not None
        given = scenarios.SCENARIOS[name].get("estimator", {})
        assert set(given) <= {"kernel_width"}  # the kernel only where the scenario is about it


def test_a_denser_lawnmower_flies_more_tracks_for_longer_and_reads_more(seed: int) -> None:
    spec = small_mission()
    sparse, dense = (
        peers.peer(f"lawnmower@{s}")(spec, np.random.default_rng(seed)) for s in (2, 1)
    )
    operator = peers.peer("lawnmower")(spec, np.random.default_rng(seed))
    domain = Domain.from_vertices(np.array(spec.vertices))
    x0 = operator.trace_positions[0]
    w = spec.estimator.kernel_width
    counts = [
        sum(len(r) for r in peers.lawnmower_routes(domain, x0, w, s)) for s in (2.0, 1.25, 1.0)
    ]
    assert counts[0] < counts[1] <= counts[2]
    assert sparse.mission_time_s < operator.mission_time_s <= dense.mission_time_s
    assert sparse.distance_travelled < dense.distance_travelled
    assert sparse.readings < dense.readings


@pytest.mark.parametrize(
    "name", ["lawnmower@0", "lawnmower@-1", "lawnmower@x", "lawnmower@nan", "mower"]
)
def test_an_unknown_peer_or_spacing_is_refused_with_the_names_that_work(name: str) -> None:
    with pytest.raises(ConfigError, match=r"method .* use one of true-lloyd, gp-ucb, lawnmower"):
        peers.peer(name)


def test_the_lawnmowers_time_at_the_products_cost_is_its_quickest_survey_as_good() -> None:
    import time_to_coverage as ttc

    def row(method: str, seed: int, t: float, ratio: float) -> dict[str, object]:
        curve = [[0.0, 2.0], [t / 2, 1.1], [t, ratio]]
        return {
            "scenario": "s",
            "method": method,
            "seed": seed,
            "mission_time_s": t,
            "coverage_cost_ratio": ratio,
            "curve": curve,
        }

    rows = [
        row("product", 1, 40.0, 1.010),
        row("lawnmower", 1, 30.0, 1.020),  # quicker, worse
        row("lawnmower@0.75", 1, 50.0, 1.008),  # as good: the time at the product's cost
        row("lawnmower@0.5", 1, 70.0, 1.005),
        row("product", 2, 40.0, 1.001),
        row("lawnmower", 2, 30.0, 1.020),
        row("lawnmower@0.75", 2, 50.0, 1.008),  # no survey reaches 1.001 on seed 2
        row("product", 3, 40.0, 1.010),
        row("lawnmower", 3, 30.0, 1.009),  # the operator's survey already is as good
        row("lawnmower@0.75", 3, 50.0, 1.002),
    ]
    paired = ttc.against_lawnmower(rows, "s")
    assert paired["seeds"] == 3 and paired["lawnmower_reached"] == 2
    assert paired["lawnmower_at_product_ratio_s"] == 50.0  # median of 50, inf, 30
    rows = [r for r in rows if r["seed"] != 1]
    assert ttc.against_lawnmower(rows, "s")["lawnmower_at_product_ratio_s"] is None  # 30, inf
