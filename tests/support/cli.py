"""The real ``ecfleet`` command line, run in-process."""

from __future__ import annotations

import contextlib
import io


def run_cli(*argv: str) -> tuple[int, str, str]:
    """Run ``ecfleet *argv`` in this process and capture what it prints.

    Any exception without an ``exit_code`` (a traceback for the user) propagates and fails the
    calling test.

    Parameters
    ----------
    *argv : str
        The arguments after ``ecfleet``.

    Returns
    -------
    tuple of (int, str, str)
        Exit code, standard output, standard error.
    """
    from ecfleet.missions.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(list(argv))
    return rc, out.getvalue(), err.getvalue()
