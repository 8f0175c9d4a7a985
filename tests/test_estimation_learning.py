"""LearningGP: equals a fresh inner estimator with the learned prior, keeps its schedule and fixed values."""

from __future__ import annotations

import functools
import math
import warnings

import numpy as np
import pytest

from ecfleet.errors import ParameterError
from ecfleet.estimation.base import EstimationError, EstimationWarning, FieldEstimator
from ecfleet.estimation.factory import make_estimator
from ecfleet.estimation.hyper import HyperBounds, Hyperparameters, bounds_for
from ecfleet.estimation.learning import MIN_EVIDENCE, NOISE_FLOORS, LearningGP
from ecfleet.estimation.prior import sample_readings, track_points

SIDE = (80.0, 60.0)
STEP = 5.0
TRUTH = Hyperparameters(variance=2.0, width=200.0, noise_variance=0.5, mean=4.0)  # length 10 m
INITIAL = Hyperparameters(variance=1.0, width=400.0, noise_variance=1.0)
BOUNDS = functools.partial(bounds_for, math.hypot(*SIDE), STEP)
KINDS = ("exact", "bounded", "local")


def cell_grid() -> np.ndarray:
    north, east = np.meshgrid(
        np.arange(STEP / 2, SIDE[0], STEP), np.arange(STEP / 2, SIDE[1], STEP), indexing="ij"
    )
    return np.column_stack([north.ravel(), east.ravel()])


GRID = cell_grid()


def survey(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    x = track_points(SIDE, n, rng)
    x = x[rng.permutation(n)]  # readings arrive from every track at once, as from a fleet
    return x, sample_readings(TRUTH, x, rng)


def feed(est: LearningGP, x: np.ndarray, y: np.ndarray, batch: int = 8) -> None:
    for i in range(0, len(x), batch):
        est.update(x[i : i + batch], y[i : i + batch])


@pytest.mark.filterwarnings("ignore::ecfleet.estimation.base.EstimationWarning")  # noise floors
@pytest.mark.parametrize("kind", KINDS)
def test_equals_a_fresh_inner_estimator_with_the_learned_prior(seed: int, kind: str) -> None:
    rng = np.random.default_rng(seed)
    x, y = survey(rng, 240)
    # tolerance 0: every fit that moves a value rebuilds, so the last fit's values are in use.
    est = LearningGP(
        kind, GRID, INITIAL, BOUNDS, np.random.default_rng(seed), first_fit=40, tolerance=0.0
    )
    assert isinstance(est, FieldEstimator)
    watched = rng.uniform(0.0, 60.0, (6, 2))
    est.watch(watched)
    feed(est, x, y)
    assert est.n_measurements_ == 240
    assert [r.readings for r in est.history_] == [40, 64, 96, 144, 216]
    last = est.history_[-1]
    assert last.fit is not None and last.changed and est.hyper_ == last.fit.hyper == last.after
    hyper = est.hyper_
    floor = NOISE_FLOORS[kind] * hyper.variance
    assert est.kernel == hyper.kernel
    assert est.noise_variance == max(hyper.noise_variance, floor)
    assert last.noise_floored == (hyper.noise_variance < floor)
    fresh = make_estimator(kind, hyper.kernel, est.noise_variance, GRID)
    fresh.watch(watched)
    fresh.update(x, y - hyper.mean)
    np.testing.assert_allclose(est.mean_, fresh.mean_ + hyper.mean, rtol=0, atol=1e-8)
    np.testing.assert_allclose(est.variance_, fresh.variance_, rtol=0, atol=1e-8)
    np.testing.assert_allclose(est.watched_variance_, fresh.watched_variance_, rtol=0, atol=1e-8)
    assert est.max_variance_ == pytest.approx(fresh.max_variance_, abs=1e-8)
    points = rng.uniform(-5.0, 85.0, (30, 2))
    mean, var = est.predict(points)
    fresh_mean, fresh_var = fresh.predict(points)
    np.testing.assert_allclose(mean, fresh_mean + hyper.mean, rtol=0, atol=1e-8)
    np.testing.assert_allclose(var, fresh_var, rtol=0, atol=1e-8)
    np.testing.assert_allclose(est.predict_mean(points), mean, rtol=0, atol=1e-8)
    np.testing.assert_allclose(
        est.variance_gradient(points), fresh.variance_gradient(points), rtol=0, atol=1e-8
    )


@pytest.mark.filterwarnings("ignore::ecfleet.estimation.base.EstimationWarning")  # 20 readings
def test_prior_before_the_first_fit_is_the_initial_one(rng: np.random.Generator) -> None:
    initial = Hyperparameters(1.5, 300.0, 0.4, mean=2.0)
    est = LearningGP("exact", GRID, initial, BOUNDS, rng, first_fit=20)
    np.testing.assert_array_equal(est.mean_, 2.0)
    np.testing.assert_array_equal(est.variance_, 1.5)
    x, y = survey(rng, 19)
    est.update(x, y)
    assert est.history_ == () and est.hyper_ == initial and est.next_fit_ == 20
    fresh = make_estimator("exact", initial.kernel, 0.4, GRID)
    fresh.update(x, y - 2.0)
    np.testing.assert_allclose(est.mean_, fresh.mean_ + 2.0, rtol=0, atol=1e-12)
    est.update(x[:1], y[:1])
    assert len(est.history_) == 1 and est.next_fit_ == 30


def test_same_seed_same_estimate(seed: int) -> None:
    x, y = survey(np.random.default_rng(seed), 150)
    runs = []
    for _ in range(2):
        est = LearningGP("exact", GRID, INITIAL, BOUNDS, np.random.default_rng(seed), first_fit=30)
        feed(est, x, y)
        runs.append(est)
    assert runs[0].history_ == runs[1].history_
    np.testing.assert_array_equal(runs[0].mean_, runs[1].mean_)


def test_fixed_values_never_change(rng: np.random.Generator) -> None:
    fixed = {"width": 150.0, "mean": 3.0}
    est = LearningGP("exact", GRID, INITIAL, BOUNDS, rng, fixed=fixed, first_fit=30)
    assert est.hyper_.width == 150.0 and est.hyper_.mean == 3.0
    x, y = survey(rng, 120)
    feed(est, x, y)
    assert len(est.history_) >= 3
    for record in est.history_:
        assert record.fit is not None
        assert record.fit.hyper.width == 150.0 and record.after.mean == 3.0
        assert not {"width", "mean"} & set(record.changed)
    assert est.kernel.width == 150.0


def test_refit_on_request_restarts_the_schedule(rng: np.random.Generator) -> None:
    est = LearningGP("bounded", GRID, INITIAL, BOUNDS, rng, first_fit=100)
    with pytest.raises(ParameterError, match="'n_measurements_' parameter of LearningGP.refit"):
        est.refit()
    x, y = survey(rng, 60)
    feed(est, x, y)
    record = est.refit(np.random.default_rng(0))
    assert record.readings == 60 and est.history_ == (record,) and est.next_fit_ == 90
    assert record.after == est.hyper_
    assert record.fit is not None and record.fit.n_points == 60


def test_small_changes_do_not_rebuild(rng: np.random.Generator) -> None:
    est = LearningGP("exact", GRID, INITIAL, BOUNDS, rng, first_fit=30, tolerance=1e9)
    x, y = survey(rng, 100)
    feed(est, x, y)
    assert len(est.history_) == 3
    assert all(r.changed == () and r.after == INITIAL for r in est.history_)
    assert est.hyper_ == INITIAL


def test_readings_without_spread_skip_the_fit(rng: np.random.Generator) -> None:
    est = LearningGP("exact", GRID, INITIAL, BOUNDS, rng, first_fit=10)
    x, y = survey(rng, 40)
    est.update(x[:12], np.zeros(12))  # a gas sensor that has seen no plume yet
    (skipped,) = est.history_
    assert skipped.fit is None and skipped.changed == () and est.hyper_ == INITIAL
    est.update(x[12:], y[12:])
    assert est.history_[-1].fit is not None and est.n_measurements_ == 40


def test_a_field_that_reads_as_noise_keeps_the_width_in_use(rng: np.random.Generator) -> None:
    est = LearningGP("exact", GRID, INITIAL, BOUNDS, rng, first_fit=20, growth=1.2)
    x, y = survey(rng, 280)
    # A gas sensor over an empty part of the field: the sensor's noise about the mean.
    feed(est, x[:80], rng.normal(TRUTH.mean, math.sqrt(TRUTH.noise_variance), 80))
    noise_fits = list(est.history_)
    feed(est, x[80:], y[80:])  # then the field shows
    for r in est.history_:
        assert r.fit is not None
        if r.fit.evidence < MIN_EVIDENCE:  # the likelihood says nothing about the width
            assert r.after.width == r.before.width
        elif r.changed:
            assert r.after == r.fit.hyper
    # Seven fits on noise (20, 24, ..., 71 readings), each above the threshold with a
    # probability of about 1e-3 (the chi-square tail): all but one of them almost surely.
    assert sum(r.fit is not None and r.fit.evidence < MIN_EVIDENCE for r in noise_fits) >= 6
    last = est.history_[-1]
    assert last.fit is not None and last.fit.evidence >= MIN_EVIDENCE  # 200 readings of a field
    assert est.hyper_.width == last.after.width != INITIAL.width


def test_local_noise_floor_is_applied_with_a_warning(rng: np.random.Generator) -> None:
    # Noise at 1 % of the variance: below the local band's stability limit.
    x = track_points(SIDE, 150, rng)
    y = sample_readings(Hyperparameters(2.0, 200.0, 0.02), x, rng)
    bounds = HyperBounds((0.5, 8.0), (100.0, 800.0), (1e-3, 1e-2))
    est = LearningGP("local", GRID, INITIAL, bounds, rng, first_fit=100)
    with pytest.warns(EstimationWarning, match="below the local estimator's floor"):
        feed(est, x, y, batch=150)
    (record,) = est.history_
    assert record.noise_floored and record.fit is not None
    assert est.hyper_.noise_variance <= 1e-2
    assert est.noise_variance == pytest.approx(NOISE_FLOORS["local"] * est.hyper_.variance)


def test_a_failed_fit_still_absorbs_the_readings(rng: np.random.Generator) -> None:
    x = np.repeat(rng.uniform(0.0, 60.0, (10, 2)), 2, axis=0)
    y = rng.normal(0.0, 1.0, 20)
    bounds = HyperBounds((1.0, 10.0), (100.0, 400.0), (1e-3, 1.0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EstimationWarning)  # the inner estimator's noise floor
        est = LearningGP(
            "exact", GRID, INITIAL, bounds, rng, fixed={"noise_variance": 1e-300}, first_fit=20
        )
        with pytest.raises(EstimationError, match="'noise_variance' parameter of Marginal"):
            est.update(x, y)
    assert est.n_measurements_ == 20 and est.inner_.n_measurements_ == 20


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"first_fit": 2}, "The 'first_fit' parameter of LearningGP must be an int >= 3."),
        ({"growth": 1.0}, "The 'growth' parameter of LearningGP must be a float > 1."),
        ({"tolerance": -0.1}, "The 'tolerance' parameter of LearningGP must be a float >= 0."),
        ({"fixed": {"lam": 1.0}}, "The 'fixed' parameter of LearningGP must be keyed by"),
        ({"inducing": GRID}, "The 'inducing' parameter of make_estimator must be absent"),
    ],
)
def test_invalid_arguments(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ParameterError) as info:
        LearningGP("exact", GRID, INITIAL, BOUNDS, np.random.default_rng(0), **kwargs)  # type: ignore[arg-type]
    assert str(info.value).startswith(message)
