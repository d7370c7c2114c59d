"""Who carries the payload: the coordinator's membership, pure.

A module is a member while its liveliness token is alive, its info is known and valid, and
its newest state is younger than ``lost_after``; a FAULT module is not, nor one whose cable the
coordinator's own broken-cable detector judged broken (docs/design.md, "Membership"). A
joining module is ramped in over ``ramp_in``: its tension bounds start pinned at the tension it
holds when it joins and widen linearly to ``[Tmin, Tmax]``, so that neither a fresh module
(holding its pretension) nor a rig taken over from another coordinator (holding the payload)
sees a tension jump. A module that says it is leaving is ramped out over ``ramp_in``; one lost
while it carried keeps its braked cable's share in the balance (:class:`HeldShare`). A member
whose base moves (issue 31) stays one: its share is ramped out to its floor over ``ramp_in``
and pinned there while its base drives (its cable taut, its known pull in the balance by its
column of J), then ramped back in from its floor (:meth:`Membership.begin_move`,
:meth:`Membership.end_move`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from coordinator.intake import Intake
from coordinator.states import Newest
from schemas.detectors import CableWatch, CableWatches
from schemas.messages import LEAVING, ModuleInfo, ModuleMode, ModuleState
from schemas.rig import Rig
from schemas.rows import (
    MODE_CODE,
    NO_MODE,
    StateRows,
)

STANDBY, FAULT = MODE_CODE[ModuleMode.STANDBY], MODE_CODE[ModuleMode.FAULT]

JOIN_TAUT = 0.8  # of its floor: a joining module's cable carries this much once taken up


@dataclass(slots=True)
class Member:
    """What the coordinator knows of one module: its newest state is in ``newest`` at its
    rig place ``place``."""

    newest: Newest
    place: int
    watches: CableWatches  # the coordinator's own broken-cable detectors, its at ``place``
    alive: bool = False
    info: ModuleInfo | None = None
    joined_t: float | None = None  # when it last became a member
    join_tension: float = 0.0
    leaving_t: float | None = None  # when it said it is leaving (its state's faults)
    leave_tension: float = 0.0
    out_reason: str = ""  # why it is not a member (a fault, a broken cable), "" if it is
    moving_t: float | None = None  # when its base began to move (its share ramped out)
    move_tension: float = 0.0  # what it carried then

    @property
    def state(self) -> ModuleState | None:
        """Its newest state (None: none yet)."""
        return self.newest.state(self.place)

    @state.setter
    def state(self, state: ModuleState) -> None:
        self.newest.put_state(self.place, state, float(self.newest.t[self.place]))

    @property
    def cable(self) -> CableWatch:
        """Its broken-cable detector (with its floor), to read or change."""
        return self.watches.watch(self.place)

    @property
    def state_t(self) -> float:
        """When its newest state arrived (``-inf``: none, or its process went)."""
        return float(self.newest.t[self.place])

    @state_t.setter
    def state_t(self, t: float) -> None:
        self.newest.t[self.place] = t


@dataclass(slots=True)
class HeldShare:
    """A member lost while it carried (its process gone, its states stale, or in FAULT): its
    drive's watchdog brakes its drum, so its cable goes on carrying what it carried. The
    wrench it was putting on the payload when last seen (its column of J times its last
    tension) stays in the balance, ramped out over ``ramp_in``, so that the members take its
    share over as they would a leaving module's instead of at once (where a computer of eight
    of the 32-module bridge was lost, the payload lurched 42 mm)."""

    column: np.ndarray  # its column of the structure matrix at its last cycle
    tension: float  # N, its last state's
    since: float  # when it was lost


@dataclass(frozen=True, slots=True)
class Change:
    """What one cycle's membership changed: the members now (rig order), who joined, who
    left."""

    ids: tuple[str, ...]
    joined: tuple[str, ...] = ()
    left: tuple[str, ...] = ()


class Membership:
    """The members of one rig (see the module's docstring). ``now`` is the clock the
    coordinator follows, in seconds."""

    def __init__(self, rig: Rig) -> None:
        self.rig = rig
        self.intake = Intake(rig)
        self.newest, self.watches = self.intake.newest, self.intake.watches
        self.loop_hz = self.intake.loop_hz  # each module's tension-loop rate
        self.ids = rig.module_ids
        self.members: dict[str, Member] = {
            m.id: Member(self.newest, i, self.watches) for i, m in enumerate(rig.modules)}
        self._places: tuple[tuple[str, ...], np.ndarray] = ((), np.zeros(0, dtype=np.intp))
        self.active: tuple[str, ...] = ()
        self.held: dict[str, HeldShare] = {}  # lost members' cables, still carrying
        self.t_min = np.array([m.t_min for m in rig.modules])
        self.t_max = np.array([m.t_max for m in rig.modules])
        self.headroom = rig.safety.tension_headroom * (self.t_max - self.t_min)
        self.index = {m: i for i, m in enumerate(rig.module_ids)}
        self.floors: dict[str, float] = {}  # raised floors (N): a glided module's as it drives

    # ------------------------------------------------------------------ inputs

    def on_alive(self, module_id: str, alive: bool) -> None:
        """A module's liveliness token appeared (True) or went (False): a new process starts
        afresh (its cable judged anew)."""
        member = self.members.get(module_id)
        if member is not None:
            member.alive = alive
            if not alive:
                member.state_t = -math.inf
                self._clear_cable(module_id)

    def on_info(self, info: ModuleInfo) -> str:
        """A module's info; returns a problem ("" if it matches the rig file)."""
        member = self.members.get(info.id)
        if member is None:
            return f"module {info.id!r} is not in rig {self.rig.name}"
        spec = self.rig.module(info.id)
        problem = ""
        if np.linalg.norm(np.subtract(info.anchor, spec.anchor)) > 1e-6 or \
                np.linalg.norm(np.subtract(info.attachment, spec.attachment)) > 1e-6:
            problem = f"module {info.id}: its anchor or attachment differs from the rig file"
        member.info = None if problem else info
        return problem

    def on_state(self, state: ModuleState, now: float) -> None:
        """One module's state (:meth:`on_states`)."""
        self.on_states(StateRows.of([state]), now)

    def on_states(self, rows: StateRows, now: float) -> None:
        """States, oldest first: each module's newest kept, its cable judged, its fault
        noted, its loop rate estimated, one :meth:`take` for each of :meth:`passes`."""
        for idx, part in self.passes(rows):
            self.take(idx, part, now)

    def passes(self, rows: StateRows) -> list[tuple[np.ndarray, StateRows]]:
        """``rows`` in passes of distinct modules (:meth:`Intake.passes`)."""
        return self.intake.passes(rows)

    def take(self, idx: np.ndarray, rows: StateRows, now: float) -> None:
        """The states of ``rows`` of the modules at rig places ``idx`` (each once)
        (:meth:`Intake.take`): a module's fault reset clears the reason it was out for, a
        verdict or a fault gives it one."""
        cleared, reasons = self.intake.take(idx, rows, now)
        for i, verdict in cleared:
            member = self.members[self.ids[i]]
            if verdict and member.out_reason == verdict:
                member.out_reason = ""
        for i, reason in reasons:
            member = self.members[self.ids[i]]
            if not member.out_reason:
                member.out_reason = reason

    def reset(self, module_id: str) -> str:
        """The fault reset of one module, on the coordinator's side: its own broken-cable
        verdict is forgotten, unless the module's newest state still reads slack. Returns why
        it is refused ("" when done, or with nothing to reset); KeyError for an unknown id."""
        if module_id not in self.members:
            raise KeyError(f"module {module_id!r} is not in rig {self.rig.name}")
        member = self.members[module_id]
        slack = member.cable.still_slack(member.state.tension) if member.state else ""
        if slack:
            return slack
        self._clear_cable(module_id)
        return ""

    def _clear_cable(self, module_id: str) -> None:
        member = self.members[module_id]
        verdict = self.intake.clear(member.place)
        if verdict and member.out_reason == verdict:
            member.out_reason = ""

    # ------------------------------------------------------------------ the cycle's

    def current(self, now: float) -> tuple[str, ...]:
        """Members now, in rig order."""
        newest = self.newest
        fresh = ((now - newest.t <= self.rig.safety.lost_after) & (newest.modes != FAULT)
                 & (newest.modes != NO_MODE)).tolist()
        return tuple(
            module_id for (module_id, m), ok in zip(self.members.items(), fresh, strict=True)
            if ok and m.alive and m.info is not None and not self.watches.verdict(m.place)
            and (module_id in self.active or self.taut(m)))

    def taut(self, member: Member) -> bool:
        """Whether a module that would join has taken up its cable: a fresh one (STANDBY: it
        takes up its slack on its own, at its floor) once it carries :data:`JOIN_TAUT` of its
        floor. A slack cable joined at its floor would be counted on for a share it cannot
        carry until it is taken up: the others would let the payload down by the slack (0.45 m
        for a lower module of the paper rig joining at the hold). A module that held before
        (SAFE or HOLD after a stall, an e-stop) joins at once: it resumes on setpoints only."""
        i = member.place
        return int(self.newest.modes[i]) != STANDBY or \
            float(self.newest.tension[i]) >= JOIN_TAUT * self.t_min[i]

    def places(self, ids: tuple[str, ...]) -> np.ndarray:
        """The rig places of ``ids`` (made anew only when they change)."""
        if self._places[0] != ids:
            self._places = (ids, np.array([self.index[i] for i in ids], dtype=np.intp))
        return self._places[1]

    def update(self, now: float, last: tuple[tuple[str, ...], np.ndarray] | None) -> Change:
        """Who is in this cycle: a module that joins is pinned at the tension it holds (its
        ramp-in starts), one that left is out; ``last``, the last cycle's members and their
        structure matrix, gives a lost member's held share."""
        ids = self.current(now)
        previous = set(self.active)
        change = Change(ids, tuple(i for i in ids if i not in previous),
                        tuple(i for i in self.active if i not in ids))
        for module_id in change.joined:
            self.join(module_id, now)
        for module_id in change.left:
            self._hold_share(module_id, now, last)
        self.active = ids
        return change

    def lost(self, change: Change) -> tuple[str, ...]:
        """Those that left in ``change`` and had not said they would, nor were moved out for
        their base to drive: lost (a fault, a broken cable, a stall)."""
        return tuple(i for i in change.left if self.members[i].leaving_t is None and
                     self.members[i].moving_t is None)

    def join(self, module_id: str, now: float) -> None:
        """``module_id`` is a member from ``now``, ramped in from the tension it holds."""
        m = self.members[module_id]
        m.joined_t = now
        m.out_reason = ""
        m.cable.rearm()  # taken up anew: judged once taut again
        m.join_tension = m.state.tension if m.state is not None else 0.0
        m.leaving_t = None
        m.moving_t = None
        self.held.pop(module_id, None)  # back: it carries as a member again

    def begin_move(self, module_id: str, now: float) -> None:
        """``module_id``'s base is about to move: from ``now`` its share is ramped out to its
        floor over ``ramp_in``, then held there (:meth:`moved` says when it is). KeyError
        for a module of another rig; ValueError for one that is not a member."""
        m = self.members[module_id]
        if module_id not in self.active:
            raise ValueError(f"module {module_id} is not a member: nothing to move out")
        i = self.index[module_id]
        tension = m.state.tension if m.state is not None else self.t_min[i]
        m.moving_t = now
        m.move_tension = float(min(max(tension, self.t_min[i]), self.t_max[i]))

    def placed(self, ids: tuple[str, ...]) -> tuple[str, ...]:
        """Those of ``ids`` whose bases stand where the coordinator knows them (not moving)."""
        return tuple(i for i in ids if self.members[i].moving_t is None)

    def moved(self, module_id: str, now: float) -> bool:
        """Whether a moving member's share is down at its floor (its base may drive)."""
        m = self.members[module_id]
        return m.moving_t is not None and now - m.moving_t >= self.rig.safety.ramp_in

    def end_move(self, module_id: str, now: float) -> None:
        """``module_id``'s base stands again, re-estimated: its share is ramped back in from
        its floor over ``ramp_in``, from ``now``."""
        m = self.members[module_id]
        m.moving_t = None
        m.joined_t = now
        m.join_tension = float(self.t_min[self.index[module_id]])

    def _hold_share(self, module_id: str, now: float,
                    last: tuple[tuple[str, ...], np.ndarray] | None) -> None:
        """Keep the share of a member just lost while it carried (:class:`HeldShare`); not
        of one whose cable is judged broken or slack (it carries nothing), nor of one that
        left on its own (its share was ramped out before)."""
        m = self.members[module_id]
        if last is None or m.state is None or self.watches.verdict(m.place) or \
                m.leaving_t is not None:
            return
        ids, J = last
        if module_id in ids and m.state.tension > 0.0:
            self.held[module_id] = HeldShare(J[:, ids.index(module_id)].copy(),
                                             float(m.state.tension), now)

    def held_wrench(self, now: float) -> np.ndarray:
        """The wrench the lost members' braked cables still put on the payload now (each
        ramped out over ``ramp_in`` from when it was lost)."""
        total = np.zeros(6)
        ramp = self.rig.safety.ramp_in
        for module_id, held in list(self.held.items()):
            left = 1.0 - (now - held.since) / ramp
            if left <= 0.0:
                del self.held[module_id]
            else:
                total += held.column * (held.tension * left)
        return total

    def bounds(self, ids: Sequence[str], now: float) -> tuple[np.ndarray, np.ndarray]:
        """The members' tension bounds now: ``[Tmin, Tmax]`` (a raised floor of
        :attr:`floors` for ``Tmin``; ``Tmax`` less the rig's ``tension_headroom``), narrowed
        while one ramps in (from the tension it joined at) or out (down to ``Tmin``, once it
        says it leaves)."""
        idx = self.places(tuple(ids))
        lo, hi = self.t_min[idx], self.ceilings(ids)
        if self.floors:
            for k, module_id in enumerate(ids):
                lo[k] = min(max(lo[k], self.floors.get(module_id, lo[k])), hi[k])
        ramp = self.rig.safety.ramp_in
        members = [self.members[i] for i in ids]
        joined = np.array([m.joined_t for m in members], dtype=float)
        f = np.minimum(np.maximum((now - joined) / ramp, 0.0), 1.0)
        pinned = np.minimum(np.maximum([m.join_tension for m in members], lo), hi)
        lo = pinned + f * (lo - pinned)
        hi = pinned + f * (hi - pinned)
        newest, tensions = self.newest, self.newest.tension
        for k, m in enumerate(members):
            if m.leaving_t is None and LEAVING in newest.faults(m.place):
                m.leaving_t = now
                m.leave_tension = min(max(float(tensions[m.place]), lo[k]), hi[k])
            # ramp out: its share goes down to Tmin over ramp_in, from the tension it had,
            # leaving, or while its base moves (and held at its floor until it stands)
            for since, tension in ((m.leaving_t, m.leave_tension),
                                   (m.moving_t, m.move_tension)):
                if since is not None:
                    g = min(max((now - since) / ramp, 0.0), 1.0)
                    hi[k] = min(hi[k], tension + g * (lo[k] - tension))
        return lo, hi

    def ceilings(self, ids: Sequence[str]) -> np.ndarray:
        """The members' ceilings in the cycle: ``Tmax`` less the rig's ``tension_headroom``
        of their range."""
        idx = self.places(tuple(ids))
        return self.t_max[idx] - self.headroom[idx]

    def full_bounds(self, ids: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
        """The members' whole ``[Tmin, Tmax]``, no ramp."""
        idx = [self.index[i] for i in ids]
        return self.t_min[idx], self.t_max[idx]

    def states(self, ids: Sequence[str]) -> list[ModuleState]:
        """The members' newest states (each member has one)."""
        out = []
        for module_id in ids:
            state = self.members[module_id].state
            assert state is not None, module_id
            out.append(state)
        return out
