"""make_estimator: builds each kind, both satisfy the FieldEstimator contract, one-line errors."""

from __future__ import annotations

import numpy as np
import pytest

from ecfleet.coverage.validation import ParameterError
from ecfleet.estimation.base import FieldEstimator
from ecfleet.estimation.bounded import BoundedGP
from ecfleet.estimation.exact import ExactGP
from ecfleet.estimation.factory import ESTIMATORS, make_estimator
from ecfleet.estimation.kernels import SquaredExponential

GRID = np.column_stack([np.repeat(np.linspace(0, 1, 6), 6), np.tile(np.linspace(0, 1, 6), 6)])


@pytest.mark.parametrize("kind", ESTIMATORS)
def test_each_kind_is_a_field_estimator(kind: str, rng: np.random.Generator) -> None:
    est = make_estimator(kind, SquaredExponential(1.0, 0.05), 0.1, GRID)
    assert isinstance(est, FieldEstimator)
    assert isinstance(est, {"exact": ExactGP, "bounded": BoundedGP}[kind])
    x = rng.uniform(0, 1, (5, 2))
    est.update(x, np.sin(x[:, 0]))
    assert est.n_measurements_ == 5
    assert est.mean_.shape == est.variance_.shape == (36,)
    assert est.max_variance_ == est.variance_.max() < 1.0
    assert est.variance_gradient(x).shape == (5, 2)


def test_options_reach_the_estimator() -> None:
    est = make_estimator("bounded", SquaredExponential(), 0.1, GRID, inducing=GRID[::2])
    assert isinstance(est, BoundedGP) and est.inducing.shape == (18, 2)


def test_unknown_kind_message() -> None:
    with pytest.raises(ParameterError) as info:
        make_estimator("sparse", SquaredExponential(), 0.1, GRID)
    assert str(info.value) == (
        "The 'kind' parameter of make_estimator must be one of "
        "'exact', 'bounded'. Got 'sparse' instead."
    )
    assert info.value.exit_code == 2


def test_option_of_another_kind_is_rejected() -> None:
    with pytest.raises(ParameterError) as info:
        make_estimator("exact", SquaredExponential(), 0.1, GRID, inducing=GRID)
    assert str(info.value).startswith(
        "The 'inducing' parameter of make_estimator must be absent (options of 'exact': capacity)."
    )
