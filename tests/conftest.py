"""Shared fixtures: a base seed that changes from run to run, so seeded tests must pass for any seed."""

from __future__ import annotations

import os
import secrets

import numpy as np
import pytest


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--seed",
        action="store",
        default=None,
        help="base seed for seeded tests (default: $ECFLEET_TEST_SEED, else a fresh random seed)",
    )


def pytest_configure(config: pytest.Config) -> None:
    value = config.getoption("--seed") or os.environ.get("ECFLEET_TEST_SEED")
    config.ecfleet_seed = int(value) if value is not None else secrets.randbelow(2**31)  # type: ignore[attr-defined]


def pytest_report_header(config: pytest.Config) -> str:
    seed = config.ecfleet_seed  # type: ignore[attr-defined]
    return f"ecfleet test seed: {seed} (reproduce with --seed {seed})"


@pytest.fixture
def seed(request: pytest.FixtureRequest) -> int:
    """Base seed of this run; printed in the header, set it with --seed to reproduce a failure."""
    return int(request.config.ecfleet_seed)  # type: ignore[attr-defined]


@pytest.fixture
def rng(seed: int) -> np.random.Generator:
    """A generator seeded from :func:`seed`."""
    return np.random.default_rng(seed)
