"""Hyper-parameter fits: recovery on fields from the prior, the likelihood, fixed values, bounds, edge cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from ecfleet.errors import ParameterError
from ecfleet.estimation.base import EstimationError
from ecfleet.estimation.hyper import (
    PARAMETERS,
    HyperBounds,
    Hyperparameters,
    bounds_for,
    fit_hyperparameters,
)
from ecfleet.estimation.kernels import SquaredExponential
from ecfleet.estimation.likelihood import MarginalLikelihood
from ecfleet.estimation.prior import sample_readings, track_points

TRUTH = Hyperparameters(variance=2.0, width=50.0, noise_variance=0.2, mean=3.0)  # length 5 m
SIDE = (100.0, 100.0)
EXTENT = math.hypot(*SIDE)


# Recovery settings (as bench/hyper.py): domain size, true prior, grid step; noise variances
# 0.1, 0.1, 0.01 and 0.25 times the variance. Each domain spans 20 length scales or more: a
# single draw on fewer holds too few independent patches for its variance and mean to be
# identifiable within 25 % (on 10 length scales a quarter to 40 % of the draws miss).
SETTINGS = {
    "A": ((100.0, 100.0), Hyperparameters(1.0, 50.0, 0.1, 0.0), 2.5),
    "B": ((300.0, 200.0), Hyperparameters(4.0, 200.0, 0.4, 10.0), 5.0),
    "C": ((1.0, 1.0), Hyperparameters(1.0, 0.005, 0.01, 2.0), 0.025),
    "D": ((300.0, 300.0), Hyperparameters(2.0, 200.0, 0.5, -3.0), 5.0),
}

# Fields per setting and way of reading. The criterion is a median over draws: with a
# probability p that one draw's error exceeds 25 %, the median of 25 fails when 13 or more do.
# Measured over 200 draws of every setting, way and parameter, p <= 0.175 (the variance of
# setting A along tracks; most are under 0.1), so one run of the 32 medians fails with a
# probability of about 1e-4 (3e-3 at the upper 95 % bounds of every p).
DRAWS = 25


def readings(rng: np.random.Generator, n: int = 200) -> tuple[np.ndarray, np.ndarray]:
    x = track_points(SIDE, n, rng)
    return x, sample_readings(TRUTH, x, rng)


def recovery_errors(seed: int, setting: str, how: str, draws: int) -> np.ndarray:
    """Errors (draws, 4) of the fits of ``draws`` fields from the setting's prior, 400 readings.

    Relative errors of variance, width and noise variance; the mean's in prior standard
    deviations (relative to the mean itself it would be undefined at a zero mean).
    """
    size, truth, step = SETTINGS[setting]
    out = []
    for d in range(draws):
        rng = np.random.default_rng([seed, ord(setting), int(how == "tracks"), d])
        if how == "tracks":  # 8 straight tracks across the domain, as a fleet flies them
            x = track_points(size, 400, rng)
        else:
            x = rng.uniform((0.0, 0.0), size, (400, 2))
        y = sample_readings(truth, x, rng)
        fit = fit_hyperparameters(x, y, bounds_for(math.hypot(*size), step, y), rng).hyper
        kernel = [getattr(fit, k) / getattr(truth, k) - 1.0 for k in PARAMETERS[:3]]
        out.append([*kernel, (fit.mean - truth.mean) / math.sqrt(truth.variance)])
    return np.abs(np.array(out))


@pytest.mark.slow
@pytest.mark.parametrize("how", ["tracks", "scattered"])
@pytest.mark.parametrize("setting", SETTINGS)
def test_recovery_on_fields_from_the_prior(seed: int, setting: str, how: str) -> None:
    median = np.median(recovery_errors(seed, setting, how, DRAWS), axis=0)
    assert dict(zip(PARAMETERS, median.tolist(), strict=True)) == {
        name: pytest.approx(0.0, abs=0.25) for name in PARAMETERS
    }


def test_recovery_smoke(seed: int) -> None:
    """The fast loop's check: 3 fields of setting A along tracks, median error within 50 %.

    No error above 0.46 in 200 measured draws, so two of three above 0.5 is far below 1e-4.
    """
    median = np.median(recovery_errors(seed, "A", "tracks", 3), axis=0)
    assert np.all(median <= 0.5), dict(zip(PARAMETERS, median.tolist(), strict=True))


@pytest.mark.parametrize("mean", [None, 2.5])
def test_likelihood_matches_the_normal_density_and_its_gradient(
    rng: np.random.Generator, mean: float | None
) -> None:
    x = rng.uniform(0.0, 10.0, (40, 2))
    y = rng.normal(3.0, 1.0, 40)
    lml = MarginalLikelihood(x, y)
    theta = np.log([1.3, 4.0, 0.2])
    result = lml(*np.exp(theta), mean)
    m = result.mean if mean is None else mean
    cov = SquaredExponential(1.3, 4.0)(x, x) + 0.2 * np.eye(40)
    assert result.value == pytest.approx(multivariate_normal(np.full(40, m), cov).logpdf(y))
    assert result.gradient is not None
    for j in range(3):
        e = np.zeros(3)
        e[j] = 1e-6
        up = lml(*np.exp(theta + e), mean, gradient=False).value
        down = lml(*np.exp(theta - e), mean, gradient=False).value
        assert result.gradient[j] == pytest.approx((up - down) / 2e-6, rel=1e-5, abs=1e-6)


def test_profiled_mean_is_the_gls_mean_and_maximises_the_likelihood(
    rng: np.random.Generator,
) -> None:
    x = rng.uniform(0.0, 10.0, (30, 2))
    y = rng.normal(-1.0, 2.0, 30)
    lml = MarginalLikelihood(x, y)
    result = lml(1.0, 3.0, 0.1, gradient=False)
    c = SquaredExponential(1.0, 3.0)(x, x) + 0.1 * np.eye(30)
    ones = np.ones(30)
    assert result.mean == pytest.approx(
        ones @ np.linalg.solve(c, y) / (ones @ np.linalg.solve(c, ones))
    )
    for shift in (-1e-3, 1e-3):
        assert lml(1.0, 3.0, 0.1, result.mean + shift, gradient=False).value < result.value


def test_fit_is_deterministic_for_a_seed_and_within_bounds(seed: int) -> None:
    x, y = readings(np.random.default_rng(seed), 500)
    bounds = bounds_for(EXTENT, 2.5, y)
    fits = [
        fit_hyperparameters(x, y, bounds, np.random.default_rng(seed), max_points=300)
        for _ in range(2)
    ]
    assert fits[0] == fits[1]
    assert fits[0].n_points == 300
    hyper = fits[0].hyper
    for name in ("variance", "width", "noise_variance"):
        low, high = getattr(bounds, name)
        assert low <= getattr(hyper, name) <= high


@pytest.mark.parametrize(
    "fixed",
    [
        {"variance": 1.7},
        {"width": 80.0},
        {"noise_variance": 0.3},
        {"mean": -2.0},
        {"width": 80.0, "mean": 0.0},
        {"variance": 1.7, "width": 80.0, "noise_variance": 0.3},
        {"variance": 1.7, "width": 80.0, "noise_variance": 0.3, "mean": 0.5},
    ],
)
def test_fixed_parameters_stay_exactly_fixed(
    rng: np.random.Generator, fixed: dict[str, float]
) -> None:
    x, y = readings(rng)
    # A fixed value may lie outside the bounds: they only apply to the fitted parameters.
    bounds = HyperBounds((0.5, 10.0), (20.0, 60.0), (0.01, 1.0))
    fit = fit_hyperparameters(x, y, bounds, rng, fixed=fixed)
    values = fit.hyper.as_dict()
    for name, value in fixed.items():
        assert values[name] == value
    assert not set(fit.at_bound) & set(fixed)
    alone = MarginalLikelihood(x, y)(
        fit.hyper.variance, fit.hyper.width, fit.hyper.noise_variance, fixed.get("mean")
    )
    assert alone.value == pytest.approx(fit.log_likelihood, abs=1e-9)
    if "mean" not in fixed:
        assert fit.hyper.mean == pytest.approx(alone.mean, abs=1e-12)  # the GLS mean


def test_a_bound_that_excludes_the_truth_holds_and_is_reported(rng: np.random.Generator) -> None:
    x, y = readings(rng, 300)
    # True width 50 m^2 and variance 2.0, both outside their boxes.
    bounds = HyperBounds(variance=(0.2, 1.0), width=(100.0, 400.0), noise_variance=(1e-3, 1.0))
    fit = fit_hyperparameters(x, y, bounds, rng)
    assert fit.hyper.variance == pytest.approx(1.0)
    assert fit.hyper.width == pytest.approx(100.0)
    assert {"variance", "width"} <= set(fit.at_bound)
    assert "noise_variance" not in fit.at_bound


def test_readings_without_structure_go_to_the_bounds() -> None:
    x = np.random.default_rng(0).uniform(0.0, 100.0, (50, 2))
    bounds = HyperBounds((0.1, 10.0), (10.0, 1000.0), (1e-4, 1.0))
    fit = fit_hyperparameters(x, np.full(50, 4.25), bounds, np.random.default_rng(1))
    assert fit.hyper.mean == pytest.approx(4.25, abs=1e-12)
    assert fit.hyper.variance == pytest.approx(0.1)
    assert fit.hyper.noise_variance == pytest.approx(1e-4)
    assert set(fit.at_bound) == {"variance", "width", "noise_variance"}


def test_evidence_separates_a_field_from_noise_alone(seed: int) -> None:
    rng = np.random.default_rng(seed)
    x, y = readings(rng, 300)
    noise = rng.normal(3.0, 0.5, 300)  # the same places, read by a sensor seeing no field
    field_fit = fit_hyperparameters(x, y, bounds_for(EXTENT, 2.5, y), rng)
    noise_fit = fit_hyperparameters(x, noise, bounds_for(EXTENT, 2.5, noise), rng)
    # A field of variance 2 over noise 0.2: hundreds of nats. Noise alone: about 0 (below 0
    # when the variance's lower bound keeps the fit from lam = 0); 2 x evidence is at most
    # chi-square with 2 degrees of freedom, above 24 nats with a probability of 6e-6.
    assert field_fit.evidence > 100.0
    assert noise_fit.evidence < 12.0
    fixed = fit_hyperparameters(
        x, noise, bounds_for(EXTENT, 2.5, noise), rng, fixed={"noise_variance": 0.25}
    )
    assert fixed.evidence < 12.0


def test_equal_readings_have_no_bounds() -> None:
    with pytest.raises(ParameterError, match="must be readings with a spread"):
        bounds_for(100.0, 5.0, np.full(10, 1.0))


def test_three_readings_and_duplicate_points_give_a_fit(rng: np.random.Generator) -> None:
    x = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    y = np.array([1.0, 2.0, 0.5])
    fit = fit_hyperparameters(x, y, bounds_for(20.0, 1.0, y), rng)
    assert fit.n_points == 3 and math.isfinite(fit.log_likelihood)
    # Every reading taken twice: the noise floor keeps K + sigma^2 I positive definite.
    xx, yy = readings(rng, 100)
    xx, yy = np.concatenate([xx, xx]), np.concatenate([yy, yy + rng.normal(0.0, 0.4, 100)])
    fit = fit_hyperparameters(xx, yy, bounds_for(EXTENT, 2.5, yy), rng)
    assert fit.hyper.noise_variance > 0.0 and math.isfinite(fit.log_likelihood)


def test_a_fixed_noise_too_small_for_duplicates_is_a_clear_error(rng: np.random.Generator) -> None:
    x = np.repeat(rng.uniform(0.0, 10.0, (5, 2)), 2, axis=0)
    y = rng.normal(0.0, 1.0, 10)
    bounds = HyperBounds((1.0, 10.0), (1.0, 10.0), (1e-3, 1.0))
    with pytest.raises(EstimationError, match="'noise_variance' parameter of MarginalLikelihood"):
        fit_hyperparameters(x, y, bounds, rng, fixed={"noise_variance": 1e-300})


def test_bounds_for_follows_the_grid_the_domain_and_the_spread() -> None:
    y = np.array([0.0, 1.0, 2.0, 3.0])  # sample variance 5/3
    b = bounds_for(300.0, 5.0, y)
    s2 = 5.0 / 3.0
    assert b.width == (50.0, 180000.0)  # length scales 5 m to 300 m
    assert b.variance == pytest.approx((1e-2 * s2, 1e2 * s2))
    assert b.noise_variance == pytest.approx((1e-6 * s2, 2.0 * s2))


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (
            lambda x, y, b, r: fit_hyperparameters(x[:2], y[:2], b, r),
            "The 'points' parameter of fit_hyperparameters must be at least 3 readings. "
            "Got '2 readings' instead.",
        ),
        (
            lambda x, y, b, r: fit_hyperparameters(x, y, b, r, fixed={"length": 1.0}),
            "The 'fixed' parameter of fit_hyperparameters must be keyed by 'variance', 'width', "
            "'noise_variance', 'mean'. Got 'length' instead.",
        ),
        (
            lambda x, y, b, r: fit_hyperparameters(x, y, b, r, fixed={"width": -1.0}),
            "The 'width' parameter of fit_hyperparameters must be a float > 0. Got -1.0 instead.",
        ),
        (
            lambda x, y, b, r: fit_hyperparameters(x, y, b, 7),
            "The 'rng' parameter of fit_hyperparameters must be a numpy.random.Generator. "
            "Got 7 instead.",
        ),
        (
            lambda x, y, b, r: fit_hyperparameters(x, y[:-1], b, r),
            "The 'values' parameter of fit_hyperparameters must be an array of shape (20,). "
            "Got 'shape (19,)' instead.",
        ),
    ],
)
def test_invalid_arguments_are_parameter_errors(
    rng: np.random.Generator,
    call,
    message: str,  # type: ignore[no-untyped-def]
) -> None:
    x, y = readings(rng, 20)
    with pytest.raises(ParameterError) as info:
        call(x, y, bounds_for(EXTENT, 2.5, y), rng)
    assert str(info.value) == message


def test_hyperparameters_and_bounds_validate() -> None:
    h = Hyperparameters(2.0, 8.0, 0.1)
    assert h.mean == 0.0 and h.length_scale == 2.0
    assert h.kernel == SquaredExponential(2.0, 8.0)
    assert tuple(h.as_dict()) == PARAMETERS
    with pytest.raises(ParameterError, match="'width' parameter of Hyperparameters"):
        Hyperparameters(1.0, 0.0, 0.1)
    with pytest.raises(ParameterError, match="'mean' parameter of Hyperparameters"):
        Hyperparameters(1.0, 1.0, 0.1, float("nan"))
    with pytest.raises(ParameterError, match="'variance' parameter of HyperBounds must be a pair"):
        HyperBounds((2.0, 1.0), (1.0, 2.0), (1.0, 2.0))


def test_a_start_outside_the_bounds_is_moved_in(rng: np.random.Generator) -> None:
    x, y = readings(rng, 150)
    bounds = HyperBounds((0.5, 10.0), (20.0, 200.0), (0.01, 1.0))
    far = Hyperparameters(1e6, 1e-6, 1e3, mean=1e9)  # a start only: its mean is not used
    fit = fit_hyperparameters(x, y, bounds, rng, initial=far, restarts=0)
    for name in ("variance", "width", "noise_variance"):
        low, high = getattr(bounds, name)
        assert low <= getattr(fit.hyper, name) <= high
    assert abs(fit.hyper.mean - TRUTH.mean) < 5.0 * math.sqrt(TRUTH.variance)
