"""The msgpack codec of every wire message, pure: :class:`Message`, the base of each, and the
encoder and validating decoder generated once per message class from its field checks
(:mod:`schemas.fields`).

Each message is one msgpack map with string keys, a schema version ``v`` (the major version,
an integer), floats in SI units and lists for vectors, so that a generic msgpack decoder in any
language reads it. ``decode`` checks every field and the version, and raises
:class:`~schemas.errors.SchemaError` naming the message and field; unknown extra fields are
ignored so that newer minor revisions stay readable, and a newer major version is refused.
"""

from __future__ import annotations

import dataclasses
import linecache
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, ClassVar, Self

import msgpack

from schemas.errors import SchemaError
from schemas.fields import MAX_MEMBERS, FieldCheck, with_fast_path

SCHEMA_VERSION = 1
"""Major version of the wire contract. Backward-compatible additions keep it."""

MAX_MESSAGE_BYTES = 65536


def _plain(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    if isinstance(value, StrEnum):
        return value.value
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, Message):
        return value.to_dict()
    return value


@dataclass(frozen=True, slots=True)
class Message:
    """Base of every wire message: msgpack encoding and validated decoding."""

    NAME: ClassVar[str] = "Message"

    def to_dict(self) -> dict[str, Any]:
        """The message as a plain map, ``v`` included, exactly as it goes on the wire."""
        out: dict[str, Any] = {"v": SCHEMA_VERSION}
        for name in checks_of(type(self)):
            out[name] = _plain(getattr(self, name))
        return out

    def encode(self) -> bytes:
        """The msgpack bytes of this message (``to_dict``, packed: msgpack writes tuples as
        arrays and the StrEnums as their strings)."""
        return _codec(type(self)).encode(self)

    @classmethod
    def from_dict(cls, data: Any) -> Self:
        """Validate a decoded map and build the message; SchemaError if it is not valid."""
        return _codec(cls).build(cls.checked_map(data))

    @classmethod
    def field_values(cls, data: Any) -> tuple[Any, ...]:
        """A decoded map's fields, validated as :meth:`from_dict` does, as a tuple in the
        class's field order, without building the message (for decoders into arrays:
        :mod:`schemas.rows`). ``cls(*values)`` is the message; checks across fields
        (``_validate``) are the caller's."""
        return _codec(cls).values(cls.checked_map(data))

    @classmethod
    def checked_map(cls, data: Any) -> dict[str, Any]:
        """``data`` if it is a map of a version this code reads; else SchemaError."""
        if not isinstance(data, dict):
            raise SchemaError(cls.NAME, "", f"must be a map, got {type(data).__name__}")
        version = data.get("v")
        if version is None:
            raise SchemaError(cls.NAME, "v", "is missing")
        if isinstance(version, bool) or not isinstance(version, int):
            raise SchemaError(cls.NAME, "v", f"must be an integer, got {type(version).__name__}")
        if version > SCHEMA_VERSION:
            raise SchemaError(
                cls.NAME, "v", f"major version {version} is newer than {SCHEMA_VERSION}: upgrade"
            )
        if version < 1:
            raise SchemaError(cls.NAME, "v", f"must be at least 1, got {version}")
        return data

    @classmethod
    def _from_fields(cls, data: dict[str, Any]) -> Self:
        """The field-by-field validation (the generated decoder's slow path and reference)."""
        values: dict[str, Any] = {}
        for name, (check, required) in checks_of(cls).items():
            if name not in data:
                if required:
                    raise SchemaError(cls.NAME, name, "is missing")
                continue
            values[name] = check(cls.NAME, name, data[name])
        message = cls(**values)
        message._validate()
        return message

    @classmethod
    def decode(cls, payload: bytes | bytearray | memoryview) -> Self:
        """Decode and validate msgpack bytes; SchemaError for anything that is not valid."""
        return cls.from_dict(unpack(cls.NAME, payload))

    def _validate(self) -> None:
        """Checks across fields; subclasses override."""


_CHECK_CACHE: dict[type, dict[str, tuple[FieldCheck, bool]]] = {}
_unpackb = msgpack.unpackb


def unpack(name: str, payload: bytes | bytearray | memoryview) -> Any:
    """The msgpack bytes of message ``name`` as plain data; SchemaError if too long or not
    msgpack."""
    raw = bytes(payload)
    if len(raw) > MAX_MESSAGE_BYTES:
        raise SchemaError(name, "", f"is {len(raw)} bytes, over {MAX_MESSAGE_BYTES}")
    try:
        return _unpackb(raw, raw=False, strict_map_key=False)
    except Exception as exc:  # msgpack raises many types for bad bytes
        raise SchemaError(name, "", f"is not valid msgpack ({exc})") from None


class _Codec:
    """A message class's encoder and field validation, generated once from its field checks:
    the common case (a float that is a finite float in range, an id that matches...) is
    tested inline; anything else goes through the field's own check, which raises the
    SchemaError naming the field. Decoding a ModuleState took 11 us field by field here."""

    def __init__(self, cls: type[Message]) -> None:
        checks = checks_of(cls)
        env: dict[str, Any] = {"cls": cls, "N": cls.NAME, "SchemaError": SchemaError,
                               "packb": msgpack.packb, "MISSING": _MISSING_FIELD,
                               "sqrt": math.sqrt}
        defaults = {f.name: f for f in dataclasses.fields(cls)}
        lines = ["    get = data.get"]
        for name, (check, required) in checks.items():
            env[f"c_{name}"] = check
            slow = f"c_{name}(N, {name!r}, raw)"
            lines.append(f"    raw = get({name!r}, MISSING)")
            if required:
                lines.append(f"    if raw is MISSING: raise SchemaError(N, {name!r}, 'is missing')")
            else:
                f = defaults[name]
                if f.default_factory is not dataclasses.MISSING:
                    env[f"f_{name}"] = f.default_factory
                    fallback = f"f_{name}()"
                else:
                    env[f"d_{name}"] = f.default
                    fallback = f"d_{name}"
                lines.append(f"    if raw is MISSING: {name}_ = {fallback}")
                lines.append("    else:")
            pad = "    " if required else "        "
            lines += [pad + x for x in self._inline(name, check, slow, env)]
        args = ", ".join(f"{n}_" for n in checks)
        lines = ["def build(data):", *lines, f"    m = cls({args})", "    m._validate()",
                 "    return m", "def values(data):", *lines, f"    return ({args},)"]
        fields = []
        for n, (check, _) in checks.items():
            fast: tuple[str | None, dict[str, Any]] = getattr(check, "fast", (None, {}))
            kind, params = fast
            if kind == "messages":  # a list of messages: each as its own map
                inner: _Codec = _codec(params["cls"])
                env[f"p_{n}"] = inner.plain
                fields.append(f"{n!r}: [p_{n}(x) for x in m.{n}]")
            else:
                fields.append(f"{n!r}: m.{n}")
        lines += ["def plain(m):",
                  f"    return {{'v': {SCHEMA_VERSION}, {', '.join(fields)}}}",
                  "def encode(m):",
                  "    return packb(plain(m), use_bin_type=True)"]
        source = "\n".join(lines) + "\n"
        filename = f"<codec {cls.NAME}>"  # so a traceback names the message, with its lines
        linecache.cache[filename] = (len(source), None, source.splitlines(True), filename)
        exec(compile(source, filename, "exec"), env)
        self.build = env["build"]
        self.values: Callable[[dict[str, Any]], tuple[Any, ...]] = env["values"]
        self.plain: Callable[[Message], dict[str, Any]] = env["plain"]
        self.encode = env["encode"]

    @staticmethod
    def _inline(name: str, check: FieldCheck, slow: str, env: dict[str, Any]) -> list[str]:
        fast: tuple[str | None, dict[str, Any]] = getattr(check, "fast", (None, {}))
        kind, params = fast
        v = f"{name}_"
        if kind == "float":
            env[f"lo_{name}"], env[f"hi_{name}"] = params["lo"], params["hi"]
            return [f"if type(raw) is float and raw - raw == 0.0 and "
                    f"lo_{name} <= raw <= hi_{name}: {v} = raw",
                    f"else: {v} = {slow}"]
        if kind == "int":
            env[f"lo_{name}"], env[f"hi_{name}"] = params["lo"], params["hi"]
            return [f"if type(raw) is int and lo_{name} <= raw <= hi_{name}: {v} = raw",
                    f"else: {v} = {slow}"]
        if kind == "bool":
            return [f"{v} = raw if raw is True or raw is False else {slow}"]
        if kind == "str":
            pattern = params["pattern"]
            env[f"m_{name}"] = pattern.fullmatch if pattern is not None else (lambda _x: True)
            return [f"if type(raw) is str and len(raw) <= {params['max_len']} and "
                    f"m_{name}(raw): {v} = raw",
                    f"else: {v} = {slow}"]
        if kind == "enum":
            env[f"e_{name}"] = params["values"]
            return [f"{v} = e_{name}.get(raw) if type(raw) is str else None",
                    f"if {v} is None: {v} = {slow}"]
        if kind == "empty-list":  # the usual case of a module's faults: none
            return [f"{v} = () if type(raw) is list and not raw else {slow}"]
        if kind == "vector" and params["n"] is not None and params["n"] <= 4:
            n = params["n"]
            env[f"lo_{name}"], env[f"hi_{name}"] = params["lo"], params["hi"]
            items = [f"x{i}" for i in range(n)]
            ok = " and ".join(f"type({x}) is float and {x} - {x} == 0.0 and "
                              f"lo_{name} <= {x} <= hi_{name}" for x in items)
            if params["unit"]:
                ok += " and abs(sqrt(" + " + ".join(f"{x} * {x}" for x in items) + \
                      ") - 1.0) <= 1e-3"
            return [f"if type(raw) is list and len(raw) == {n}:",
                    f"    {', '.join(items)}, = raw",
                    f"    {v} = ({', '.join(items)},) if {ok} else {slow}",
                    f"else: {v} = {slow}"]
        return [f"{v} = {slow}"]


_MISSING_FIELD: Any = object()
_CODECS: dict[type, _Codec] = {}


def _codec(cls: type[Message]) -> _Codec:
    codec = _CODECS.get(cls)
    if codec is None:
        codec = _CODECS[cls] = _Codec(cls)
    return codec


def checks_of(cls: type) -> dict[str, tuple[FieldCheck, bool]]:
    checks = _CHECK_CACHE.get(cls)
    if checks is None:
        checks = {}
        for f in dataclasses.fields(cls):
            required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
            checks[f.name] = (f.metadata["check"], required)
        _CHECK_CACHE[cls] = checks
    return checks


def message_list(cls: type[Message], max_len: int = MAX_MEMBERS) -> FieldCheck:
    """A list of at most ``max_len`` messages of ``cls`` (each a map, as on its own key), no
    two with the same ``id``; a bad one's SchemaError names its place in the list."""

    def check(msg: str, name: str, raw: Any) -> tuple[Message, ...]:
        if not isinstance(raw, list | tuple):
            raise SchemaError(msg, name, f"must be a list, got {type(raw).__name__}")
        if len(raw) > max_len:
            raise SchemaError(msg, name, f"must have at most {max_len} elements")
        out = []
        for i, item in enumerate(raw):
            try:
                out.append(item if isinstance(item, cls) else cls.from_dict(item))
            except SchemaError as exc:
                raise SchemaError(msg, f"{name}[{i}]", str(exc)) from None
        ids = [getattr(m, "id", None) for m in out]
        if len(set(ids)) != len(ids):
            raise SchemaError(msg, name, "must not repeat a module's id")
        return tuple(out)

    return with_fast_path(check, "messages", cls=cls, max_len=max_len)


def decode_map(payload: bytes) -> Mapping[str, Any]:
    """Decode any message as a plain map, as a generic msgpack reader would (for tools)."""
    data = msgpack.unpackb(bytes(payload), raw=False)
    if not isinstance(data, dict):
        raise SchemaError("Message", "", "must be a map")
    return data
