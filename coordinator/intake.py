"""Taking the modules' states into the coordinator (issue 33): pure.

:class:`Intake` keeps each module's newest state (:class:`~coordinator.states.Newest`), judges
its cable with the coordinator's own broken-cable detectors
(:class:`~schemas.detectors.CableWatches`) and counts its tension loop's rate, a drain's
states at a time; :class:`~coordinator.membership.Membership` decides from what it finds.
"""

from __future__ import annotations

import math

import numpy as np

from coordinator.states import Newest
from schemas.detectors import CableWatches, cable_fall_rate
from schemas.messages import ModuleMode
from schemas.rig import Rig
from schemas.rows import (
    AT_CMD,
    AT_FAULTS,
    AT_LENGTH,
    AT_MODE,
    AT_SEQ,
    AT_SPEED,
    AT_STAMP,
    AT_TENSION,
    MODE_CODE,
    StateRows,
    Values,
)

ACTIVE, HOLD, FAULT = (MODE_CODE[m] for m in (ModuleMode.ACTIVE, ModuleMode.HOLD,
                                               ModuleMode.FAULT))
FEW = 24  # rows from which a pass of states goes over arrays (fewer: one by one, cheaper)


class Intake:
    """The states of one rig's modules, as they arrive (see the module's docstring)."""

    def __init__(self, rig: Rig) -> None:
        self.rig = rig
        n = len(rig.modules)
        self.index = {m: i for i, m in enumerate(rig.module_ids)}
        self.newest = Newest(n)
        self.watches = CableWatches(rig.safety.cable, [m.t_min for m in rig.modules])
        self._ea = np.array([m.cable_ea for m in rig.modules])  # what a fall is explained by
        self.loop_hz = np.zeros(n)  # each module's tension-loop rate, from its states' seq
        self._rate_seq = np.zeros(n, dtype=np.int64)  # where that rate is counted from
        self._rate_t = np.full(n, math.nan)  # (nan: not yet)
        self._clock_seq = np.zeros(n, dtype=np.int64)  # its last state judged for its cable
        self._clock_stamp = np.full(n, math.nan)  # (nan: none since it was cleared)

    def clear(self, i: int) -> str:
        """Forget the cable of the module at rig place ``i`` (a fault reset, a new process):
        judged anew once taut again. Returns the verdict it had ("" if none)."""
        watch = self.watches.watch(i)
        verdict = watch.verdict
        watch.clear()
        self._clock_stamp[i] = math.nan
        return verdict

    def passes(self, rows: StateRows) -> list[tuple[np.ndarray, StateRows]]:
        """``rows`` of this rig's modules (a state of another's is dropped) in passes of
        distinct modules, each with their rig places: one pass, unless a module has more
        than one state (its later ones in the passes after)."""
        index = self.index
        places = [index.get(module_id, -1) for module_id in rows.ids]
        if -1 in places:
            keep = [k for k, i in enumerate(places) if i >= 0]
            rows, places = rows.take(keep), [places[k] for k in keep]
        if len(set(places)) == len(places):
            return [(np.array(places, dtype=np.intp), rows)] if places else []
        seen: dict[int, int] = {}
        passes: list[list[int]] = []
        for k, i in enumerate(places):
            n = seen[i] = seen.get(i, -1) + 1
            if n == len(passes):
                passes.append([])
            passes[n].append(k)
        return [(np.array([places[k] for k in keep], dtype=np.intp), rows.take(keep))
                for keep in passes]

    def take(self, idx: np.ndarray, rows: StateRows, now: float
             ) -> tuple[list[tuple[int, str]], list[tuple[int, str]]]:
        """The states of ``rows`` of the modules at rig places ``idx`` (each once): over
        arrays from :data:`FEW` rows, else one by one in plain floats (numpy's calls would
        cost more), the same arithmetic either way. Returns the modules whose fault was
        reset (each with the verdict its cable's watch forgot), then the reasons found for
        modules to be out (a cable's verdict, a FAULT's first fault), by rig place, in
        order."""
        cleared: list[tuple[int, str]] = []
        reasons: list[tuple[int, str]] = []
        if len(idx) < FEW:
            for i, values in zip(idx.tolist(), rows.values, strict=True):
                self._take_one(i, values, now, cleared, reasons)
            return cleared, reasons
        newest = self.newest
        before = newest.modes[idx]
        newest.put(idx, rows, now)
        faulted = rows.modes == FAULT
        if faulted.any() or (before == FAULT).any():
            for k in np.flatnonzero((before == FAULT) & ~faulted).tolist():
                i = int(idx[k])
                cleared.append((i, self.clear(i)))  # the module's fault was reset
        reasons += [(int(idx[k]), verdict) for k, verdict in self._watch_cables(idx, rows)]
        if faulted.any():
            faults = rows.faults
            reasons += [(int(idx[k]), faults[k][0]) for k in np.flatnonzero(faulted).tolist()
                        if faults[k]]
        # seq counts loop steps: steps per second of the clock the coordinator follows (over
        # a second or more: arrival jitter averages out)
        seq, ref_seq, ref_t = rows.seq, self._rate_seq[idx], self._rate_t[idx]
        renew = ~(now - ref_t < 1.0) | (seq < ref_seq)  # nan: not yet
        if renew.any():
            rated = renew & ~np.isnan(ref_t) & (seq > ref_seq) & (now > ref_t)
            if rated.any():
                self.loop_hz[idx[rated]] = (seq[rated] - ref_seq[rated]) / (now - ref_t[rated])
            self._rate_seq[idx[renew]] = seq[renew]
            self._rate_t[idx[renew]] = now
        return cleared, reasons

    def _take_one(self, i: int, v: Values, now: float, cleared: list[tuple[int, str]],
                  reasons: list[tuple[int, str]]) -> None:
        """:meth:`take` of one state (its values ``v``) of the module at rig place ``i``."""
        newest, rate = self.newest, self.rig.rates.tension
        before, code = int(newest.modes[i]), MODE_CODE[v[AT_MODE]]
        newest.put_one(i, v, code, now)
        if before == FAULT and code != FAULT:
            cleared.append((i, self.clear(i)))
        seq, stamp, clock = v[AT_SEQ], v[AT_STAMP], float(self._clock_stamp[i])
        gap = None if math.isnan(clock) else max((seq - int(self._clock_seq[i])) / rate,
                                                 stamp - clock)
        self._clock_seq[i], self._clock_stamp[i] = seq, stamp
        verdict = self.watches.watch(i).update(
            seq / rate, v[AT_TENSION], v[AT_CMD] if code == ACTIVE else -math.inf,
            v[AT_SPEED] > 0.0, code in (ACTIVE, HOLD), gap,
            cable_fall_rate(float(self._ea[i]), v[AT_LENGTH], v[AT_SPEED],
                            self.rig.control.max_speed))
        if verdict:
            reasons.append((i, verdict))
        if code == FAULT and v[AT_FAULTS]:
            reasons.append((i, v[AT_FAULTS][0]))
        ref_seq, ref_t = int(self._rate_seq[i]), float(self._rate_t[i])
        if not now - ref_t < 1.0 or seq < ref_seq:  # nan: not yet
            if not math.isnan(ref_t) and seq > ref_seq and now > ref_t:
                self.loop_hz[i] = (seq - ref_seq) / (now - ref_t)
            self._rate_seq[i], self._rate_t[i] = seq, now

    def _watch_cables(self, idx: np.ndarray, rows: StateRows) -> list[tuple[int, str]]:
        """The coordinator's own check for a broken cable, whatever the agent says: the one
        detector of :mod:`schemas.detectors`, on the module's own time (its states' ``seq``
        counts its tension-loop steps; a fall between two states is a snap only if neither
        their steps nor their stamps put them further apart than ``snap_time``; never their
        arrival). Only the states of a driven cable (ACTIVE, HOLD) are judged: one cut while
        its module was SAFE is caught once it stays slack through ``cable_takeup_time``
        after the module resumes."""
        rate = self.rig.rates.tension
        t = rows.seq / rate  # the module's own time: its loop's steps
        # the gap since its last state: the longer of its steps and its stamps (a frozen
        # agent's steps stop while the world goes on); not the stamps for how long a cable
        # stays slack (a loaded machine stretches them)
        gap = np.maximum((rows.seq - self._clock_seq[idx]) / rate,
                         rows.stamp - self._clock_stamp[idx])
        self._clock_seq[idx], self._clock_stamp[idx] = rows.seq, rows.stamp
        active = rows.modes == ACTIVE
        tracked = np.where(active, rows.tension_cmd, -math.inf)
        driven = active | (rows.modes == HOLD)
        speed = rows.speed
        fall_rate = self._ea[idx] / np.maximum(rows.length, 0.05) * \
            (np.maximum(speed, 0.0) + self.rig.control.max_speed)  # as cable_fall_rate
        return self.watches.update(idx, t, rows.tension, tracked, speed > 0.0, driven,
                                   gap, fall_rate)  # gap nan: none since cleared
