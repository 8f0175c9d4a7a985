"""Shared fixtures: a base seed that changes from run to run, so seeded tests must pass for any seed.

Under pytest-xdist (`pytest -n auto`) every worker process uses the same seed.
"""

from __future__ import annotations

import os

# As the ecfleet command does (missions/cli): single-threaded BLAS, set before numpy loads. On a
# shared 2-core machine OpenBLAS threads that wait for descheduled siblings make small factorisations
# 10-50x slower and their timing erratic.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import secrets
import signal
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

# The shared helpers live in tests/support/ and are imported as `support`. Under
# --import-mode=importlib (pyproject) pytest puts no test folder on sys.path, and tests/ is no
# package (an `import tests.support` would depend on the working directory being on sys.path and on
# no installed distribution shipping a top-level `tests`). So this conftest, which pytest loads
# before it collects any test module here however it is started (any working directory, `pytest`
# or `python -m pytest`, one file or all), puts tests/ first on sys.path: `support` then always
# resolves to this folder, never to an installed module of that name.
_TESTS = str(Path(__file__).resolve().parent)
if _TESTS not in sys.path:
    sys.path.insert(0, _TESTS)


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--seed",
        action="store",
        default=None,
        help="base seed for seeded tests (default: $ECFLEET_TEST_SEED, else a fresh random seed)",
    )


def pytest_configure(config: pytest.Config) -> None:
    # As in a terminal: Python's own Ctrl-C handler, SIGINT not blocked. A run started in the
    # background (`cmd &` in a script, nohup, some CI runners) inherits SIGINT ignored, and so do
    # pytest-xdist's workers, which the tests of Ctrl-C handling would take for a leak of theirs.
    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    workerinput = getattr(config, "workerinput", None)  # a pytest-xdist worker: the run's seed
    if workerinput is not None and "ecfleet_seed" in workerinput:
        config.ecfleet_seed = int(workerinput["ecfleet_seed"])  # type: ignore[attr-defined]
        return
    value = config.getoption("--seed") or os.environ.get("ECFLEET_TEST_SEED")
    config.ecfleet_seed = int(value) if value is not None else secrets.randbelow(2**31)  # type: ignore[attr-defined]


@pytest.hookimpl(optionalhook=True)
def pytest_configure_node(node: Any) -> None:
    """pytest-xdist: every worker uses the seed the header prints, so --seed reproduces a failure."""
    node.workerinput["ecfleet_seed"] = node.config.ecfleet_seed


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
