"""Live mission progress: one line per EC iteration, rewritten in place on a terminal."""

from __future__ import annotations

import sys
from typing import TextIO


class Progress:
    """Prints iteration lines to ``stream``; in place (carriage return) when it is a terminal.

    Parameters
    ----------
    stream : text stream, optional
        Default ``sys.stderr``.
    quiet : bool
        Print nothing.
    """

    def __init__(self, stream: TextIO | None = None, quiet: bool = False) -> None:
        self.stream = stream or sys.stderr
        self.quiet = quiet
        self._inplace = bool(getattr(self.stream, "isatty", lambda: False)())
        self._open_line = False

    def iteration(
        self,
        *,
        k: int,
        phase: int,
        a: float,
        max_variance: float,
        estimated_cost: float,
        healthy: int,
        total: int,
        readings: int,
        battery: tuple[int, float] | None = None,
        mission_time: float | None = None,
        prior: dict[str, float] | None = None,
    ) -> None:
        """Report one EC iteration.

        ``battery`` is ``(vehicle, remaining)`` of the emptiest one; ``mission_time`` the
        mission seconds since the first EC step; ``prior`` the GP prior in use (learned or
        given: ``kernel_variance``, ``kernel_width``, ...).
        """
        line = f"k={k:4d}"
        if mission_time is not None:
            line += f"  t={mission_time:6.1f} s"
        line += (
            f"  phase {'I ' if phase == 1 else 'II'}  a={a:5.3f}  max var={max_variance:6.4f}  "
            f"est. cost={estimated_cost:9.4g}  vehicles {healthy}/{total}  readings {readings}"
        )
        if prior:
            line += f"  lam {prior['kernel_variance']:.3g} w {prior['kernel_width']:.3g}"
        if battery is not None:
            line += f"  battery min {100.0 * battery[1]:3.0f} % (vehicle {battery[0]})"
        self._emit(line, transient=True)

    def message(self, text: str) -> None:
        """A permanent line (events, phase changes)."""
        self._emit(text, transient=False)

    def _emit(self, line: str, transient: bool) -> None:
        if self.quiet:
            return
        if self._inplace:
            self.stream.write("\r\x1b[2K" + line + ("" if transient else "\n"))
            self._open_line = transient
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        """End an open in-place line."""
        if self._open_line and not self.quiet:
            self.stream.write("\n")
            self.stream.flush()
            self._open_line = False
