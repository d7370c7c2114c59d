"""Message types of the wire contract and their msgpack encoding.

Each message is one msgpack map with string keys, a schema version ``v`` (the major version,
an integer), floats in SI units and lists for vectors, so that a generic msgpack decoder in any
language reads it. ``decode`` checks every field (type, length, finiteness, range, id pattern)
and the version, and raises :class:`~schemas.errors.SchemaError` naming the message and field;
unknown extra fields are ignored so that newer minor revisions stay readable, and a newer major
version is refused.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, ClassVar, Self

import msgpack

from schemas.errors import SchemaError

SCHEMA_VERSION = 1
"""Major version of the wire contract. Backward-compatible additions keep it."""

MAX_MESSAGE_BYTES = 65536
ID_PATTERN = re.compile(r"[a-z0-9_-]{1,64}")
MAX_MEMBERS = 256
LEAVING = "leaving"
"""In a ModuleState's ``faults``: the module is being stopped; ramp its share out."""


class ModuleMode(StrEnum):
    """Agent modes (docs/design.md), in their order of escalation."""

    STANDBY = "STANDBY"
    ACTIVE = "ACTIVE"
    HOLD = "HOLD"
    SAFE = "SAFE"
    FAULT = "FAULT"


class SetpointMode(StrEnum):
    """What a setpoint asks of a module: track its tension, or lock its cable length."""

    ACTIVE = "ACTIVE"
    SAFE = "SAFE"


class CoordinatorMode(StrEnum):
    """The coordinator's own mode."""

    IDLE = "IDLE"  # no module commanded yet
    ACTIVE = "ACTIVE"  # solving and commanding tensions
    SAFE = "SAFE"  # the modules cannot make the wrench: every module commanded SAFE
    STANDBY = "STANDBY"  # another coordinator holds the rig: this one does not command


class PoseSource(StrEnum):
    """Where a payload pose estimate came from."""

    FK = "fk"  # forward kinematics from the modules' cable lengths and directions
    MOCAP = "mocap"  # motion capture (in simulation, the sim's true pose)
    NONE = "none"  # no estimate yet


# --------------------------------------------------------------------------- field checks

_Check = Callable[[str, str, Any], Any]
"""A field check: (message name, field name, raw value) -> decoded value, or SchemaError."""


def _finite(msg: str, name: str, raw: Any) -> float:
    if isinstance(raw, bool) or not isinstance(raw, int | float):
        raise SchemaError(msg, name, f"must be a number, got {type(raw).__name__}")
    value = float(raw)
    if not math.isfinite(value):
        raise SchemaError(msg, name, f"must be finite, got {value}")
    return value


def f64(lo: float = -math.inf, hi: float = math.inf) -> _Check:
    """A finite float in ``[lo, hi]``."""

    def check(msg: str, name: str, raw: Any) -> float:
        value = _finite(msg, name, raw)
        if not lo <= value <= hi:
            raise SchemaError(msg, name, f"must be in [{lo}, {hi}], got {value}")
        return value

    return _fast(check, "float", lo=lo, hi=hi)


def i64(lo: int = 0, hi: int = 2**63 - 1) -> _Check:
    """An integer in ``[lo, hi]``."""

    def check(msg: str, name: str, raw: Any) -> int:
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise SchemaError(msg, name, f"must be an integer, got {type(raw).__name__}")
        if not lo <= raw <= hi:
            raise SchemaError(msg, name, f"must be in [{lo}, {hi}], got {raw}")
        return raw

    return _fast(check, "int", lo=lo, hi=hi)


def _boolean(msg: str, name: str, raw: Any) -> bool:
    if not isinstance(raw, bool):
        raise SchemaError(msg, name, f"must be a boolean, got {type(raw).__name__}")
    return raw


def _fast(check: _Check, kind: str, **params: Any) -> _Check:
    """Mark a check with what the generated decoder may test inline (see ``_codec``)."""
    check.fast = (kind, params)  # type: ignore[attr-defined]
    return check


boolean = _fast(_boolean, "bool")
"""A msgpack boolean."""


def text(max_len: int = 256, pattern: re.Pattern[str] | None = None) -> _Check:
    """A string of at most ``max_len`` characters, matching ``pattern`` if given."""

    def check(msg: str, name: str, raw: Any) -> str:
        if not isinstance(raw, str):
            raise SchemaError(msg, name, f"must be a string, got {type(raw).__name__}")
        if len(raw) > max_len:
            raise SchemaError(msg, name, f"must be at most {max_len} characters long")
        if pattern is not None and not pattern.fullmatch(raw):
            raise SchemaError(msg, name, f"must match {pattern.pattern}, got {raw!r}")
        return raw

    return _fast(check, "str", max_len=max_len, pattern=pattern)


ident = text(64, ID_PATTERN)


def choice(enum: type[StrEnum]) -> _Check:
    """One of the values of ``enum``."""

    def check(msg: str, name: str, raw: Any) -> StrEnum:
        if not isinstance(raw, str):
            raise SchemaError(msg, name, f"must be a string, got {type(raw).__name__}")
        try:
            return enum(raw)
        except ValueError:
            allowed = ", ".join(e.value for e in enum)
            raise SchemaError(msg, name, f"must be one of {allowed}, got {raw!r}") from None

    return _fast(check, "enum", values={e.value: e for e in enum})


def vector(
    n: int | None = None, max_len: int = 64, unit: bool = False, lo: float = -math.inf,
    hi: float = math.inf,
) -> _Check:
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

    return _fast(check, "vector", n=n, max_len=max_len, unit=unit, lo=lo, hi=hi)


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


def message_list(cls: type[Message], max_len: int = MAX_MEMBERS) -> _Check:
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

    return _fast(check, "messages", cls=cls, max_len=max_len)


MAX_ROWS = 10000  # rows of a list-of-lists argument
_ARG_NAME = re.compile(r"[a-z][a-z0-9_]{0,31}")


def arguments(msg: str, name: str, raw: Any) -> dict[str, Any]:
    """A map of named operator arguments: numbers, strings, booleans, lists of numbers or
    lists of lists of numbers (a path's waypoints)."""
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


def spec(check: _Check, **kwargs: Any) -> Any:
    """A dataclass field carrying its wire check."""
    return field(metadata={"check": check}, **kwargs)


# --------------------------------------------------------------------------- messages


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
        for name in _checks_of(type(self)):
            out[name] = _plain(getattr(self, name))
        return out

    def encode(self) -> bytes:
        """The msgpack bytes of this message (``to_dict``, packed: msgpack writes tuples as
        arrays and the StrEnums as their strings)."""
        return _codec(type(self)).encode(self)

    @classmethod
    def from_dict(cls, data: Any) -> Self:
        """Validate a decoded map and build the message; SchemaError if it is not valid."""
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
        return _codec(cls).build(data)

    @classmethod
    def _from_fields(cls, data: dict[str, Any]) -> Self:
        """The field-by-field validation (the generated decoder's slow path and reference)."""
        values: dict[str, Any] = {}
        for name, (check, required) in _checks_of(cls).items():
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
        raw = bytes(payload)
        if len(raw) > MAX_MESSAGE_BYTES:
            raise SchemaError(cls.NAME, "", f"is {len(raw)} bytes, over {MAX_MESSAGE_BYTES}")
        try:
            data = _unpackb(raw, raw=False, strict_map_key=False)
        except Exception as exc:  # msgpack raises many types for bad bytes
            raise SchemaError(cls.NAME, "", f"is not valid msgpack ({exc})") from None
        return cls.from_dict(data)

    def _validate(self) -> None:
        """Checks across fields; subclasses override."""


_CHECK_CACHE: dict[type, dict[str, tuple[_Check, bool]]] = {}
_unpackb = msgpack.unpackb


class _Codec:
    """A message class's encoder and field validation, generated once from its field checks:
    the common case (a float that is a finite float in range, an id that matches...) is
    tested inline; anything else goes through the field's own check, which raises the
    SchemaError naming the field. Decoding a ModuleState took 11 us field by field here."""

    def __init__(self, cls: type[Message]) -> None:
        checks = _checks_of(cls)
        env: dict[str, Any] = {"cls": cls, "N": cls.NAME, "SchemaError": SchemaError,
                               "packb": msgpack.packb, "MISSING": _MISSING_FIELD,
                               "sqrt": math.sqrt}
        defaults = {f.name: f for f in dataclasses.fields(cls)}
        lines = ["def build(data):", "    get = data.get"]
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
        lines += [f"    m = cls({args})", "    m._validate()", "    return m"]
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
        exec("\n".join(lines), env)
        self.build = env["build"]
        self.plain: Callable[[Message], dict[str, Any]] = env["plain"]
        self.encode = env["encode"]

    @staticmethod
    def _inline(name: str, check: _Check, slow: str, env: dict[str, Any]) -> list[str]:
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


def _checks_of(cls: type) -> dict[str, tuple[_Check, bool]]:
    checks = _CHECK_CACHE.get(cls)
    if checks is None:
        checks = {}
        for f in dataclasses.fields(cls):
            required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
            checks[f.name] = (f.metadata["check"], required)
        _CHECK_CACHE[cls] = checks
    return checks


_stamp = f64(0.0)
_seq = i64(0)
_vec3 = vector(3)
_vec6 = vector(6)
_force = f64(0.0, 1e7)


@dataclass(frozen=True, slots=True)
class ModuleInfo(Message):
    """What a module is: its geometry, limits and hardware. Published on join and queryable."""

    NAME: ClassVar[str] = "ModuleInfo"
    id: str = spec(ident)
    anchor: tuple[float, float, float] = spec(_vec3)
    attachment: tuple[float, float, float] = spec(_vec3)
    t_min: float = spec(_force)
    t_max: float = spec(_force)
    tension_rate_max: float = spec(f64(0.0, 1e9))
    backend: str = spec(text(64, re.compile(r"[A-Za-z0-9_.:-]+")))
    stamp: float = spec(_stamp, default=0.0)
    tension_source: str = spec(text(16), default="load-cell")  # or "current" (no load cell)

    def _validate(self) -> None:
        if self.t_min > self.t_max:
            raise SchemaError(self.NAME, "t_min", f"{self.t_min} exceeds t_max {self.t_max}")


@dataclass(frozen=True, slots=True)
class ModuleState(Message):
    """A module's measured state, published by its agent at >= 500 Hz."""

    NAME: ClassVar[str] = "ModuleState"
    id: str = spec(ident)
    seq: int = spec(_seq)
    mode: ModuleMode = spec(choice(ModuleMode))
    tension: float = spec(f64(-1e7, 1e7))  # measured, N; a load cell can read below zero
    tension_cmd: float = spec(_force)
    u: tuple[float, float, float] = spec(vector(3, unit=True))
    length: float = spec(f64(0.0, 1e4))
    speed: float = spec(f64(-1e3, 1e3))
    current: float = spec(f64(-1e4, 1e4))
    faults: tuple[str, ...] = spec(text_list, default=())
    setpoint_seq: int = spec(_seq, default=0)
    stamp: float = spec(_stamp, default=0.0)
    rejected: int = spec(_seq, default=0)  # setpoints refused so far
    reject_reason: str = spec(text(256), default="")  # why the last one was
    # rad: its base's roll and pitch from its IMU (low-passed); u is in its base's frame
    tilt: tuple[float, float] = spec(vector(2, lo=-math.pi / 2, hi=math.pi / 2),
                                     default=(0.0, 0.0))


@dataclass(frozen=True, slots=True)
class TensionSetpoint(Message):
    """The coordinator's tension for one module. Within an ``epoch``, ``seq`` strictly
    increases: a module follows only a setpoint newer than the last it followed, and only
    for ``hold_after`` of its own clock (no time-to-live on the wire: judging a setpoint's age
    by its sender's stamp would need the machines' clocks in step).

    ``mode`` SAFE tells the module to lock its cable length. ``state_seq`` is the ``seq`` of
    the newest ModuleState of that module the QP saw (for round-trip measurement).
    """

    NAME: ClassVar[str] = "TensionSetpoint"
    id: str = spec(ident)
    seq: int = spec(_seq)
    epoch: int = spec(_seq)
    tension: float = spec(_force)
    mode: SetpointMode = spec(choice(SetpointMode), default=SetpointMode.ACTIVE)
    state_seq: int = spec(_seq, default=0)
    stamp: float = spec(_stamp, default=0.0)


@dataclass(frozen=True, slots=True)
class ModuleStates(Message):
    """The states of one module computer's modules of one period, in one message
    (``co3mandr/R/computer/C/states``): each exactly its ModuleState, as the module would put
    it on its own key. The coordinator takes from it only the states of the modules the rig
    file gives that computer."""

    NAME: ClassVar[str] = "ModuleStates"
    computer: str = spec(ident)
    states: tuple[ModuleState, ...] = spec(message_list(ModuleState))


@dataclass(frozen=True, slots=True)
class TensionSetpoints(Message):
    """One cycle's setpoints of one module computer's modules, in one message
    (``co3mandr/R/computer/C/setpoints``): each exactly its TensionSetpoint, which each
    module follows as one on its own key."""

    NAME: ClassVar[str] = "TensionSetpoints"
    computer: str = spec(ident)
    setpoints: tuple[TensionSetpoint, ...] = spec(message_list(TensionSetpoint))


@dataclass(frozen=True, slots=True)
class PayloadState(Message):
    """The payload pose estimate the coordinator controls on (reference point: the COM)."""

    NAME: ClassVar[str] = "PayloadState"
    seq: int = spec(_seq)
    position: tuple[float, float, float] = spec(_vec3)
    quaternion: tuple[float, float, float, float] = spec(vector(4, unit=True))  # w, x, y, z
    velocity: tuple[float, float, float] = spec(_vec3)
    angular_velocity: tuple[float, float, float] = spec(_vec3)
    source: PoseSource = spec(choice(PoseSource))
    stamp: float = spec(_stamp, default=0.0)


@dataclass(frozen=True, slots=True)
class CoordinatorStatus(Message):
    """The coordinator's summary, 10-50 Hz: members, their tensions and the QP's outcome.

    Wrenches are full 6-vectors ``[Fx, Fy, Fz, Mx, My, Mz]``; rows the rig does not control
    are zero.
    """

    NAME: ClassVar[str] = "CoordinatorStatus"
    epoch: int = spec(_seq)
    mode: CoordinatorMode = spec(choice(CoordinatorMode))
    members: tuple[str, ...] = spec(id_list)
    tensions: tuple[float, ...] = spec(vector(max_len=MAX_MEMBERS))
    wrench_des: tuple[float, ...] = spec(_vec6)
    wrench: tuple[float, ...] = spec(_vec6)
    residual: tuple[float, ...] = spec(_vec6)
    feasible: bool = spec(boolean)
    solve_us: float = spec(f64(0.0))
    seq: int = spec(_seq, default=0)
    qp_hz: float = spec(f64(0.0), default=0.0)
    cycle_us: float = spec(f64(0.0), default=0.0)
    pose_error: float = spec(f64(0.0), default=0.0)
    position: tuple[float, ...] = spec(_vec3, default=(0.0, 0.0, 0.0))
    target: tuple[float, ...] = spec(_vec3, default=(0.0, 0.0, 0.0))
    modes: tuple[str, ...] = spec(text_list, default=())
    loop_hz: tuple[float, ...] = spec(vector(max_len=MAX_MEMBERS, lo=0.0), default=())
    stamp: float = spec(_stamp, default=0.0)
    # the wrench source (hold, stop, goto, path, jog, amplify) and its motion: ``motion``
    # counts accepted motion commands (an OperatorReply gives the number of its own);
    # ``arrived``: that motion is over and the payload is at its goal within the rig's
    # position and orientation tolerances
    source: str = spec(text(16), default="")
    motion: int = spec(_seq, default=0)
    arrived: bool = spec(boolean, default=False)
    quaternion: tuple[float, ...] = spec(vector(4, unit=True), default=(1.0, 0.0, 0.0, 0.0))
    target_quaternion: tuple[float, ...] = spec(vector(4, unit=True),
                                                default=(1.0, 0.0, 0.0, 0.0))
    orientation_error: float = spec(f64(0.0), default=0.0)  # rad, to the goal
    external: tuple[float, ...] = spec(_vec6, default=(0.0,) * 6)  # estimated, N and N m
    out: tuple[str, ...] = spec(text_list, default=())  # "module: why" of each dropped module
    # what the rig steps on ("wall", "sim"; "" from an older coordinator), the sim's real-time
    # factor (0: no sim heard), and the rates qp_hz and loop_hz are measured against
    clock: str = spec(text(8), default="")
    realtime_factor: float = spec(f64(0.0), default=0.0)
    qp_target: float = spec(f64(0.0), default=0.0)
    loop_target: float = spec(f64(0.0), default=0.0)
    # QP cycles since the coordinator started that began more than a period late (a deadline
    # missed: the machine could not keep the rate), reported, not averaged away
    late_cycles: int = spec(_seq, default=0)
    # the anchor watch: why the payload is held for a module that moved ("" while all is well)
    anchor_watch: str = spec(text(256), default="")
    # s: the rig's time at this status, the one clock every tool reads the rig by: on the
    # sim's clock the sim's time, else the coordinator computer's wall clock (Unix time)
    rig_time: float = spec(f64(0.0), default=0.0)

    def _validate(self) -> None:
        if len(self.tensions) != len(self.members):
            raise SchemaError(self.NAME, "tensions", "must have one entry per member")
        for name in ("modes", "loop_hz"):
            if getattr(self, name) and len(getattr(self, name)) != len(self.members):
                raise SchemaError(self.NAME, name, "must have one entry per member")


@dataclass(frozen=True, slots=True)
class EStop(Message):
    """An emergency stop (``engage``) or its explicit release, from any operator tool."""

    NAME: ClassVar[str] = "EStop"
    engage: bool = spec(boolean)
    source: str = spec(text(128))
    reason: str = spec(text(1024), default="")
    stamp: float = spec(_stamp, default=0.0)


_COMMAND = re.compile(r"[a-z][a-z0-9_-]{0,31}")


@dataclass(frozen=True, slots=True)
class OperatorCommand(Message):
    """A request to the coordinator's command queryable (``co3mandr/R/coordinator/cmd/NAME``)."""

    NAME: ClassVar[str] = "OperatorCommand"
    command: str = spec(text(32, _COMMAND))
    args: dict[str, Any] = spec(arguments, default_factory=dict)
    stamp: float = spec(_stamp, default=0.0)


@dataclass(frozen=True, slots=True)
class OperatorReply(Message):
    """The coordinator's answer to an OperatorCommand."""

    NAME: ClassVar[str] = "OperatorReply"
    ok: bool = spec(boolean)
    message: str = spec(text(4096), default="")
    data: dict[str, Any] = spec(arguments, default_factory=dict)


# ----------------------------------------------------------------- the simulated world

LINK_VERSION = 1
"""Version of the sim link's binary layout (the first byte of every datagram)."""
_LINK_HEAD = struct.Struct("<BBB")  # version, kind, length of the module id
_FRAME_BODY = struct.Struct("<Q10dQ")
_COMMAND_BODY = struct.Struct("<QQd?d")
_FRAME_KIND, _COMMAND_KIND = ord("F"), ord("C")


def _link_records(msg: str, payload: bytes, kind: int, body: struct.Struct
                  ) -> list[tuple[str, int]]:
    """The module id and body start of each record of a sim-link datagram (one record, or
    several back to back: the frames or the commands of the modules of one module computer);
    SchemaError if a record's version, kind or size is not this layout's."""
    out, start, size = [], 0, len(payload)
    while True:
        if size - start < _LINK_HEAD.size:
            raise SchemaError(msg, "", f"is {size} bytes: too short for the header of its "
                              f"record at byte {start}")
        version, got, n = _LINK_HEAD.unpack_from(payload, start)
        if version != LINK_VERSION or got != kind:
            raise SchemaError(msg, "", f"is not a sim-link {chr(kind)} datagram of version "
                              f"{LINK_VERSION} (version {version}, kind {got})")
        begin = start + _LINK_HEAD.size
        end = begin + n + body.size
        if size < end:
            raise SchemaError(msg, "", f"is {size} bytes: its record at byte {start} needs "
                              f"{end}")
        try:
            module_id = payload[begin:begin + n].decode()
        except UnicodeDecodeError:
            raise SchemaError(msg, "id", "is not UTF-8") from None
        if not ID_PATTERN.fullmatch(module_id):
            raise SchemaError(msg, "id", f"{module_id!r} is not a module id")
        out.append((module_id, begin + n))
        if end == size:
            return out
        start = end


def _link_id(msg: str, payload: bytes, kind: int, body: struct.Struct) -> tuple[str, int]:
    """The module id of a sim-link datagram of one record and where its body starts;
    SchemaError if it is not one record of this layout."""
    records = _link_records(msg, payload, kind, body)
    if len(records) != 1:
        raise SchemaError(msg, "", f"holds {len(records)} records, not one")
    return records[0]


@functools.lru_cache(maxsize=4096)  # the sim's and the agents' hot path: a few ids, each often
def _link_head(module_id: str, kind: int) -> bytes:
    raw = module_id.encode()
    return _LINK_HEAD.pack(LINK_VERSION, kind, len(raw)) + raw


@dataclass(frozen=True, slots=True)
class SensorFrame(Message):
    """One module's raw sensor readings from the simulated world (its hardware's frame).

    On the sim link (a hardware bus, not the rig's network) it travels in a fixed binary
    layout, as a drive's frame would: :meth:`encode` and :meth:`decode` (and the tuple of
    :meth:`unpack`, the tension loop's hot path) check the layout and the id, not the values:
    a reading is what the sensor says, and the agent judges it (a non-finite one is a fault)."""

    NAME: ClassVar[str] = "SensorFrame"
    id: str = spec(ident)
    seq: int = spec(_seq)
    t: float = spec(f64(0.0))  # world time, s
    load_cell: float = spec(f64(-1e7, 1e7))  # N
    yaw: float = spec(f64(-10.0, 10.0))  # rad, quantised by the encoder
    pitch: float = spec(f64(-10.0, 10.0))  # rad
    drum_angle: float = spec(f64(-1e9, 1e9))  # rad, the drum encoder
    drum_speed: float = spec(f64(-1e6, 1e6))  # rad/s
    current: float = spec(f64(-1e4, 1e4))  # A, measured motor current
    imu_accel: tuple[float, float, float] = spec(_vec3, default=(0.0, 0.0, 9.81))
    command_seq: int = spec(_seq, default=0)  # seq of the last actuator command applied

    def encode(self) -> bytes:
        """The frame's sim-link datagram."""
        return _link_head(self.id, _FRAME_KIND) + _FRAME_BODY.pack(
            self.seq, self.t, self.load_cell, self.yaw, self.pitch, self.drum_angle,
            self.drum_speed, self.current, *self.imu_accel, self.command_seq)

    @staticmethod
    def pack(module_id: str, seq: int, t: float, load_cell: float, yaw: float, pitch: float,
             drum_angle: float, drum_speed: float, current: float,
             imu_accel: tuple[float, float, float], command_seq: int) -> bytes:
        """A frame's datagram from its values (the sim's hot path: no object built)."""
        return _link_head(module_id, _FRAME_KIND) + _FRAME_BODY.pack(
            seq, t, load_cell, yaw, pitch, drum_angle, drum_speed, current, *imu_accel,
            command_seq)

    @classmethod
    def unpack(cls, payload: bytes) -> tuple[Any, ...]:
        """``(id, seq, t, load_cell, yaw, pitch, drum_angle, drum_speed, current, ax, ay, az,
        command_seq)`` of a datagram; SchemaError if it is not a frame."""
        module_id, start = _link_id(cls.NAME, payload, _FRAME_KIND, _FRAME_BODY)
        return (module_id, *_FRAME_BODY.unpack_from(payload, start))

    @classmethod
    def unpack_all(cls, payload: bytes) -> list[tuple[Any, ...]]:
        """:meth:`unpack` of every frame of a datagram of one or more (a module computer's
        modules' frames of one period); SchemaError if any is not a frame."""
        unpack = _FRAME_BODY.unpack_from
        return [(module_id, *unpack(payload, start)) for module_id, start in
                _link_records(cls.NAME, payload, _FRAME_KIND, _FRAME_BODY)]

    @classmethod
    def decode(cls, payload: bytes | bytearray | memoryview) -> Self:
        """The frame of a sim-link datagram; SchemaError if it is not one."""
        v = cls.unpack(bytes(payload))
        return cls(v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8],
                   (v[9], v[10], v[11]), v[12])


@dataclass(frozen=True, slots=True)
class ActuatorCommand(Message):
    """A module's command to its simulated drive: motor current, or a locked drum.

    ``seq`` counts commands from 1; a command with ``seq`` 0 only attaches its sender to the
    sim link (the sim then sends it this module's frames) and commands nothing.
    ``frame_seq``: the frame this command answers (0: none), which a sim on its own clock
    waits for before it steps again; ``seq`` 0 with a ``frame_seq`` is that answer alone (an
    emulated CAN module's on the sim's clock: its command went to the drive over its bus).
    The same fixed binary layout as :class:`SensorFrame`."""

    NAME: ClassVar[str] = "ActuatorCommand"
    id: str = spec(ident)
    seq: int = spec(_seq)
    current: float = spec(f64(-1e4, 1e4))  # A
    brake: bool = spec(boolean, default=False)
    stamp: float = spec(_stamp, default=0.0)  # wall-clock time of the loop step that sent it
    frame_seq: int = spec(_seq, default=0)

    def encode(self) -> bytes:
        """The command's sim-link datagram."""
        return _link_head(self.id, _COMMAND_KIND) + _COMMAND_BODY.pack(
            self.seq, self.frame_seq, self.current, self.brake, self.stamp)

    @classmethod
    def decode(cls, payload: bytes | bytearray | memoryview) -> Self:
        """The command of a sim-link datagram; SchemaError if it is not one, or if its
        current is not finite (a drive must never be driven by one)."""
        raw = bytes(payload)
        return cls._command(raw, *_link_id(cls.NAME, raw, _COMMAND_KIND, _COMMAND_BODY))

    @classmethod
    def decode_all(cls, payload: bytes) -> list[Self]:
        """The commands of a datagram of one or more (a module computer's modules' commands
        of one period); SchemaError if any is not a command."""
        return [cls._command(payload, module_id, start) for module_id, start in
                _link_records(cls.NAME, payload, _COMMAND_KIND, _COMMAND_BODY)]

    @classmethod
    def _command(cls, raw: bytes, module_id: str, start: int) -> Self:
        seq, frame_seq, current, brake, stamp = _COMMAND_BODY.unpack_from(raw, start)
        if not -1e4 <= current <= 1e4:
            raise SchemaError(cls.NAME, "current", f"must be a finite current within 1e4 A, "
                              f"got {current}")
        return cls(module_id, seq, current, brake, stamp, frame_seq)


LINK_MESSAGES: tuple[type[Message], ...] = (SensorFrame, ActuatorCommand)
"""The sim link's messages: fixed binary datagrams on a hardware bus, not msgpack maps."""


@dataclass(frozen=True, slots=True)
class MocapPose(Message):
    """The payload's pose as a motion-capture system measures it (``co3mandr/R/mocap/pose``).

    The sim publishes it in place of a motion-capture system; a bridge for a real one publishes
    the same. A system that measures only the pose sends its differentiated pose as the
    velocities. ``stamp``: wall-clock time of the measurement.
    """

    NAME: ClassVar[str] = "MocapPose"
    seq: int = spec(_seq)
    position: tuple[float, float, float] = spec(_vec3)
    quaternion: tuple[float, float, float, float] = spec(vector(4, unit=True))  # w, x, y, z
    velocity: tuple[float, float, float] = spec(_vec3)
    angular_velocity: tuple[float, float, float] = spec(_vec3)
    stamp: float = spec(_stamp, default=0.0)


@dataclass(frozen=True, slots=True)
class SimLink(Message):
    """Where the sim takes its modules' actuator commands and sends their sensor frames: a UDP
    endpoint (``udp/HOST:PORT``), the simulated hardware bus (the sim answers it on
    ``co3mandr/R/sim/link``)."""

    NAME: ClassVar[str] = "SimLink"
    endpoint: str = spec(text(256))


CLOCKS = ("wall", "sim")
"""What a rig's processes step on: the wall clock (the default: an operator expects real
time), or the sim's time, which the sim advances in lockstep with its modules and
coordinator (``--clock sim``: a simulated rig that is right however slow the machine)."""


def checked_clock(clock: str) -> str:
    """``clock`` if it is one of :data:`CLOCKS`; ValueError saying which are, otherwise."""
    if clock not in CLOCKS:
        raise ValueError(f"clock must be one of {', '.join(CLOCKS)}, got {clock!r}")
    return clock


LOCKSTEP_WAIT = 0.25
"""s of wall clock the sim on its own clock waits for a module's command or the
coordinator's cycle before it steps without it (a process that stopped answering; its
watchdogs then act as on the wall clock)."""


@dataclass(frozen=True, slots=True)
class SimClock(Message):
    """The sim's time (``co3mandr/R/sim/clock``): on the sim clock, one tick per QP period of
    simulated time, which the coordinator cycles on and answers with a CoordinatorCycle; on
    the wall clock, ten a second, for the real-time factor. ``realtime_factor``: simulated
    seconds per wall second over about the last second."""

    NAME: ClassVar[str] = "SimClock"
    seq: int = spec(_seq)
    t: float = spec(f64(0.0))  # simulated time, s
    realtime_factor: float = spec(f64(0.0))
    lockstep: bool = spec(boolean, default=False)  # the rig steps on this clock
    stamp: float = spec(_stamp, default=0.0)  # wall-clock time of the tick


@dataclass(frozen=True, slots=True)
class CoordinatorCycle(Message):
    """A coordinator on the sim's clock has cycled for the tick of time ``t`` and put its
    setpoints (``co3mandr/R/coordinator/cycle``): the sim steps on once it is in."""

    NAME: ClassVar[str] = "CoordinatorCycle"
    epoch: int = spec(_seq)
    t: float = spec(f64(0.0))


@dataclass(frozen=True, slots=True)
class SimPose(Message):
    """The simulated payload's true pose (the motion-capture source in simulation)."""

    NAME: ClassVar[str] = "SimPose"
    seq: int = spec(_seq)
    t: float = spec(f64(0.0))
    position: tuple[float, float, float] = spec(_vec3)
    quaternion: tuple[float, float, float, float] = spec(vector(4, unit=True))
    velocity: tuple[float, float, float] = spec(_vec3)
    angular_velocity: tuple[float, float, float] = spec(_vec3)
    tensions: tuple[float, ...] = spec(vector(max_len=MAX_MEMBERS), default=())  # true, N,
    # one per module of the rig file, in its order


@dataclass(frozen=True, slots=True)
class SimDisturbance(Message):
    """An external wrench on the simulated payload (an operator's push), held until replaced."""

    NAME: ClassVar[str] = "SimDisturbance"
    wrench: tuple[float, ...] = spec(_vec6)


class FaultKind(StrEnum):
    """A fault the sim can inject into one module: into the world (the first four and
    ``anchor-shift``), or into the module's emulated CAN bus and drive (``can-*``,
    ``drive-fault``; a module without an emulated drive refuses them)."""

    CUT_CABLE = "cut-cable"
    DROP_SENSOR = "drop-sensor"
    STICK_MOTOR = "stick-motor"
    FREEZE_SENSORS = "freeze-sensors"
    CAN_SILENT = "can-silent"  # the drive hears and answers nothing (its CAN cable pulled)
    CAN_LATE = "can-late"  # the drive's replies arrive late (CAN_LATE_S)
    CAN_FOREIGN = "can-foreign"  # a node of another id talks on the bus
    CAN_GARBAGE = "can-garbage"  # frames the protocol cannot read
    CAN_ERROR_FRAMES = "can-error-frames"  # CAN error frames (a noisy bus)
    CAN_BUS_OFF = "can-bus-off"  # the module's bus goes bus-off (every node on it)
    DRIVE_FAULT = "drive-fault"  # the drive faults (ODrive: DRV_FAULT; MIT: it leaves motor mode)
    ANCHOR_SHIFT = "anchor-shift"  # the module's base slides by offset and tips by tilt


CAN_LATE_S = 0.005  # how late a drive's replies come under FaultKind.CAN_LATE


@dataclass(frozen=True, slots=True)
class SimFault(Message):
    """A fault injected into the simulated world (``co3mandr/R/sim/fault``): ``on`` False
    clears it (a cut cable stays cut)."""

    NAME: ClassVar[str] = "SimFault"
    module: str = spec(ident)
    fault: FaultKind = spec(choice(FaultKind))
    on: bool = spec(boolean, default=True)
    # anchor-shift: the slide (m, world), the tip (roll, pitch, rad), at once or over ``over`` s
    offset: tuple[float, ...] = spec(vector(3, lo=-1.0, hi=1.0), default=(0.0, 0.0, 0.0))
    tilt: tuple[float, ...] = spec(vector(2, lo=-0.2, hi=0.2), default=(0.0, 0.0))
    over: float = spec(f64(0.0, 3600.0), default=0.0)


ALL_MESSAGES: tuple[type[Message], ...] = (
    ModuleInfo, ModuleState, TensionSetpoint, PayloadState, CoordinatorStatus, EStop,
    OperatorCommand, OperatorReply, MocapPose, SensorFrame, ActuatorCommand, SimLink, SimPose,
    SimDisturbance, SimFault, SimClock, CoordinatorCycle, ModuleStates, TensionSetpoints,
)


def decode_map(payload: bytes) -> Mapping[str, Any]:
    """Decode any message as a plain map, as a generic msgpack reader would (for tools)."""
    data = msgpack.unpackb(bytes(payload), raw=False)
    if not isinstance(data, dict):
        raise SchemaError("Message", "", "must be a map")
    return data
