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

from schemas.codec import checks_of, unpack
from schemas.errors import SchemaError
from schemas.fields import MAX_MEMBERS
from schemas.messages import ModuleMode, ModuleState, ModuleStates

_COMPUTER = checks_of(ModuleStates)["computer"][0]  # a batch's computer's own check
FIELDS = tuple(checks_of(ModuleState))
"""A state's fields, in the order of its values."""
MODES = tuple(ModuleMode)
"""The modes by their codes in :attr:`StateRows.modes` (the order of escalation)."""
MODE_CODE = {mode: code for code, mode in enumerate(MODES)}
NO_MODE = -1  # the code of a module with no state yet (:class:`coordinator.states.Newest`)

Values = tuple[Any, ...]  # one state's field values, in FIELDS' order

(AT_ID, AT_SEQ, AT_MODE, AT_TENSION, AT_CMD, AT_U, AT_LENGTH, AT_SPEED, AT_CURRENT, AT_FAULTS,
 AT_SP_SEQ, AT_STAMP, AT_REJECTED, AT_REASON, AT_TILT) = range(len(FIELDS))
"""Where each field is in a state's values."""
assert FIELDS[AT_TILT] == "tilt" and FIELDS[AT_STAMP] == "stamp" and FIELDS[AT_U] == "u"
_SCALARS = (AT_TENSION, AT_CMD, AT_LENGTH, AT_SPEED, AT_STAMP)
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
        return str(self.values[AT_ID])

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
        try:  # the batch's own checks, but each state's values kept, not made a message
            computer = _COMPUTER(cls.NAME, "computer", ModuleStates.checked_map(data)["computer"])
            states = data["states"]
            if type(states) is list and len(states) <= MAX_MEMBERS:
                values = [ModuleState.field_values(s) for s in states]
                if len({v[AT_ID] for v in values}) == len(values):
                    return cls(computer, values)
        except (SchemaError, KeyError):
            pass  # the message's own decode names the state and field
        batch = ModuleStates.from_dict(data)  # raises the SchemaError that names the field
        return cls(batch.computer, [values_of(s) for s in batch.states])


values_of: Callable[[ModuleState], Values] = operator.attrgetter(*FIELDS)
"""A state's values (its fields in FIELDS' order)."""


def readings_of(values: Values) -> tuple[float, ...]:
    """A state's :data:`READINGS`, from its values."""
    (ux, uy, uz), (roll, pitch) = values[AT_U], values[AT_TILT]
    return (values[AT_TENSION], values[AT_CMD], values[AT_LENGTH], values[AT_SPEED],
            values[AT_STAMP], ux, uy, uz, roll, pitch)


class Readings:
    """The columns of a ``readings`` array of :data:`READINGS` (n x 10), as views."""

    __slots__ = ()
    readings: np.ndarray

    tension = property(lambda self: self.readings[:, 0], doc="measured tension (N)")
    tension_cmd = property(lambda self: self.readings[:, 1], doc="tension tracked (N)")
    length = property(lambda self: self.readings[:, 2], doc="cable length read (m)")
    speed = property(lambda self: self.readings[:, 3], doc="cable speed (m/s)")
    stamp = property(lambda self: self.readings[:, 4], doc="the agent's stamp (s)")
    u = property(lambda self: self.readings[:, 5:8], doc="direction, base frame (n x 3)")
    tilt = property(lambda self: self.readings[:, 8:], doc="base roll, pitch (n x 2, rad)")


class StateRows(Readings):
    """States as arrays, one row per state, in the order given (a module may have more than
    one: the newer later): ``seq``, ``modes`` (the codes of :data:`MODES`) and the
    ``readings`` (n x 10, the columns of :data:`READINGS`: ``tension`` ... ``stamp`` each a
    view of one, ``u`` of three, ``tilt`` of two), made when first read; :attr:`values`
    keeps each state's values (a few rows are taken from them: ``coordinator.membership``)."""

    __slots__ = ("_columns", "values")

    def __init__(self, values: Sequence[Values]) -> None:
        self.values = list(values)
        self._columns: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def _made(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        columns = self._columns
        if columns is None:
            n = len(self.values)
            cols = list(zip(*self.values, strict=True)) if n else [() for _ in FIELDS]
            readings = np.empty((n, len(READINGS)))
            if n:
                readings[:, :5] = np.array([cols[k] for k in _SCALARS], dtype=float).T
                readings[:, 5:8] = cols[AT_U]
                readings[:, 8:] = cols[AT_TILT]
            columns = self._columns = (
                np.array(cols[AT_SEQ], dtype=np.int64),
                np.array([MODE_CODE[m] for m in cols[AT_MODE]], dtype=np.int8), readings)
        return columns

    @property
    def ids(self) -> tuple[str, ...]:
        """Each row's module."""
        return tuple(v[AT_ID] for v in self.values)

    @property
    def faults(self) -> tuple[tuple[str, ...], ...]:
        """Each row's faults."""
        return tuple(v[AT_FAULTS] for v in self.values)

    seq = property(lambda self: self._made()[0], doc="each row's seq")
    modes = property(lambda self: self._made()[1], doc="each row's mode, by code")
    readings = property(lambda self: self._made()[2], doc="the rows' READINGS (n x 10)")

    @staticmethod
    def of(states: Sequence[ModuleState]) -> StateRows:
        """The rows of these states."""
        return StateRows([values_of(s) for s in states])

    def __len__(self) -> int:
        return len(self.values)

    def state(self, k: int) -> ModuleState:
        """Row ``k``'s message."""
        return ModuleState(*self.values[k])

    def take(self, keep: Sequence[int]) -> StateRows:
        """The rows at ``keep``, in that order."""
        return StateRows([self.values[i] for i in keep])
