"""The newest state of each module of the rig, as arrays in rig order (issue 33): pure.

:class:`Newest` takes a cycle's :class:`~schemas.rows.StateRows` in one pass per field and
keeps them across cycles; the cycle reads the members' rows by their rig places, and a
module's :class:`~schemas.messages.ModuleState` is built only where one is asked for
(:meth:`Newest.state`: the status, a relocation's checks).
"""

from __future__ import annotations

import math

import numpy as np

from schemas.messages import ModuleState
from schemas.rows import (
    AT_FAULTS,
    AT_SEQ,
    MODE_CODE,
    NO_MODE,
    READINGS,
    Readings,
    StateRows,
    Values,
    readings_of,
    values_of,
)


class Newest(Readings):
    """The newest state of each of ``n`` modules (rig order) and when it arrived (``t``, the
    clock the coordinator follows; ``-inf``: none yet, or its process went)."""

    def __init__(self, n: int) -> None:
        self.values: list[Values | None] = [None] * n
        self._objects: list[ModuleState | None] = [None] * n
        self.t = np.full(n, -math.inf)
        self.seq = np.zeros(n, dtype=np.int64)
        self.modes = np.full(n, NO_MODE, dtype=np.int8)
        self.readings = np.zeros((n, len(READINGS)))  # as StateRows.readings
        self.readings[:, 7] = 1.0  # u straight up until a state says

    def put(self, idx: np.ndarray, rows: StateRows, now: float) -> None:
        """The states of ``rows`` as the newest of the modules at rig places ``idx`` (no
        place twice)."""
        self.t[idx] = now
        self.seq[idx] = rows.seq
        self.modes[idx] = rows.modes
        self.readings[idx] = rows.readings
        values, objects = self.values, self._objects
        for i, v in zip(idx.tolist(), rows.values, strict=True):
            values[i] = v
            objects[i] = None

    def put_one(self, i: int, values: Values, mode: int, now: float) -> None:
        """One state's ``values`` (its mode's code ``mode``) as the newest of the module at
        rig place ``i``."""
        self.t[i] = now
        self.seq[i] = values[AT_SEQ]
        self.modes[i] = mode
        self.readings[i] = readings_of(values)
        self.values[i] = values
        self._objects[i] = None

    def put_state(self, i: int, state: ModuleState, now: float) -> None:
        """One module's state (rig place ``i``) as its newest."""
        self.put_one(i, values_of(state), MODE_CODE[state.mode], now)

    def faults(self, i: int) -> tuple[str, ...]:
        """Module ``i``'s newest state's faults (none without a state)."""
        values = self.values[i]
        return () if values is None else values[AT_FAULTS]

    def state(self, i: int) -> ModuleState | None:
        """Module ``i``'s newest state as its message (None: none yet)."""
        made = self._objects[i]
        if made is None:
            values = self.values[i]
            if values is None:
                return None
            made = self._objects[i] = ModuleState(*values)
        return made
