"""Exit codes of the command line, by error class (library errors carry none).

========  ===============================================================================
code      meaning
========  ===============================================================================
0         success
1         the run failed with valid input (:class:`~ecfleet.errors.RunFailure`)
2         bad input: the message names the field and the fix (:class:`~ecfleet.errors.InputError`)
3         the mission stopped safely on a fault of its own (a target outside the area, the
          EC worker process lost)
4         vehicles the mission armed were not confirmed landed and disarmed
130       interrupted (Ctrl-C)
========  ===============================================================================
"""

from __future__ import annotations

from ecfleet.errors import EcfleetError, InputError
from ecfleet.missions.run.ecworker import WorkerFailed
from ecfleet.missions.run.outcome import VehiclesNotDown
from ecfleet.missions.run.runner import GeofenceViolation

__all__ = ["EXIT_CODES", "exit_code"]

# Most specific first: the first class an error is an instance of gives its code.
EXIT_CODES: tuple[tuple[type[BaseException], int], ...] = (
    (VehiclesNotDown, 4),
    (GeofenceViolation, 3),
    (WorkerFailed, 3),
    (InputError, 2),
    (EcfleetError, 1),
)


def exit_code(error: BaseException) -> int | None:
    """The exit code of ``error``, or None when it is not an ecfleet error (then it is a bug)."""
    for cls, code in EXIT_CODES:
        if isinstance(error, cls):
            return code
    return None
