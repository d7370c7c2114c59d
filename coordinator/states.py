"""The newest state of each module of the rig, as arrays in rig order (issue 33): pure.

:class:`Newest` takes a cycle's :class:`~schemas.rows.StateRows` in one pass per field and
keeps them across cycles; the cycle reads the members' rows by index (:meth:`Newest.rows`),
and a module's :class:`~schemas.messages.ModuleState` is built only where one is asked for
(:meth:`Newest.state`: the status, a relocation's checks).
"""

from __future__ import annotations

import math

import numpy as np

from schemas.messages import ModuleState
from schemas.rows import (
    AT_FAULTS,
    AT_SEQ,
    NO_MODE,
    READINGS,
    Readings,
    StateRows,
    Values,
    readings_of,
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
        self.faults: list[tuple[str, ...]] = [()] * n

    def put(self, idx: np.ndarray, rows: StateRows, now: float) -> None:
        """The states of ``rows`` as the newest of the modules at rig places ``idx`` (no
        place twice)."""
        self.t[idx] = now
        self.seq[idx] = rows.seq
        self.modes[idx] = rows.modes
        self.readings[idx] = rows.readings
        values, objects, faults = self.values, self._objects, self.faults
        for i, v in zip(idx.tolist(), rows.values, strict=True):
            values[i] = v
            objects[i] = None
            faults[i] = v[AT_FAULTS]

    def put_one(self, i: int, values: Values, mode: int, now: float) -> None:
        """One state's ``values`` (its mode's code ``mode``) as the newest of the module at
        rig place ``i``."""
        self.t[i] = now
        self.seq[i] = values[AT_SEQ]
        self.modes[i] = mode
        self.readings[i] = readings_of(values)
        self.values[i] = values
        self._objects[i] = None
        self.faults[i] = values[AT_FAULTS]

    def put_state(self, i: int, state: ModuleState, now: float) -> None:
        """One module's state (rig place ``i``) as its newest."""
        self.put(np.array([i]), StateRows.of([state]), now)

    def state(self, i: int) -> ModuleState | None:
        """Module ``i``'s newest state as its message (None: none yet)."""
        made = self._objects[i]
        if made is None:
            values = self.values[i]
            if values is None:
                return None
            made = self._objects[i] = ModuleState(*values)
        return made

    def has(self, i: int) -> bool:
        """Whether module ``i`` has a state."""
        return self.values[i] is not None
