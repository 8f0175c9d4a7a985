"""Exceptions of the coverage package: geometry a coverage problem cannot be posed on."""

from __future__ import annotations

from typing import Any

from ecfleet.errors import ParameterError


class GeometryError(ParameterError):
    """A domain, a set of sites or a cell is geometrically unusable.

    The message has the shared shape, with the problem spelled out in words
    rather than as a ``repr``:
    ``The 'vertices' parameter of Domain must be a simple polygon with >= 3 vertices.
    Got a self-intersecting polygon (self-intersection at (0.5, 0.5)) instead.``

    Parameters
    ----------
    parameter : str
        Name of the offending parameter.
    owner : str
        The function or class that received it.
    expected : str
        What a usable value looks like.
    got : str or object
        What was received; a string is quoted verbatim (not truncated).
    """

    def __init__(self, parameter: str, owner: str, expected: str, got: Any) -> None:
        super().__init__(parameter, owner, expected, got)
        if isinstance(got, str):
            self.args = (
                f"The '{parameter}' parameter of {owner} must be {expected}. Got {got} instead.",
            )
