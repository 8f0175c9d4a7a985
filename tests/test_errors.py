"""One error root: bad input exits 2, a failure at run time exits 1, the mission's own stops 3 and 4."""

from __future__ import annotations

import subprocess
import sys

import pytest

from ecfleet.errors import ConfigError, EcfleetError, InputError, ParameterError, RunFailure
from ecfleet.estimation.base import EstimationError
from ecfleet.fleet.mavlink.clock import ScaledClock
from ecfleet.fleet.mavlink.errors import CommandRejected, LinkTimeout, PortInUse
from ecfleet.fleet.mavlink.signing import SigningKeyError
from ecfleet.logs.errors import LogFileError, LogInputError, LogUsageError
from ecfleet.missions.cli.exits import exit_code
from ecfleet.missions.run.ecworker import WorkerFailed
from ecfleet.missions.run.outcome import MissionAborted, VehiclesNotDown
from ecfleet.missions.run.runner import GeofenceViolation


@pytest.mark.parametrize(
    ("error", "code"),
    [
        (ParameterError("step", "Planner", "a float > 0", -1.0), 2),
        (ConfigError("m.toml", "domain.vertices", "must have at least 3 points, got 2"), 2),
        (PortInUse("127.0.0.1", 14540), 2),
        (SigningKeyError("key.bin", "is missing"), 2),
        (LogInputError("x.mcap", "no such file"), 2),
        (LogUsageError("no topic /x"), 2),
        (LogFileError("x.mcap", "truncated"), 1),
        (LinkTimeout("a heartbeat", 3.0, vehicle=2), 1),
        (CommandRejected(2, 400, 4), 1),
        (EstimationError("noise_variance", "ExactGP", "larger", "a variance of -1"), 1),
        (MissionAborted("too few vehicles left"), 1),
        (GeofenceViolation("target outside the area"), 3),
        (WorkerFailed("the EC worker died"), 3),
        (VehiclesNotDown([2], "land"), 4),
    ],
    ids=lambda v: type(v).__name__ if isinstance(v, BaseException) else str(v),
)
def test_every_error_class_has_its_exit_code(error: EcfleetError, code: int) -> None:
    assert isinstance(error, EcfleetError)
    assert isinstance(error, InputError) == (code == 2)
    assert isinstance(error, RunFailure) == (code != 2)
    assert exit_code(error) == code


def test_an_exception_of_no_ecfleet_class_has_no_exit_code_it_is_a_bug() -> None:
    assert exit_code(ValueError("plain")) is None
    assert exit_code(KeyError("k")) is None


def test_a_clock_speed_up_of_zero_is_bad_input_naming_the_parameter() -> None:
    with pytest.raises(ParameterError, match="'speedup' parameter of ScaledClock"):
        ScaledClock(0.0)


@pytest.mark.slow  # a subprocess
def test_python_dash_m_ecfleet_runs_the_command_line() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "ecfleet", "--help"], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("usage: ecfleet")
