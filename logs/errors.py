"""Errors of the mission-log tools: a broken or foreign file versus a wrong request."""

from __future__ import annotations

from ecfleet.errors import EcfleetError, InputError, RunFailure


class LogError(EcfleetError):
    """Base class of every error raised while reading, reviewing or recovering a mission log.

    The command line prints the message as one line (exit 2 for an :class:`~ecfleet.errors.InputError`,
    else 1).
    """


class LogFileProblem(LogError):
    """Something is wrong with a log file: damaged (:class:`LogFileError`) or no log at all (:class:`LogInputError`).

    Attributes
    ----------
    path : str
        The file.
    problem : str
        What is wrong with it and, where possible, what to do about it.
    """

    def __init__(self, path: object, problem: str) -> None:
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class LogFileError(LogFileProblem, RunFailure):
    """The file is a mission log, but truncated or corrupted (exit 1)."""


class LogInputError(LogFileProblem, InputError):
    """The path names no MCAP file at all: missing, not a regular file, unreadable, empty or
    foreign (neither the MCAP magic nor a single MCAP record in it).

    Bad input, so the exit code is 2; a damaged MCAP file is a :class:`LogFileError` (1).
    """


class LogUsageError(LogError, InputError):
    """The request does not fit the file: an unknown topic, an iteration not in the log, ..."""
