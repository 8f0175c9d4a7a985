"""Typed access to the tables of a TOML file, with errors that name the file, the field and the fix."""

from __future__ import annotations

import ipaddress
import math
import re
from pathlib import Path
from typing import Any

from ecfleet.errors import ConfigError
from ecfleet.missions.files.limits import MAX_TEXT

# RFC 1123 host names: dot-separated labels of letters, digits and inner hyphens.
_LABEL = re.compile(r"(?!-)[A-Za-z0-9-]{1,63}(?<!-)")


def _real(value: Any) -> bool:
    """A TOML number (int or float, not bool) that is finite as a float."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    if isinstance(value, int):
        return abs(value) <= 2**1023  # TOML integers are unbounded in tomllib
    return math.isfinite(value)


def _bounds(minimum: float | None, maximum: float | None, positive: bool) -> str:
    """``in (0, 5]``, ``>= 1``, ... for a message."""
    if positive:
        return f"in (0, {maximum:g}]" if maximum is not None else "> 0"
    if minimum is not None:
        return f"in [{minimum:g}, {maximum:g}]" if maximum is not None else f">= {minimum:g}"
    return f"<= {maximum:g}"


def _name(key: str) -> str:
    """A key as it can be printed in a one-line message."""
    return key if len(key) <= 40 and key.isprintable() else repr(key[:40]) + "..."


class Table:
    """One TOML table of ``source``; every accessor validates and raises a one-line ConfigError.

    Parameters
    ----------
    data : dict
        The parsed table.
    source : str
        The file it came from, for messages.
    name : str
        Dotted path of the table (``""`` for the top level).
    """

    def __init__(self, data: dict[str, Any], source: str, name: str) -> None:
        self.data, self.source, self.name = data, source, name
        if not isinstance(data, dict):
            raise ConfigError(source, name, f"must be a table, got {short(data)}")

    def fail(self, key: str, problem: str) -> ConfigError:
        """The error for field ``key`` of this table."""
        return ConfigError(self.source, f"{self.name}.{key}" if self.name else key, problem)

    def has(self, key: str) -> bool:
        return key in self.data

    def number(
        self,
        key: str,
        default: float | None = None,
        *,
        minimum: float | None = None,
        positive: bool = False,
        maximum: float | None = None,
        unit: str = "",
        why: str = "",
    ) -> float:
        """A finite number within the bounds; ``unit`` and ``why`` are added to the message."""
        if key not in self.data:
            if default is None:
                raise self.fail(key, "is missing; add it (a number)")
            return float(default)
        value = self.data[key]
        if not _real(value):
            raise self.fail(key, f"must be a finite number, got {short(value)}")
        low_ok = minimum is None or value >= minimum
        if (positive and value <= 0) or not low_ok or (maximum is not None and value > maximum):
            suffix = f" {unit}" if unit else ""
            reason = f" ({why})" if why else ""
            raise self.fail(
                key,
                f"must be a number {_bounds(minimum, maximum, positive)}{suffix}{reason}, "
                f"got {short(value)}",
            )
        return float(value)

    def integer(
        self, key: str, default: int | None = None, *, minimum: int = 0, maximum: int | None = None
    ) -> int:
        if key not in self.data:
            if default is None:
                raise self.fail(key, "is missing; add it (an integer)")
            return int(default)
        value = self.data[key]
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"must be an integer, got {short(value)}")
        if value < minimum:
            raise self.fail(key, f"must be >= {minimum}, got {short(value)}")
        if maximum is not None and value > maximum:
            raise self.fail(key, f"must be <= {maximum}, got {short(value)}")
        return value

    def boolean(self, key: str, default: bool) -> bool:
        if key not in self.data:
            return default
        value = self.data[key]
        if not isinstance(value, bool):
            raise self.fail(key, f"must be true or false, got {short(value)}")
        return value

    def text(
        self,
        key: str,
        default: str | None = None,
        *,
        choices: tuple[str, ...] = (),
        max_length: int = MAX_TEXT,
    ) -> str:
        if key not in self.data:
            if default is None:
                raise self.fail(key, "is missing; add it (a string)")
            return default
        value = self.data[key]
        if not isinstance(value, str):
            raise self.fail(key, f"must be a string, got {short(value)}")
        if choices and value not in choices:
            raise self.fail(key, f"must be one of {', '.join(choices)}; got {short(value)}")
        if len(value) > max_length:
            raise self.fail(key, f"must be at most {max_length} characters, got {len(value)}")
        if not value.isprintable():
            raise self.fail(key, f"must be printable text, got {short(value)}")
        return value

    def host(self, key: str, default: str) -> str:
        """An IP address or a host name (RFC 1123 syntax; resolution happens at bind time)."""
        value = self.text(key, default, max_length=253)
        try:
            ipaddress.ip_address(value)
            return value
        except ValueError:
            pass
        labels = value.rstrip(".").split(".")
        if not all(_LABEL.fullmatch(label) for label in labels) or labels[-1].isdigit():
            raise self.fail(
                key, f"must be an IP address or a host name such as localhost, got {short(value)}"
            )
        return value

    def path(self, key: str, *, what: str = "a file") -> Path:
        """A required file path, absolute; a relative one is taken from the mission file's folder.

        A source that is not a file (``"<preset paper>"``) resolves against the working
        directory. The file itself is not opened here.
        """
        value = self.text(key, max_length=4096)
        if not value.strip():
            raise self.fail(key, f"must be the path of {what}, got an empty string")
        path = Path(value).expanduser()
        if not path.is_absolute():
            folder = Path(self.source).parent if not self.source.startswith("<") else Path.cwd()
            path = folder / path
        return path.absolute()

    def points(
        self,
        key: str,
        *,
        min_count: int = 1,
        max_count: int | None = None,
        magnitude: float | None = None,
        required: bool = True,
    ) -> list[list[float]] | None:
        """A list of ``[north, east]`` pairs, each coordinate at most ``magnitude`` in size."""
        if key not in self.data:
            if required:
                raise self.fail(key, "is missing; add a list of [north, east] pairs")
            return None
        value = self.data[key]
        if not isinstance(value, list):
            raise self.fail(
                key, f"must be a list of [north, east] number pairs, got {short(value)}"
            )
        if max_count is not None and len(value) > max_count:
            raise self.fail(key, f"must have at most {max_count} points, got {len(value)}")
        for i, p in enumerate(value):
            problem = _pair_problem(p, magnitude)
            if problem:
                raise self.fail(f"{key}[{i}]", problem)
        if len(value) < min_count:
            raise self.fail(key, f"must have at least {min_count} points, got {len(value)}")
        return [[float(a), float(b)] for a, b in value]

    def pair(self, key: str, *, magnitude: float | None = None) -> tuple[float, float]:
        """One required ``[north, east]`` pair."""
        value = self.data.get(key)
        problem = _pair_problem(value, magnitude)
        if problem:
            raise self.fail(key, problem)
        return float(value[0]), float(value[1])  # type: ignore[index]

    def int_list(self, key: str, length: int, *, minimum: int, maximum: int) -> list[int] | None:
        """Distinct ints in ``minimum..maximum``, one per vehicle; None if absent."""
        if key not in self.data:
            return None
        value = self.data[key]
        if not isinstance(value, list) or not all(
            isinstance(v, int) and not isinstance(v, bool) for v in value
        ):
            raise self.fail(key, f"must be a list of integers, got {short(value)}")
        if len(value) != length:
            raise self.fail(key, f"must have {length} entries (one per vehicle), got {len(value)}")
        bad = [v for v in value if not minimum <= v <= maximum]
        if bad:
            raise self.fail(key, f"entries must be in {minimum}..{maximum}, got {short(bad[0])}")
        if len(set(value)) != len(value):
            dup = next(v for v in value if value.count(v) > 1)
            raise self.fail(key, f"entries must be distinct, {dup} appears twice")
        return value

    def table(self, key: str) -> Table:
        value = self.data.get(key, {})
        return Table(value, self.source, f"{self.name}.{key}" if self.name else key)

    def unknown_keys(self, known: set[str]) -> None:
        extra = sorted(set(self.data) - known)
        if extra:
            prefix = f"{self.name}." if self.name else ""
            raise ConfigError(
                self.source,
                f"{prefix}{_name(extra[0])}",
                f"is not a known field; known fields: {', '.join(sorted(known))}",
            )


def _pair_problem(p: Any, magnitude: float | None) -> str:
    """Why ``p`` is not a ``[north, east]`` pair within ``magnitude`` ("" if it is)."""
    if not (isinstance(p, list) and len(p) == 2 and all(_real(c) for c in p)):
        return f"must be a [north, east] pair of finite numbers, got {short(p)}"
    if magnitude is not None and max(abs(p[0]), abs(p[1])) > magnitude:
        return f"must have coordinates within +-{magnitude:g} m of the origin, got {short(p)}"
    return ""


def short(value: Any) -> str:
    """``repr(value)``, cut to 50 characters (values can be huge)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 10**40:
        return f"an integer of {value.bit_length()} bits"
    if isinstance(value, (list, dict, str)) and len(value) > 50:
        value = value[:50] if not isinstance(value, dict) else dict(list(value.items())[:5])
    text = repr(value)
    return text if len(text) <= 50 else text[:47] + "..."
