"""Module states as arrays: the coordinator's input, decoded once (issue 33), pure.

The wire is unchanged: a module's ``ModuleState`` on its own key, a module computer's
``ModuleStates`` batch on its computer's key. :class:`StateBatch` and :class:`OneState`
decode them with exactly those messages' checks (a bad one raises the same SchemaError,
naming its field) into each state's field values, without building the messages;
:class:`StateRows` holds a cycle's states, of any number of batches, as one array per field
(in :data:`FIELDS`' order), and builds a state's :class:`~schemas.messages.ModuleState` only
where one is asked for.
"""

from __future__ import annotations

import operator
from collections.abc import Callable, Sequence
from typing import Any, ClassVar

import numpy as np

from schemas.codec import SCHEMA_VERSION, checks_of, unpack
from schemas.errors import SchemaError
from schemas.fields import ID_PATTERN, MAX_MEMBERS
from schemas.messages import ModuleMode, ModuleState, ModuleStates

FIELDS = tuple(checks_of(ModuleState))
"""A state's fields, in the order of its values."""
MODES = tuple(ModuleMode)
"""The modes by their codes in :attr:`StateRows.modes` (the order of escalation)."""
MODE_CODE = {mode: code for code, mode in enumerate(MODES)}
NO_MODE = -1  # the code of a module with no state yet (:class:`coordinator.states.Newest`)

Values = tuple[Any, ...]  # one state's field values, in FIELDS' order

_ID, _SEQ, _MODE, _TENSION, _CMD, _U, _LENGTH, _SPEED, _CURRENT, _FAULTS, _SP_SEQ, _STAMP, \
    _REJECTED, _REASON, _TILT = range(len(FIELDS))
assert FIELDS[_TILT] == "tilt" and FIELDS[_STAMP] == "stamp" and FIELDS[_U] == "u"
_SCALARS = (_TENSION, _CMD, _LENGTH, _SPEED, _STAMP)
READINGS = ("tension", "tension_cmd", "length", "speed", "stamp", "ux", "uy", "uz", "roll",
            "pitch")
"""The columns of :attr:`StateRows.readings` and :attr:`coordinator.states.Newest.readings`."""


class OneState:
    """A module's own ``ModuleState``, decoded to its values (:meth:`decode`)."""

    NAME: ClassVar[str] = ModuleState.NAME

    def __init__(self, values: Values) -> None:
        self.values = values

    @property
    def id(self) -> str:
        """The module's id."""
        return str(self.values[_ID])

    @classmethod
    def decode(cls, payload: bytes) -> OneState:
        """Its values; SchemaError as ``ModuleState.decode`` gives."""
        return cls(ModuleState.field_values(unpack(cls.NAME, payload)))


class StateBatch:
    """A module computer's ``ModuleStates``, decoded to its states' values (:meth:`decode`)."""

    NAME: ClassVar[str] = ModuleStates.NAME

    def __init__(self, computer: str, values: list[Values]) -> None:
        self.computer = computer
        self.values = values

    @classmethod
    def decode(cls, payload: bytes) -> StateBatch:
        """Its computer and states' values; SchemaError as ``ModuleStates.decode`` gives."""
        data = unpack(cls.NAME, payload)
        if type(data) is dict and type(version := data.get("v")) is int and \
                1 <= version <= SCHEMA_VERSION:
            computer, states = data.get("computer"), data.get("states")
            if type(computer) is str and len(computer) <= 64 and \
                    ID_PATTERN.fullmatch(computer) and type(states) is list and \
                    len(states) <= MAX_MEMBERS:
                try:
                    values = [ModuleState.field_values(s) for s in states]
                except SchemaError:
                    values = None  # the message's own decode names the state and field
                if values is not None and len({v[_ID] for v in values}) == len(values):
                    return cls(computer, values)
        batch = ModuleStates.from_dict(data)  # raises the SchemaError that names the field
        return cls(batch.computer, [_values(s) for s in batch.states])


_values: Callable[[ModuleState], Values] = operator.attrgetter(*FIELDS)
"""A state's values (its fields in FIELDS' order)."""


class StateRows:
    """States as arrays, one row per state, in the order given (a module may have more than
    one: the newer later): ``seq``, ``modes`` (the codes of :data:`MODES`) and the
    ``readings`` (n x 10, the columns of :data:`READINGS`: ``tension`` ... ``stamp`` each a
    view of one, ``u`` of three, ``tilt`` of two); :attr:`values` keeps each state's
    values."""

    __slots__ = ("faults", "ids", "modes", "readings", "seq", "values")

    def __init__(self, values: Sequence[Values]) -> None:
        self.values = list(values)
        n = len(self.values)
        columns = list(zip(*self.values, strict=True)) if n else [() for _ in FIELDS]
        self.ids: tuple[str, ...] = columns[_ID]
        self.seq = np.array(columns[_SEQ], dtype=np.int64)
        self.modes = np.array([MODE_CODE[m] for m in columns[_MODE]], dtype=np.int8)
        readings = self.readings = np.empty((n, len(READINGS)))
        if n:
            readings[:, :5] = np.array([columns[k] for k in _SCALARS], dtype=float).T
            readings[:, 5:8] = columns[_U]
            readings[:, 8:] = columns[_TILT]
        self.faults: tuple[tuple[str, ...], ...] = columns[_FAULTS]

    tension = property(lambda self: self.readings[:, 0], doc="measured tension (N)")
    tension_cmd = property(lambda self: self.readings[:, 1], doc="tension tracked (N)")
    length = property(lambda self: self.readings[:, 2], doc="cable length read (m)")
    speed = property(lambda self: self.readings[:, 3], doc="cable speed (m/s)")
    stamp = property(lambda self: self.readings[:, 4], doc="the agent's stamp (s)")
    u = property(lambda self: self.readings[:, 5:8], doc="direction, base frame (n x 3)")
    tilt = property(lambda self: self.readings[:, 8:], doc="base roll, pitch (n x 2, rad)")

    @staticmethod
    def of(states: Sequence[ModuleState]) -> StateRows:
        """The rows of these states."""
        return StateRows([_values(s) for s in states])

    def __len__(self) -> int:
        return len(self.values)

    def state(self, k: int) -> ModuleState:
        """Row ``k``'s message."""
        return ModuleState(*self.values[k])

    def take(self, keep: Sequence[int]) -> StateRows:
        """The rows at ``keep``, in that order."""
        out = StateRows.__new__(StateRows)
        k = np.asarray(keep, dtype=np.intp)
        out.values = [self.values[i] for i in keep]
        out.ids = tuple(self.ids[i] for i in keep)
        out.faults = tuple(self.faults[i] for i in keep)
        out.seq, out.modes, out.readings = self.seq[k], self.modes[k], self.readings[k]
        return out
