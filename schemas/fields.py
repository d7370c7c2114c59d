"""The wire's field checks, pure: each a function ``(message, field, raw) -> value`` that
decodes one field of a map or raises :class:`~schemas.errors.SchemaError` naming the message
and the field (its type, length, finiteness, range, pattern); ``spec`` puts one on a message's
dataclass field. The fast paths they carry let the generated decoders (:mod:`schemas.codec`)
test the common case inline."""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import field
from enum import StrEnum
from typing import Any

from schemas.errors import SchemaError

ID_PATTERN = re.compile(r"[a-z0-9_-]{1,64}")
MAX_MEMBERS = 256

FieldCheck = Callable[[str, str, Any], Any]
"""A field check: (message name, field name, raw value) -> decoded value, or SchemaError."""


def _finite(msg: str, name: str, raw: Any) -> float:
    if isinstance(raw, bool) or not isinstance(raw, int | float):
        raise SchemaError(msg, name, f"must be a number, got {type(raw).__name__}")
    value = float(raw)
    if not math.isfinite(value):
        raise SchemaError(msg, name, f"must be finite, got {value}")
    return value


def f64(lo: float = -math.inf, hi: float = math.inf) -> FieldCheck:
    """A finite float in ``[lo, hi]``."""

    def check(msg: str, name: str, raw: Any) -> float:
        value = _finite(msg, name, raw)
        if not lo <= value <= hi:
            raise SchemaError(msg, name, f"must be in [{lo}, {hi}], got {value}")
        return value

    return with_fast_path(check, "float", lo=lo, hi=hi)


def i64(lo: int = 0, hi: int = 2**63 - 1) -> FieldCheck:
    """An integer in ``[lo, hi]``."""

    def check(msg: str, name: str, raw: Any) -> int:
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise SchemaError(msg, name, f"must be an integer, got {type(raw).__name__}")
        if not lo <= raw <= hi:
            raise SchemaError(msg, name, f"must be in [{lo}, {hi}], got {raw}")
        return raw

    return with_fast_path(check, "int", lo=lo, hi=hi)


def _boolean(msg: str, name: str, raw: Any) -> bool:
    if not isinstance(raw, bool):
        raise SchemaError(msg, name, f"must be a boolean, got {type(raw).__name__}")
    return raw


def with_fast_path(check: FieldCheck, kind: str, **params: Any) -> FieldCheck:
    """Mark a check with what the generated decoder may test inline (:mod:`schemas.codec`)."""
    check.fast = (kind, params)  # type: ignore[attr-defined]
    return check


boolean = with_fast_path(_boolean, "bool")
"""A msgpack boolean."""


def text(max_len: int = 256, pattern: re.Pattern[str] | None = None) -> FieldCheck:
    """A string of at most ``max_len`` characters, matching ``pattern`` if given."""

    def check(msg: str, name: str, raw: Any) -> str:
        if not isinstance(raw, str):
            raise SchemaError(msg, name, f"must be a string, got {type(raw).__name__}")
        if len(raw) > max_len:
            raise SchemaError(msg, name, f"must be at most {max_len} characters long")
        if pattern is not None and not pattern.fullmatch(raw):
            raise SchemaError(msg, name, f"must match {pattern.pattern}, got {raw!r}")
        return raw

    return with_fast_path(check, "str", max_len=max_len, pattern=pattern)


ident = text(64, ID_PATTERN)


def choice(enum: type[StrEnum]) -> FieldCheck:
    """One of the values of ``enum``."""

    def check(msg: str, name: str, raw: Any) -> StrEnum:
        if not isinstance(raw, str):
            raise SchemaError(msg, name, f"must be a string, got {type(raw).__name__}")
        try:
            return enum(raw)
        except ValueError:
            allowed = ", ".join(e.value for e in enum)
            raise SchemaError(msg, name, f"must be one of {allowed}, got {raw!r}") from None

    return with_fast_path(check, "enum", values={e.value: e for e in enum})


def vector(
    n: int | None = None, max_len: int = 64, unit: bool = False, lo: float = -math.inf,
    hi: float = math.inf,
) -> FieldCheck:
    """A list of finite floats: exactly ``n`` long if given; of unit norm if ``unit``."""
    element = f64(lo, hi)

    def check(msg: str, name: str, raw: Any) -> tuple[float, ...]:
        if not isinstance(raw, list | tuple):
            raise SchemaError(msg, name, f"must be a list, got {type(raw).__name__}")
        if n is not None and len(raw) != n:
            raise SchemaError(msg, name, f"must have {n} elements, got {len(raw)}")
        if len(raw) > max_len:
            raise SchemaError(msg, name, f"must have at most {max_len} elements")
        values = tuple(element(msg, f"{name}[{i}]", x) for i, x in enumerate(raw))
        if unit and abs(math.sqrt(sum(x * x for x in values)) - 1.0) > 1e-3:
            raise SchemaError(msg, name, "must be a unit vector")
        return values

    return with_fast_path(check, "vector", n=n, max_len=max_len, unit=unit, lo=lo, hi=hi)


def id_list(msg: str, name: str, raw: Any) -> tuple[str, ...]:
    """A list of module ids, without repeats."""
    if not isinstance(raw, list | tuple):
        raise SchemaError(msg, name, f"must be a list, got {type(raw).__name__}")
    if len(raw) > MAX_MEMBERS:
        raise SchemaError(msg, name, f"must have at most {MAX_MEMBERS} elements")
    values = tuple(ident(msg, f"{name}[{i}]", x) for i, x in enumerate(raw))
    if len(set(values)) != len(values):
        raise SchemaError(msg, name, "must not repeat an id")
    return values


def text_list(msg: str, name: str, raw: Any) -> tuple[str, ...]:
    """A short list of short strings (fault names and reasons)."""
    if not isinstance(raw, list | tuple):
        raise SchemaError(msg, name, f"must be a list, got {type(raw).__name__}")
    if len(raw) > 32:
        raise SchemaError(msg, name, "must have at most 32 elements")
    check = text(200)
    return tuple(check(msg, f"{name}[{i}]", x) for i, x in enumerate(raw))


text_list.fast = ("empty-list", {})  # type: ignore[attr-defined]


MAX_ROWS = 10000  # rows of a list-of-lists argument
_ARG_NAME = re.compile(r"[a-z][a-z0-9_]{0,31}")


def arguments(msg: str, name: str, raw: Any) -> dict[str, Any]:
    """A map of named operator arguments: numbers, strings, booleans, lists of numbers,
    lists of lists of numbers (a path's waypoints), lists of strings (module ids) or lists of
    maps of such arguments (a carry's steps)."""
    if not isinstance(raw, dict):
        raise SchemaError(msg, name, f"must be a map, got {type(raw).__name__}")
    if len(raw) > 32:
        raise SchemaError(msg, name, "must have at most 32 entries")
    out: dict[str, Any] = {}
    for key, value in raw.items():
        if not isinstance(key, str) or not _ARG_NAME.fullmatch(key):
            raise SchemaError(msg, name, f"has a bad argument name {key!r}")
        where = f"{name}.{key}"
        if isinstance(value, bool):
            out[key] = value
        elif isinstance(value, int | float):
            out[key] = _finite(msg, where, value)
        elif isinstance(value, str):
            out[key] = text(1024)(msg, where, value)
        elif isinstance(value, list | tuple) and value and isinstance(value[0], dict):
            if len(value) > MAX_ROWS:  # a carry's steps: each a map of its own arguments
                raise SchemaError(msg, where, f"must have at most {MAX_ROWS} entries")
            out[key] = [arguments(msg, f"{where}[{k}]", item) for k, item in enumerate(value)]
        elif isinstance(value, list | tuple) and value and isinstance(value[0], str):
            if len(value) > 256:  # module ids
                raise SchemaError(msg, where, "must have at most 256 entries")
            out[key] = [text(64)(msg, f"{where}[{k}]", item) for k, item in enumerate(value)]
        elif isinstance(value, list | tuple) and value and isinstance(value[0], list | tuple):
            if len(value) > MAX_ROWS:
                raise SchemaError(msg, where, f"must have at most {MAX_ROWS} rows")
            out[key] = [list(vector(max_len=256)(msg, f"{where}[{k}]", row))
                        for k, row in enumerate(value)]
        elif isinstance(value, list | tuple):
            out[key] = list(vector(max_len=256)(msg, where, value))
        else:
            raise SchemaError(msg, where, f"has an unsupported type {type(value).__name__}")
    return out


def spec(check: FieldCheck, **kwargs: Any) -> Any:
    """A dataclass field carrying its wire check."""
    return field(metadata={"check": check}, **kwargs)


STAMP = f64(0.0)
SEQ = i64(0)
VEC3 = vector(3)
VEC6 = vector(6)
FORCE = f64(0.0, 1e7)
