"""A rig file's tables as they are read, pure: :class:`Table`, typed getters that name the
field on error (its units through :mod:`schemas.units`) and refuse a key nobody read (a typo
is an error, not silently ignored), and :class:`Setting`, what each getter declares of its
key (the generated docs/rig-file.md lists them)."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

from schemas.errors import RigError
from schemas.units import parse_quantity

MISSING: Any = object()
"""A getter's default when the key is required."""


@dataclass(frozen=True, slots=True)
class Setting:
    """One key of a rig file as the loader declares it where it reads it: its table (``""``
    at the top, ``modules`` for every ``[[modules]]``), kind (``quantity``, ``vector``,
    ``integer``, ``boolean``, ``text``, ``table``, ``value``), dimension (its SI unit is
    ``schemas.units.UNITS[dimension]``'s first), default (``None``: required; a computed
    default is said in words), range and choices. :func:`rig_settings` lists them all."""

    table: str
    key: str
    kind: str
    dimension: str = ""
    default: Any = None
    lo: float = -math.inf
    hi: float = math.inf
    positive: bool = False
    choices: tuple[str, ...] = ()
    length: int = 0


class Table:
    """One TOML table being read: typed getters that name the field on error, and a check
    that every key was used (typos are errors, not silently ignored). With ``notes``, each
    getter also declares its key there (:class:`Setting`), and so do the tables it opens."""

    def __init__(self, source: str, path: str, data: Any,
                 notes: list[Setting] | None = None) -> None:
        if not isinstance(data, dict):
            raise RigError(source, path or "<top>", f"must be a table, got {type(data).__name__}")
        self.source, self.path, self.data = source, path, data
        self.used: set[str] = set()
        self.notes = notes

    def sub(self, path: str, data: Any) -> Table:
        """A table read beside this one (a module's, a row's), declaring into the same notes."""
        return Table(self.source, path, data, self.notes)

    def note(self, key: str, kind: str, default: Any = MISSING, **facts: Any) -> None:
        """Declare ``key`` (nothing without notes)."""
        if self.notes is not None:
            table = re.sub(r"\[\d+\]( \([^)]*\))?", "", self.path)  # modules[2] (x) -> modules
            self.notes.append(Setting(table, key, kind, default=None if default is MISSING
                                      else default, **facts))

    def where(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def error(self, key: str, problem: str) -> RigError:
        return RigError(self.source, self.where(key), problem)

    def raw(self, key: str, default: Any = MISSING, kind: str = "value") -> Any:
        if kind:
            self.note(key, kind, default)
        self.used.add(key)
        if key in self.data:
            return self.data[key]
        if default is MISSING:
            raise self.error(key, "is missing")
        return default

    def quantity(self, key: str, dimension: str, default: Any = MISSING, *,
                 lo: float = -math.inf, hi: float = math.inf, positive: bool = False) -> float:
        self.note(key, "quantity", default, dimension=dimension, lo=lo, hi=hi,
                  positive=positive)
        value = self.raw(key, default, kind="")
        try:
            number = parse_quantity(value, dimension)
        except ValueError as exc:
            raise self.error(key, str(exc)) from None
        if positive and number <= 0.0:
            raise self.error(key, f"must be greater than zero, got {number}")
        if not lo <= number <= hi:
            raise self.error(key, f"must be in [{lo}, {hi}], got {number}")
        return number

    def vector(self, key: str, n: int, dimension: str,
               default: Any = MISSING) -> tuple[float, ...]:
        self.note(key, "vector", default, dimension=dimension, length=n)
        value = self.raw(key, default, kind="")
        if not isinstance(value, list) or len(value) != n:
            raise self.error(key, f"must be a list of {n} {dimension} values, got {value!r}")
        out = []
        for i, item in enumerate(value):
            try:
                out.append(parse_quantity(item, dimension))
            except ValueError as exc:
                raise RigError(self.source, f"{self.where(key)}[{i}]", str(exc)) from None
        return tuple(out)

    def integer(self, key: str, default: Any = MISSING, *, lo: int = 0, hi: int = 2**31) -> int:
        self.note(key, "integer", default, lo=lo, hi=hi)
        value = self.raw(key, default, kind="")
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, f"must be an integer, got {value!r}")
        if not lo <= value <= hi:
            raise self.error(key, f"must be in [{lo}, {hi}], got {value}")
        return value

    def boolean(self, key: str, default: Any = MISSING) -> bool:
        self.note(key, "boolean", default)
        value = self.raw(key, default, kind="")
        if not isinstance(value, bool):
            raise self.error(key, f"must be true or false, got {value!r}")
        return value

    def text(self, key: str, default: Any = MISSING, *, choices: tuple[str, ...] = ()) -> str:
        self.note(key, "text", default, choices=choices)
        value = self.raw(key, default, kind="")
        if not isinstance(value, str) or not value:
            raise self.error(key, f"must be a non-empty string, got {value!r}")
        if choices and value not in choices:
            raise self.error(key, f"must be one of {', '.join(choices)}, got {value!r}")
        return value

    def table(self, key: str, default: Any = MISSING) -> Table:
        return self.sub(self.where(key), self.raw(key, default, kind="table"))

    def finish(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            raise self.error(unknown[0], "is not a known setting (misspelt?)")
