"""SwitchingGP past its switch: a local estimator whose band fails is rebuilt with more noise."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from ecfleet.estimation import switching
from ecfleet.estimation.base import EstimationError, EstimationWarning
from ecfleet.estimation.kernels import SquaredExponential
from ecfleet.estimation.local import MIN_NOISE_RATIO, LocalGP
from ecfleet.estimation.switching import MAX_REBUILDS, NOISE_GROWTH, SwitchingGP

GRID = np.column_stack([np.repeat(np.linspace(0, 1, 6), 6), np.tile(np.linspace(0, 1, 6), 6)])


@pytest.mark.slow  # a 1 km survey
def test_learned_kernel_of_the_1km_survey_never_fails() -> None:
    # The 1 km survey example (200 vehicles, grid step 31.25 m, switch at 3162 readings) with
    # the prior of its failing rebuild: variance 88.06, noise 0.2437 (0.0028 x variance, floored
    # to 0.1 x), and a width it learns on the way (3e4 m^2 between its fits of 9.3e3 and
    # 5.9e4): d = 61 m, the square ~16 node cells across. Readings: 8000 in a block at the
    # centre, where the fleet starts, then 8000 over the square. At 0.1 x variance the band
    # loses positive definiteness at 15,600 readings (a posterior variance of -4.6e-2);
    # before the rebuilds the switch raised "The 'noise_variance' parameter of LocalGP must
    # be large enough for a stable factorisation". A fixed seed: this is that failure.
    lam, width, noise = 88.06, 3e4, 0.2437
    centres = (np.arange(32) + 0.5) * 31.25
    grid = np.column_stack([np.repeat(centres, 32), np.tile(centres, 32)])
    rng = np.random.default_rng(1)
    x = np.concatenate([rng.uniform(350, 650, (8000, 2)), rng.uniform(0, 1000, (8000, 2))])
    y = rng.normal(0.0, np.sqrt(lam), x.shape[0])
    est = SwitchingGP(SquaredExponential(lam, width), noise, grid, switch_at=3162)
    est.watch(grid[::37])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", EstimationWarning)
        est.update(x, y)  # one batch: switches at once, from every reading
    assert est.switched_after_ == 16000 and est.n_measurements_ == 16000
    assert isinstance(est.inner_, LocalGP)
    assert len([w for w in caught if issubclass(w.category, EstimationWarning)]) == est.rebuilds_
    assert est.noise_variance == pytest.approx(
        MIN_NOISE_RATIO * lam * NOISE_GROWTH**est.rebuilds_, rel=1e-12
    )
    for var in (est.variance_, est.watched_variance_):
        assert np.all((var >= 0.0) & (var <= lam))
    assert np.all(np.isfinite(est.mean_))
    # Still an estimate of these readings: surer where they are dense (the centre).
    centre = np.all(np.abs(grid - 500.0) < 150.0, axis=1)
    assert np.median(est.variance_[centre]) < np.median(est.variance_[~centre])


class _Fragile(LocalGP):
    """A LocalGP whose band "fails" while its noise is below ``SAFE x variance`` and it holds
    more than ``LIMIT`` readings (the failure of a dense band, on demand)."""

    SAFE = 0.35
    LIMIT = 45
    WATCH_FAILS = False

    def _check(self) -> None:
        if self.noise_variance < self.SAFE * self.kernel.variance and (
            self.n_measurements_ > self.LIMIT or self.WATCH_FAILS
        ):
            raise EstimationError(
                "noise_variance", "LocalGP", "large enough", f"{self.noise_variance:.3g}"
            )

    def update(self, points: NDArray[np.float64], values: NDArray[np.float64]) -> None:
        super().update(points, values)
        self._check()

    def watch(self, points: NDArray[np.float64]) -> None:
        super().watch(points)
        if self.n_measurements_ > 0:
            self._check()


def _readings(rng: np.random.Generator, n: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    x = rng.uniform(0, 1, (n, 2))
    return x, np.cos(3 * x[:, 1]) + rng.normal(0.0, 0.1, n)


def _same(est: SwitchingGP, noise: float, x: Any, y: Any, watched: Any) -> None:
    """``est`` holds the posterior of a LocalGP at ``noise`` built from every reading."""
    local = LocalGP(est.kernel, noise, GRID)
    local.watch(watched)
    local.update(x, y)
    np.testing.assert_allclose(est.mean_, local.mean_, rtol=0, atol=1e-12)
    np.testing.assert_allclose(est.variance_, local.variance_, rtol=0, atol=1e-12)
    np.testing.assert_allclose(est.watched_variance_, local.watched_variance_, rtol=0, atol=1e-12)


def test_a_failing_local_estimator_is_rebuilt_from_every_reading_with_doubled_noise(
    rng: np.random.Generator, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(switching, "LocalGP", _Fragile)
    kernel = SquaredExponential(2.0, 0.05)
    est = SwitchingGP(kernel, 0.02, GRID, switch_at=30)
    watched = rng.uniform(0, 1, (4, 2))
    est.watch(watched)
    x, y = _readings(rng, 60)
    for i in range(0, 40, 10):  # switches at 40 readings, at the floor (40 <= LIMIT)
        est.update(x[i : i + 10], y[i : i + 10])
    assert est.switched_after_ == 40 and est.rebuilds_ == 0
    assert est.noise_variance == MIN_NOISE_RATIO * kernel.variance
    # 50 readings: fails at 0.1 and 0.2 x variance, holds at 0.4.
    with pytest.warns(EstimationWarning, match="rebuilt from 50 readings") as caught:
        est.update(x[40:50], y[40:50])
    assert len(caught) == 2 and est.rebuilds_ == 2
    assert est.noise_variance == pytest.approx(0.4 * kernel.variance, rel=1e-12)
    _same(est, est.noise_variance, x[:50], y[:50], watched)
    # Later updates go on with the rebuilt estimator and its noise.
    est.update(x[50:], y[50:])
    assert est.rebuilds_ == 2 and est.n_measurements_ == 60
    _same(est, 0.4 * kernel.variance, x, y, watched)


def test_a_watch_that_fails_after_the_switch_rebuilds(
    rng: np.random.Generator, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(switching, "LocalGP", _Fragile)
    kernel = SquaredExponential(1.5, 0.05)
    est = SwitchingGP(kernel, 0.02, GRID, switch_at=10)
    x, y = _readings(rng, 20)
    est.update(x, y)
    assert est.switched_after_ == 20 and est.rebuilds_ == 0
    monkeypatch.setattr(_Fragile, "WATCH_FAILS", True)
    watched = rng.uniform(0, 1, (3, 2))
    with pytest.warns(EstimationWarning, match="rebuilt from 20 readings"):
        est.watch(watched)
    assert est.rebuilds_ == 2
    assert est.noise_variance == pytest.approx(0.4 * kernel.variance, rel=1e-12)
    _same(est, 0.4 * kernel.variance, x, y, watched)


def test_it_gives_up_after_the_most_rebuilds_in_a_row(
    rng: np.random.Generator, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(switching, "LocalGP", _Fragile)
    monkeypatch.setattr(_Fragile, "SAFE", np.inf)
    est = SwitchingGP(SquaredExponential(), 0.02, GRID, switch_at=5)
    x, y = _readings(rng, 50)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EstimationWarning)
        with pytest.raises(EstimationError, match="noise_variance"):
            est.update(x, y)
    assert est.rebuilds_ == MAX_REBUILDS and est.switched_after_ is None
