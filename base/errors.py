"""The error root of every package: bad input (exit 2 at the command line) versus a failure at run time.

Every exception ecfleet raises on purpose derives from :class:`EcfleetError`, through one of two
branches:

- :class:`InputError`: the user gave something ecfleet cannot use (a mission-file value, an
  argument, a file, a port taken). Fixing the input fixes the run.
- :class:`RunFailure`: the run went wrong although the input was fine (a link timed out, an
  estimator lost positive definiteness, a worker process died).

The command line maps these classes to exit codes (``missions/cli/exits.py``); library code
carries no exit code.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "ConfigError",
    "EcfleetError",
    "InputError",
    "ParameterError",
    "RunFailure",
    "parameter_message",
]


class EcfleetError(Exception):
    """Base class of every error ecfleet raises on purpose (anything else is a bug)."""


class InputError(EcfleetError):
    """The input cannot be used; the message names it and says what would fix it."""


class RunFailure(EcfleetError):
    """The run failed with valid input: a timeout, a lost peer, a numerical breakdown."""


class ParameterError(InputError, ValueError):
    """A public function or config received a value it cannot use.

    The message always has the shape
    ``The 'step' parameter of MissionConfig must be a float > 0. Got -1 instead.``

    Attributes
    ----------
    parameter : str
        Name of the offending parameter (or config field).
    owner : str
        The function, class or file that received it.
    """

    def __init__(self, parameter: str, owner: str, expected: str, got: Any) -> None:
        self.parameter = parameter
        self.owner = owner
        self.expected = expected
        self.got = got
        super().__init__(parameter_message(parameter, owner, expected, got))


def parameter_message(parameter: str, owner: str, expected: str, got: Any) -> str:
    """The shared one-line shape: ``The 'step' parameter of X must be a float > 0. Got -1 instead.``"""
    return f"The '{parameter}' parameter of {owner} must be {expected}. Got {_short(got)} instead."


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


class ConfigError(InputError, ValueError):
    """A mission or simulator file is invalid.

    The message names the file and the field and says what would fix it:
    ``missions/paper.toml: domain.vertices must have at least 3 points, got 2``.

    Attributes
    ----------
    source : str
        The file (or ``"<preset>"``) the value came from.
    field : str
        Dotted path of the field, e.g. ``"vehicles.count"``.
    """

    def __init__(self, source: str, field: str, problem: str) -> None:
        self.source = source
        self.field = field
        self.problem = problem
        super().__init__(f"{source}: {field} {problem}")
