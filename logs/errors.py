"""Errors of the mission-log tools: a broken or foreign file versus a wrong request."""

from __future__ import annotations


class LogError(Exception):
    """Base class of every error raised while reading, reviewing or recovering a mission log.

    The command line prints the message as one line and exits with :attr:`exit_code`.
    """

    exit_code = 1


class LogFileError(LogError):
    """The file is truncated, corrupted or not a mission log (missing or foreign: :class:`LogInputError`).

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


class LogInputError(LogFileError):
    """The path names no MCAP file at all: missing, not a regular file, unreadable, empty or
    foreign (neither the MCAP magic nor a single MCAP record in it).

    Bad input, so the exit code is 2; a damaged MCAP file is a :class:`LogFileError` (1).
    """

    exit_code = 2


class LogUsageError(LogError):
    """The request does not fit the file: an unknown topic, an iteration not in the log, ..."""

    exit_code = 2
