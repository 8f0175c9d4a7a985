"""The EC planner: a(t) conditions, Phase I stays inside, phase switch, Phase II Lloyd, reproducibility."""

from __future__ import annotations

import numpy as np
import pytest

from ecfleet.coverage.cost import coverage_cost
from ecfleet.coverage.domain import Domain
from ecfleet.coverage.fields import GaussianBumps, paper_field
from ecfleet.coverage.grid import QuadratureGrid
from ecfleet.coverage.sampling import sample_uniform
from ecfleet.errors import ParameterError
from ecfleet.estimation.exact import ExactGP
from ecfleet.estimation.kernels import SquaredExponential
from ecfleet.missions.ec.activation import ACTIVATIONS, make_activation
from ecfleet.missions.ec.draws import truncated_normal
from ecfleet.missions.ec.planner import (
    GLOBAL_SIGNIFICANCE,
    SETTLED,
    SETTLED_AFTER,
    ECPlanner,
    PlannerConfig,
)


@pytest.mark.parametrize("name", ACTIVATIONS)
def test_activation_satisfies_the_four_conditions(name: str) -> None:
    lam = 2.5
    a = make_activation(name, lam, power=3.0)
    v = np.linspace(0.0, lam, 2001)
    values = np.array([a(x) for x in v])
    assert a(0.0) == 0.0
    assert a(lam) == pytest.approx(1.0)
    assert np.all(np.diff(values) > 0)  # strictly increasing, hence monotone
    assert np.max(np.abs(np.diff(values))) < 0.01  # continuous: no jumps on a fine sweep
    assert np.all((values >= 0) & (values <= 1))


def test_activation_rejects_unknown_shape() -> None:
    with pytest.raises(ParameterError, match="'activation' parameter of make_activation"):
        make_activation("cubic", 1.0)


def _setup(planner: str = "paper", side: float = 1.0, **options):
    # The paper's settings unless a test asks otherwise (the defaults are the info planner's:
    # global Phase II start, a(t) over the whole domain).
    options.setdefault("phase2_start", "local")
    options.setdefault("max_variance_over", "grid")
    domain = Domain.square(side)
    grid = QuadratureGrid.from_domain(domain, 0.05 * side)
    gp = ExactGP(SquaredExponential(1.0, 0.02 * side**2), 0.25, grid.points)
    options.setdefault("phase2_tolerance", 1e-3 * side)
    cfg = PlannerConfig(name=planner, step_mean=0.1 * side, step_std=0.05 * side, **options)
    return domain, grid, gp, ECPlanner(cfg, domain, grid, gp)


def _learning(grid: QuadratureGrid, rng: np.random.Generator, widest: float, **options):
    """An exact LearningGP on ``grid`` from the first guess lam 1, w 0.02, sigma^2 0.01."""
    from ecfleet.estimation.hyper import HyperBounds, Hyperparameters
    from ecfleet.estimation.learning import LearningGP

    first = Hyperparameters(variance=1.0, width=0.02, noise_variance=0.01, mean=0.0)
    bounds = HyperBounds((1e-3, 1e4), (1e-4, widest), (1e-6, 10.0))
    return LearningGP("exact", grid.points, first, bounds, rng, **options)


def test_truncated_normal_stays_in_bounds_and_matches_its_mean(rng: np.random.Generator) -> None:
    mean = np.full(20000, 0.3)
    std = np.full(20000, 0.2)
    s = truncated_normal(mean, std, 0.0, 2 * np.pi, rng)
    assert np.all((s >= 0) & (s <= 2 * np.pi))
    # mean of N(0.3, 0.2^2) truncated at 0: mu + sigma * phi(a)/(1 - Phi(a)), a = -1.5
    from scipy.stats import norm

    a = -0.3 / 0.2
    expected = 0.3 + 0.2 * norm.pdf(a) / (1 - norm.cdf(a))
    assert s.mean() == pytest.approx(expected, abs=0.01)


@pytest.mark.parametrize("planner", ["paper", "maxvar"])
def test_phase_one_never_leaves_the_domain(planner: str, rng: np.random.Generator) -> None:
    domain, grid, gp, pl = _setup(planner)
    field = paper_field()
    x = sample_uniform(domain, 8, rng)
    for _ in range(40):
        gp.update(x, field(x) + 0.5 * rng.standard_normal(8))
        plan = pl.plan(x, rng)
        assert np.all(domain.contains(plan.targets))
        # refused moves keep the agent where it was
        assert np.array_equal(plan.targets[plan.refused], x[plan.refused])
        x = plan.targets


def test_moves_leaving_the_domain_are_refused(rng: np.random.Generator) -> None:
    domain, grid, gp, _ = _setup()
    # every step is longer than the square
    cfg = PlannerConfig(name="paper", step_mean=5.0, step_std=0.1)
    pl = ECPlanner(cfg, domain, grid, gp)
    x = sample_uniform(domain, 8, rng)
    gp.update(x, np.ones(8))
    plan = pl.plan(x, rng)
    assert plan.refused.all()
    assert np.array_equal(plan.targets, x)


def test_phase_switch_then_lloyd_on_the_frozen_estimate(rng: np.random.Generator) -> None:
    domain, grid, gp, pl = _setup(phase2_density="frozen")
    field = paper_field()
    # Measure densely so the posterior variance is low everywhere: a(t) < threshold at once.
    gp.update(grid.points, field(grid.points) + 0.5 * rng.standard_normal(len(grid.points)))
    x = sample_uniform(domain, 8, rng)
    plan = pl.plan(x, rng)
    assert plan.phase == 2 and pl.switched_at == 1
    assert plan.a < 0.3
    np.testing.assert_allclose(plan.targets, plan.centroids)
    frozen = pl.density().copy()
    costs = [plan.estimated_cost]
    for _ in range(200):
        gp.update(plan.targets, field(plan.targets))  # new data must not move the Phase II density
        x = plan.targets
        plan = pl.plan(x, rng)
        costs.append(plan.estimated_cost)
        if plan.complete:
            break
    assert plan.complete
    np.testing.assert_array_equal(pl.density(), frozen)
    assert np.all(np.diff(costs) <= 1e-12)  # Lloyd never increases H


def test_live_phase_two_follows_the_updated_estimate(rng: np.random.Generator) -> None:
    domain, grid, gp, pl = _setup(phase2_density="live")
    gp.update(grid.points, paper_field()(grid.points) + 0.5 * rng.standard_normal(len(grid.points)))
    x = sample_uniform(domain, 8, rng)
    assert pl.plan(x, rng).phase == 2
    before = pl.density().copy()
    gp.update(x, paper_field()(x) + 5.0)  # biased readings must show up in the live density
    assert not np.array_equal(pl.density(), before)
    np.testing.assert_array_equal(pl.density(), np.maximum(gp.mean_, 0.0))


def test_direction_floor_spreads_directions(rng: np.random.Generator) -> None:
    """With a uniform floor every direction has positive probability (paper, Proposition 1)."""
    domain, grid, gp, _ = _setup()
    x = np.array([[0.5, 0.5]])
    gp.update(np.array([[0.45, 0.5]]), np.array([1.0]))  # the variance rises along +col0 at x
    angles = {}
    for floor in (0.0, 0.3):
        cfg = PlannerConfig(name="paper", step_mean=0.01, step_std=0.001, direction_floor=floor)
        planner = ECPlanner(cfg, domain, grid, gp)
        d = np.array([planner.plan(x, rng).targets[0] - x[0] for _ in range(1500)])
        angles[floor] = np.mod(np.arctan2(d[:, 1], d[:, 0]), 2 * np.pi)
    backwards = lambda a: np.mean(np.abs(a - np.pi) < 0.5)  # noqa: E731
    assert backwards(angles[0.0]) == 0.0
    assert (
        0.3 * (1.0 / (2 * np.pi)) * 0.5 < backwards(angles[0.3]) < 0.3 * (1.0 / (2 * np.pi)) * 2.0
    )


@pytest.mark.parametrize("planner", ["paper", "maxvar"])
def test_seeded_runs_reproduce_bit_for_bit(planner: str, seed: int) -> None:
    def run() -> np.ndarray:
        rng = np.random.default_rng(seed)
        domain, grid, gp, pl = _setup(planner)
        x = sample_uniform(domain, 8, rng)
        out = []
        for _ in range(15):
            gp.update(x, paper_field()(x) + 0.5 * rng.standard_normal(8))
            x = pl.plan(x, rng).targets
            out.append(x)
        return np.array(out)

    np.testing.assert_array_equal(run(), run())


def test_planner_config_validation() -> None:
    with pytest.raises(ParameterError, match="'threshold' parameter of PlannerConfig"):
        PlannerConfig(threshold=1.5)
    with pytest.raises(ParameterError, match="'name' parameter of PlannerConfig"):
        PlannerConfig(name="greedy")
    with pytest.raises(
        ParameterError, match="'step_std' parameter of PlannerConfig must be a float > 0"
    ):
        PlannerConfig(step_std=-1.0)


def _measured_everywhere(gp: ExactGP, grid: QuadratureGrid, rng: np.random.Generator) -> None:
    """Dense readings of the paper field: the posterior variance is low at once (Phase II at k = 1)."""
    gp.update(grid.points, paper_field()(grid.points) + 0.5 * rng.standard_normal(len(grid)))


def test_global_start_reassigns_once_inside_the_domain(rng: np.random.Generator) -> None:
    # The global start polishes its Lloyd runs to Phase II's tolerance: with the default 1e-3 a
    # last step under it can still move grid points between cells, and the next centroids by
    # more (2e-3 seen), so the centroidal check runs the polish to a fixed point.
    domain, grid, gp, pl = _setup(phase2_start="global", global_starts=12, phase2_tolerance=1e-9)
    _measured_everywhere(gp, grid, rng)
    x = sample_uniform(domain, 8, rng)
    plan = pl.plan(x, rng)
    assert plan.phase == 2 and plan.reassigned
    assert np.all(domain.contains(plan.targets))
    # The targets are a centroidal configuration of the Phase II density, which the global
    # start evaluates on the fine quadrature (the coverage map), not on the estimation grid.
    cmap = pl.coverage_map()
    assert len(cmap.grid) > len(grid)
    from ecfleet.coverage.voronoi import centroids

    np.testing.assert_allclose(
        centroids(cmap.grid, cmap.density, plan.targets), plan.targets, atol=1e-4
    )
    # The current positions are one of the starts: never worse than Lloyd from them.
    from ecfleet.missions.ec.phase2 import settle

    from_here = settle(cmap, domain, x, pl.config.phase2_tolerance)[0]
    assert coverage_cost(cmap.grid, cmap.density, plan.targets) <= coverage_cost(
        cmap.grid, cmap.density, from_here
    ) * (1 + 1e-9)
    reassigned = [plan.reassigned]
    for _ in range(30):
        plan = pl.plan(plan.targets, rng)
        reassigned.append(plan.reassigned)
        assert np.all(domain.contains(plan.targets))
    assert sum(reassigned) == 1


def test_global_assignment_is_the_cheapest_permutation(rng: np.random.Generator) -> None:
    from itertools import permutations

    from ecfleet.coverage.assignment import match_sites

    x, s = rng.random((6, 2)), rng.random((6, 2))
    perm = match_sites(x, s)
    assert sorted(perm.tolist()) == list(range(6))
    cost = lambda p: float(((x - s[list(p)]) ** 2).sum())  # noqa: E731
    assert cost(perm) <= min(cost(p) for p in permutations(range(6))) + 1e-12


def test_global_start_is_deterministic_for_a_seed(seed: int) -> None:
    def run() -> np.ndarray:
        rng = np.random.default_rng(seed)
        domain, grid, gp, pl = _setup(phase2_start="global", global_starts=8)
        _measured_everywhere(gp, grid, rng)
        return pl.plan(sample_uniform(domain, 8, rng), rng).targets

    np.testing.assert_array_equal(run(), run())


def test_global_start_is_not_worse_than_local_on_a_trap(rng: np.random.Generator) -> None:
    """All agents crowded on the weak bumps' diagonal: local Lloyd stays in a poor basin.

    The local start runs Lloyd on the estimation grid, the global start on the fine quadrature
    of the same estimate: both end configurations are scored on the latter, the finer of the two.
    """
    runs, positions = {}, {}
    for start in ("local", "global"):
        domain, grid, gp, pl = _setup(phase2_start=start, global_starts=16, significance=0.0)
        gp.update(grid.points, paper_field()(grid.points))  # noiseless: same estimate both times
        x = np.column_stack([np.linspace(0.7, 0.9, 8), np.linspace(0.1, 0.3, 8)])
        plan = pl.plan(x, np.random.default_rng(rng.integers(2**32)))
        for _ in range(300):
            if plan.complete:
                break
            x = plan.targets
            plan = pl.plan(x, rng)
        assert plan.complete
        positions[start] = x
    cmap = pl.coverage_map()  # the global planner's: significance 0, the estimate clipped at 0
    for start, x in positions.items():
        runs[start] = coverage_cost(cmap.grid, cmap.density, x)
    assert runs["global"] <= runs["local"] * (1 + 1e-9)


def test_significance_removes_noise_level_estimates(rng: np.random.Generator) -> None:
    domain, grid, gp, pl = _setup(phase2_start="global", global_starts=4)
    assert pl.significance == GLOBAL_SIGNIFICANCE
    gp.update(grid.points, 0.5 * rng.standard_normal(len(grid)))  # a zero field, noise only
    pl.plan(sample_uniform(domain, 8, rng), rng)
    assert pl.phase == 2
    share = np.mean(pl.density() > 0)
    clipped = np.mean(np.maximum(gp.mean_, 0.0) > 0)
    assert share < 0.5 * clipped


def test_noise_blobs_of_a_wide_domain_carry_no_mass_a_weak_bump_keeps_its_own(
    rng: np.random.Generator,
) -> None:
    """Some 50 noise blobs each exceed one sd by construction; only the real bump's region counts."""
    from scipy import ndimage

    from ecfleet.missions.ec.phase2 import coverage_map, fine_grid

    domain = Domain.square(1.0)
    grid = QuadratureGrid.from_domain(domain, 0.02)
    gp = ExactGP(SquaredExponential(1.0, 0.003), 0.25, grid.points)  # 25 x 25 length scales
    centre = np.array([0.7, 0.3])

    def bump(x: np.ndarray) -> np.ndarray:  # 1.5: three noise sd, six posterior sd
        return 1.5 * np.exp(-np.sum((x - centre) ** 2, axis=1) / 0.006)

    x = sample_uniform(domain, 1500, rng)
    gp.update(x, bump(x) + 0.5 * rng.standard_normal(len(x)))
    fine = fine_grid(domain, grid)
    cmap = coverage_map(gp, grid, fine, GLOBAL_SIGNIFICANCE)
    lattice = np.zeros(fine.shape, dtype=bool)
    lattice[fine.index[:, 0], fine.index[:, 1]] = cmap.density > 0
    labels, count = ndimage.label(lattice, structure=np.ones((3, 3), dtype=bool))
    assert count == 1
    at_centre = fine.index[np.argmin(np.linalg.norm(fine.points - centre, axis=1))]
    assert labels[at_centre[0], at_centre[1]] == 1
    kept = fine.integrate(cmap.density) / fine.integrate(bump(fine.points))
    assert kept > 0.5


def test_a_noise_shelf_joined_to_a_plume_carries_no_mass_weak_structure_keeps_its_own() -> None:
    """A shelf 1.5 sd high touching a plume's one-sd region would pass as part of it; tested
    on its own beyond the plume's flank, it is removed. A weak bump (5 sd) keeps its flank
    and a broad weak background that never reaches two sd keeps all of it."""
    from ecfleet.estimation.local import LocalGP
    from ecfleet.missions.ec.phase2 import significant_regions

    domain = Domain.from_vertices(
        np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 300.0], [0.0, 300.0]])
    )
    fine = QuadratureGrid.from_domain(domain, 1.0)
    north, east = fine.points[:, 0], fine.points[:, 1]
    width = 80.0  # l = 6.3 m
    # Mean and sd as arguments; the estimator only lends its kernel (no covariance: the bound).
    estimator = LocalGP(SquaredExponential(1.0, width), 0.25, fine.points)

    def bump(centre: list[float], amplitude: float, w: float) -> np.ndarray:
        return amplitude * np.exp(-np.sum((fine.points - centre) ** 2, axis=1) / w)

    plume = bump([50.0, 50.0], 20.0, width)
    weak = bump([50.0, 170.0], 1.0, 200.0)
    shelf = np.where((np.abs(north - 50.0) < 10.0) & (east > 60.0) & (east < 130.0), 0.3, 0.0)
    background = np.where(east > 230.0, 0.35, 0.0)
    sd = np.full(len(fine), 0.2)
    mean = plume + weak + shelf + background
    density = significant_regions(
        estimator, fine, fine, np.arange(len(fine)), mean, sd, GLOBAL_SIGNIFICANCE
    )
    from_plume = np.linalg.norm(fine.points - [50.0, 50.0], axis=1)
    flank = np.sqrt(width * np.log(20.0 / 0.1))  # where plume + shelf fall to two sd
    shelf_far = (shelf > 0) & (from_plume > flank + np.sqrt(width / 2.0) + 1.0)
    assert shelf_far.any() and not density[shelf_far].any()
    assert np.all(density[plume > 0.2] == mean[plume > 0.2])
    assert np.all(density[weak > 0.2] == mean[weak > 0.2])
    assert np.all(density[background > 0] == mean[background > 0])


def test_a_of_t_sees_the_boundary(rng: np.random.Generator) -> None:
    domain, grid, gp, pl = _setup(max_variance_over="domain")
    inner = grid.points[np.all((grid.points > 0.1) & (grid.points < 0.9), axis=1)]
    gp.update(inner, np.zeros(len(inner)))
    on_grid = ECPlanner(PlannerConfig(max_variance_over="grid"), domain, grid, gp).max_variance()
    assert on_grid == gp.variance_.max() < pl.max_variance()
    assert pl.max_variance() == pytest.approx(
        max(gp.variance_.max(), gp.predict(np.array([[0.0, 0.0], [1.0, 1.0]]))[1].max()), rel=0.2
    )


def test_the_switch_waits_for_a_learned_prior_to_settle(rng: np.random.Generator) -> None:
    """A fit that moves the prior far (an early over-smooth fit) holds Phase II back; a fixed
    prior never does; later, the latest fit's move decides."""

    domain = Domain.square(1.0)
    grid = QuadratureGrid.from_domain(domain, 0.05)
    exact = ExactGP(SquaredExponential(), 0.1, grid.points)
    assert ECPlanner(PlannerConfig(name="paper"), domain, grid, exact).prior_settled()
    gp = _learning(grid, rng, 10.0, first_fit=20)
    planner = ECPlanner(PlannerConfig(name="paper"), domain, grid, gp)
    assert not planner.prior_settled()  # the first guess, not fitted yet
    field = paper_field()
    x = sample_uniform(domain, 20, rng)
    gp.update(x, 30.0 * field(x))  # 30 x the first guess's scale: the variance moves far
    last = gp.history_[-1]
    assert last.fit is not None and last.after.variance > 1.25 * last.before.variance
    assert not planner.prior_settled()
    for _ in range(3):  # later fits on more readings of the same field
        x = sample_uniform(domain, 2 * gp.n_measurements_, rng)
        gp.update(x, 30.0 * field(x))
    last = gp.history_[-1]
    moves = [getattr(last.after, n) / getattr(last.before, n) for n in ("variance", "width")]
    fits = sum(r.fit is not None for r in gp.history_)
    within = all(1 / SETTLED <= r <= SETTLED for r in moves)
    assert planner.prior_settled() == (fits >= SETTLED_AFTER or within)


def test_a_variance_learned_under_a_given_width_is_capped_by_the_readings_spread(
    rng: np.random.Generator,
) -> None:
    """a(t)'s lam: a fixed prior variance as given, a variance learned with the width as fitted;
    one learned under a width given in the file at most the readings' variance less the noise
    (and at least the noise), so a fit inflated by a too-wide width cannot switch the fleet to
    Phase II early."""
    from ecfleet.estimation.hyper import HyperBounds, Hyperparameters
    from ecfleet.estimation.learning import LearningGP

    domain = Domain.square(1.0)
    grid = QuadratureGrid.from_domain(domain, 0.05)
    fixed = ExactGP(SquaredExponential(variance=50.0), 0.25, grid.points)
    fixed.update(sample_uniform(domain, 30, rng), rng.normal(0.0, 1.0, 30))
    assert ECPlanner(PlannerConfig(), domain, grid, fixed).variance_scale() == 50.0

    def learning(**fixed_values: float) -> LearningGP:
        prior = Hyperparameters(variance=50.0, width=0.02, noise_variance=0.25, mean=0.0)
        bounds = HyperBounds((1e-3, 1e4), (1e-4, 10.0), (1e-6, 10.0))
        # first_fit beyond the readings below: the prior stays the first guess, lam = 50
        return LearningGP(
            "exact", grid.points, prior, bounds, rng, fixed=fixed_values, first_fit=500
        )

    x = sample_uniform(domain, 200, rng)
    y = rng.normal(3.0, 2.0, 200)  # spread 4: a field far weaker than lam = 50 says
    spread = np.var(y, ddof=1)

    gp = learning(width=0.02)
    gp.update(x, y)
    planner = ECPlanner(PlannerConfig(), domain, grid, gp)
    assert gp.readings_variance_ == pytest.approx(spread, rel=1e-9)
    assert planner.variance_scale() == pytest.approx(spread - 0.25, rel=1e-9)
    assert planner.a_of_t(1.0) == pytest.approx(1.0 / (spread - 0.25))

    flat = learning(width=0.02)  # readings of pure noise: the scale is the noise variance
    flat.update(x, rng.normal(0.0, 0.1, 200))
    assert ECPlanner(PlannerConfig(), domain, grid, flat).variance_scale() == 0.25

    for kept in (learning(), learning(variance=50.0), learning(variance=50.0, width=0.02)):
        kept.update(x, y)  # learned with the width, or given: lam as it is
        assert ECPlanner(PlannerConfig(), domain, grid, kept).variance_scale() == 50.0


def test_an_asynchronous_formation_in_a_poor_basin_is_moved_before_it_is_final(
    rng: np.random.Generator,
) -> None:
    """The info planner settled in a poor Lloyd basin: its last search moves it, then it ends."""
    from ecfleet.missions.ec.phase2 import settle
    from ecfleet.missions.ec.planner import REPLACE_EVERY

    domain, grid, gp, pl = _setup(
        "info", phase2_start="global", global_starts=16, significance=0.0, max_speed=1.0
    )
    # Two narrow bumps far apart, the far one three times the mass: with seven vehicles on the
    # near one and one on the far one, no Lloyd step crosses the empty ground between them.
    field = GaussianBumps(
        centres=np.array([[0.2, 0.2], [0.8, 0.8]]),
        amplitudes=np.array([1.0, 3.0]),
        widths=np.array([0.01, 0.01]),
    )
    gp.update(grid.points, field(grid.points))  # noiseless: a fixed map
    cmap = pl.coverage_map()
    turn = 2.0 * np.pi * (np.arange(7) + rng.random()) / 7.0
    crowded = np.vstack([0.2 + 0.05 * np.column_stack([np.cos(turn), np.sin(turn)]), [[0.8, 0.8]]])
    trapped = crowded
    for _ in range(50):  # to a fixed point of Lloyd on the map, within Phase II's tolerance
        trapped, before = settle(cmap, domain, trapped, pl.config.phase2_tolerance)[0], trapped
        if np.max(np.linalg.norm(trapped - before, axis=1)) < pl.config.phase2_tolerance:
            break
    # In Phase II between two periodic searches, at rest on the trapped formation.
    pl.phase, pl.switched_at, pl.k = 2, 1, 2
    assert (pl.k + 1 - pl.switched_at) % REPLACE_EVERY != 0
    still = np.zeros_like(trapped)
    plan = pl.plan(trapped, rng, velocities=still, goals=trapped)
    assert plan.reassigned and not plan.complete
    cost = lambda x: coverage_cost(cmap.grid, cmap.density, x)  # noqa: E731
    assert cost(plan.targets) < cost(trapped) * (1.0 - 2e-3)
    # Flown there (and settled): the periodic and final searches may still find a better
    # basin (16 starts at the switch need not find the best), each by at least REPLACE_GAIN,
    # so the formation is final after a few rounds, never at a higher cost.
    x = settle(cmap, domain, plan.targets, pl.config.phase2_tolerance)[0]
    for _ in range(8 * REPLACE_EVERY):
        plan = pl.plan(x, rng, velocities=still, goals=x)
        if plan.complete:
            break
        assert cost(plan.targets) <= cost(x) * (1.0 + 1e-9)
        x = plan.targets
    assert plan.complete and cost(x) <= cost(trapped)


def test_phase_two_goals_go_to_the_vehicles_nearest_them_not_across_a_ring(
    rng: np.random.Generator,
) -> None:
    """A vehicle far outside a ring of settled neighbours, its goal the ring's centre: the
    neighbour beside the centre takes it and the newcomer takes the neighbour's place
    (separation cells would otherwise hold the newcomer outside the ring for good)."""
    from ecfleet.coverage.assignment import match_sites
    from ecfleet.missions.ec.phase2 import settle
    from ecfleet.missions.ec.planner import REPLACE_EVERY

    domain, grid, gp, pl = _setup(
        "info", phase2_start="global", global_starts=16, significance=0.0, max_speed=1.0
    )
    field = GaussianBumps(
        centres=np.array([[0.5, 0.5]]), amplitudes=np.array([1.0]), widths=np.array([0.02])
    )
    gp.update(grid.points, field(grid.points))  # noiseless: a fixed map
    cmap = pl.coverage_map()
    turn = 2.0 * np.pi * (np.arange(5) + rng.random()) / 5.0
    start = np.vstack([[[0.5, 0.5]], 0.5 + 0.12 * np.column_stack([np.cos(turn), np.sin(turn)])])
    formation = start
    for _ in range(100):  # the ring-and-centre fixed point of Lloyd on the map
        formation, before = (
            settle(cmap, domain, formation, pl.config.phase2_tolerance)[0],
            formation,
        )
        if np.max(np.linalg.norm(formation - before, axis=1)) < pl.config.phase2_tolerance:
            break
    centre, ring = formation[0], formation[1:]
    # The newcomer is out beyond ring vehicle 0, flying to the centre; the ring is settled.
    out = ring[0] + 2.5 * (ring[0] - centre)
    x = np.vstack([out[None], ring])
    goals = np.vstack([centre[None], ring])
    pl.phase, pl.switched_at, pl.k = 2, 1, 2
    assert (pl.k + 1 - pl.switched_at) % REPLACE_EVERY != 0
    plan = pl.plan(x, rng, velocities=np.zeros_like(x), goals=goals)
    # Vehicle 0 takes a place on the ring; a ring vehicle takes the centre.
    assert np.linalg.norm(plan.targets[0] - centre) > 0.5 * np.linalg.norm(ring[0] - centre)
    assert np.linalg.norm(plan.targets[1:] - centre, axis=1).min() < 5 * pl.config.phase2_tolerance
    np.testing.assert_array_equal(match_sites(x, plan.targets), np.arange(len(x)))


@pytest.mark.parametrize("planner", ["info", "maxvar"])
def test_a_formation_is_final_only_on_a_prior_fitted_to_the_readings_it_settled_on(
    planner: str, rng: np.random.Generator
) -> None:
    """Settled on a prior last fitted on 40 of 55 readings: the planner fits it again on all
    55 and settles on the new map before the formation is final; a prior fitted on the
    readings held is not fitted again."""
    from ecfleet.missions.ec.phase2 import settle

    domain = Domain.square(1.0)
    grid = QuadratureGrid.from_domain(domain, 0.05)
    gp = _learning(grid, rng, 1.0, first_fit=40, tolerance=0.0)  # any move is adopted
    cfg = PlannerConfig(
        name=planner,
        phase2_start="global",
        global_starts=8,
        significance=0.0,
        max_speed=1.0,
        phase2_tolerance=1e-3,
        step_mean=0.1,
        step_std=0.05,
    )
    pl = ECPlanner(cfg, domain, grid, gp)
    field = GaussianBumps(
        centres=np.array([[0.3, 0.6], [0.7, 0.3]]),
        amplitudes=np.array([2.0, 1.0]),
        widths=np.array([0.02, 0.05]),
    )
    first = sample_uniform(domain, 40, rng)
    gp.update(first, field(first) + 0.05 * rng.standard_normal(40))
    later = sample_uniform(domain, 15, rng)  # 55 readings: short of the next scheduled fit, 60
    gp.update(later, field(later) + 0.05 * rng.standard_normal(15))
    assert [r.readings for r in gp.history_] == [40]
    formation = sample_uniform(domain, 6, rng)
    for _ in range(200):  # to Lloyd's fixed point on the map of the prior fitted on 40
        formation, before = settle(pl.coverage_map(), domain, formation, 1e-3)[0], formation
        if np.max(np.linalg.norm(formation - before, axis=1)) < 1e-4:
            break
    pl.phase, pl.switched_at, pl.k = 2, 1, 2
    still = np.zeros_like(formation)
    plan = pl.plan(formation, rng, velocities=still, goals=formation)
    assert [r.readings for r in gp.history_] == [40, 55]
    assert gp.history_[-1].changed and not plan.complete
    x = plan.targets
    for _ in range(50):
        plan = pl.plan(x, rng, velocities=still, goals=x)
        if plan.complete:
            break
        x = plan.targets
    assert plan.complete and len(gp.history_) == 2
    # Final on the refitted map: Lloyd's fixed point there.
    settled = settle(pl.coverage_map(), domain, x, 1e-3)[0]
    assert np.max(np.linalg.norm(settled - x, axis=1)) < 1e-2
