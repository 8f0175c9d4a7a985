"""Typed access to the tables of a TOML file, with errors that name the file, the field and the fix."""

from __future__ import annotations

import math
from typing import Any

from ecfleet.coverage.validation import ConfigError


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
            raise ConfigError(source, name, f"must be a table, got {type(data).__name__}")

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
    ) -> float:
        if key not in self.data:
            if default is None:
                raise self.fail(key, "is missing; add it (a number)")
            return float(default)
        value = self.data[key]
        if (
            isinstance(value, bool)
            or not isinstance(value, (int, float))
            or not math.isfinite(value)
        ):
            raise self.fail(key, f"must be a number, got {value!r}")
        if positive and value <= 0:
            raise self.fail(key, f"must be > 0, got {value!r}")
        if minimum is not None and maximum is not None and not minimum <= value <= maximum:
            raise self.fail(key, f"must be a number in [{minimum:g}, {maximum:g}], got {value!r}")
        if minimum is not None and value < minimum:
            raise self.fail(key, f"must be >= {minimum:g}, got {value!r}")
        if maximum is not None and value > maximum:
            raise self.fail(key, f"must be <= {maximum:g}, got {value!r}")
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
            raise self.fail(key, f"must be an integer, got {value!r}")
        if value < minimum:
            raise self.fail(key, f"must be >= {minimum}, got {value!r}")
        if maximum is not None and value > maximum:
            raise self.fail(key, f"must be <= {maximum}, got {value!r}")
        return value

    def text(self, key: str, default: str | None = None, *, choices: tuple[str, ...] = ()) -> str:
        if key not in self.data:
            if default is None:
                raise self.fail(key, "is missing; add it (a string)")
            return default
        value = self.data[key]
        if not isinstance(value, str):
            raise self.fail(key, f"must be a string, got {value!r}")
        if choices and value not in choices:
            raise self.fail(key, f"must be one of {', '.join(choices)}; got {value!r}")
        return value

    def points(
        self, key: str, *, min_count: int = 1, required: bool = True
    ) -> list[list[float]] | None:
        if key not in self.data:
            if required:
                raise self.fail(key, "is missing; add a list of [north, east] pairs")
            return None
        value = self.data[key]
        ok = isinstance(value, list) and all(
            isinstance(p, list)
            and len(p) == 2
            and all(
                isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c)
                for c in p
            )
            for p in value
        )
        if not ok:
            raise self.fail(
                key, f"must be a list of [north, east] number pairs, got {short(value)}"
            )
        if len(value) < min_count:
            raise self.fail(key, f"must have at least {min_count} points, got {len(value)}")
        return [[float(a), float(b)] for a, b in value]

    def int_list(
        self, key: str, length: int, *, minimum: int, maximum: int, at_least: bool = False
    ) -> list[int] | None:
        """Distinct ints in ``minimum..maximum``, one per vehicle; None if absent.

        With ``at_least`` a longer list is accepted and cut to ``length`` (a command line
        asked for fewer vehicles than the file lists).
        """
        if key not in self.data:
            return None
        value = self.data[key]
        if not isinstance(value, list) or not all(
            isinstance(v, int) and not isinstance(v, bool) for v in value
        ):
            raise self.fail(key, f"must be a list of integers, got {short(value)}")
        if len(value) < length or (len(value) > length and not at_least):
            need = f"at least {length}" if at_least else f"{length}"
            raise self.fail(key, f"must have {need} entries (one per vehicle), got {len(value)}")
        value = value[:length]
        bad = [v for v in value if not minimum <= v <= maximum]
        if bad:
            raise self.fail(key, f"entries must be in {minimum}..{maximum}, got {bad[0]}")
        if len(set(value)) != len(value):
            raise self.fail(key, "entries must be distinct")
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
                f"{prefix}{extra[0]}",
                f"is not a known field; known fields: {', '.join(sorted(known))}",
            )


def short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 50 else text[:47] + "..."
