"""Whether a module may move its base while the others hold the payload (issue 31), pure.

Before anything moves, a relocation is checked along the whole of the moving base's path:
while it drives, the moving module keeps its cable taut at its floor (at most twice it), so
its pull stays a known part of the balance, and the others must carry the rest with every
tension inside its bounds by ``margin`` at every point of the path, for any pull of the moving
cable from its floor to twice it. The check names the first point where they cannot and the
cable that runs out of margin there, or the least margin over the way.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from coordinator.base_estimate import BaseEstimate, Pointing, estimate_base
from coordinator.estimator import PoseEstimator
from coordinator.geometry import GeometryError, cable_vectors, structure_matrix_from_units
from coordinator.membership import Membership
from coordinator.moves import (
    ARRIVAL_SLACK,
    BASE_BOUND,
    HEADING_BOUND,
    ODOMETRY_HEADING_PRIOR,
    ODOMETRY_PRIOR,
    SETTLE_LIMIT,
    Act,
    BaseMove,
    Count,
    Event,
    Order,
    Phase,
)
from coordinator.placement import Placement
from coordinator.qp import TensionSolver
from coordinator.statics import rig_solver
from schemas.frames import base_rotation, exit_point
from schemas.machine import Edge, Machine
from schemas.odometry import Odometry
from schemas.rig import Rig

PATH_STEP = 0.05  # m between two checked points of a moving base's path
MOVING_MOST = 2.0  # of its floor: the most a moving module's cable pulls


@dataclass(frozen=True, slots=True)
class MoveCheck:
    """A relocation's check: ``ok``, or where it fails (``where``: the moving base's
    position, m, world), the cable that runs out of margin there and why; ``headroom`` (N):
    the least any of the others kept below its ceiling over the way checked (at points
    :data:`PATH_STEP` apart)."""

    ok: bool
    headroom: float
    where: tuple[float, float, float] | None = None
    cable: str = ""
    reason: str = ""


class RelocationCheck:
    """The check of one rig's relocations (a warm solver of its own), at points ``step`` m
    apart along the moving base's path (a planner's coarser look: :mod:`coordinator.planner`)."""

    def __init__(self, rig: Rig, solver: TensionSolver | None = None,
                 step: float = PATH_STEP) -> None:
        self.rig = rig
        self.step = step
        self.solver = solver or rig_solver(rig)
        self._rows = list(rig.dof)
        self._gravity = rig.payload.gravity_wrench()

    def check(self, module_id: str, anchors: np.ndarray, position: Sequence[float] | np.ndarray,
              rotation: np.ndarray, path: Sequence[Sequence[float]], heading: float,
              goal_heading: float, margin: float,
              members: Sequence[str] | None = None) -> MoveCheck:
        """Whether ``module_id``'s base may drive along ``path`` (its base positions, world
        m, from where it stands, straight between them) turning from ``heading`` to
        ``goal_heading``, while the payload is held at ``position``, ``rotation`` by
        ``members`` (default: every other module of the rig) with their exit points
        ``anchors`` (n x 3, the rig's order), each tension at least ``margin`` (N) inside its
        bounds. KeyError for an unknown module."""
        rig = self.rig
        spec = rig.module(module_id)
        ids = [m for m in (members or rig.module_ids) if m != module_id]
        index = [rig.module_ids.index(m) for m in ids]
        attachments = rig.attachments_from_com()
        points = _points(path, self.step)
        if not ids:
            return MoveCheck(False, -math.inf, _xyz(points[0]), "",
                             "no other module holds the payload")
        lo = np.array([rig.module(m).t_min for m in ids]) + margin
        hi = np.array([rig.module(m).t_max for m in ids]) - margin
        if np.any(lo > hi):
            return MoveCheck(False, -math.inf, _xyz(points[0]), "",
                             f"a margin of {margin:g} N leaves no tension range")
        units, levers, _ = cable_vectors(anchors[index], attachments[index], position, rotation)
        J = structure_matrix_from_units(units, levers)[self._rows]
        headings = np.linspace(heading, heading + math.remainder(goal_heading - heading,
                                                                 math.tau), len(points))
        mine = rig.module_ids.index(module_id)
        worst = math.inf
        for point, turn in zip(points, headings, strict=True):
            anchor = exit_point(point, base_rotation(float(turn), spec.tilt), spec.exit)
            try:
                u, lever, _ = cable_vectors(anchor[None, :], attachments[[mine]], position,
                                            rotation)
            except GeometryError:
                return MoveCheck(False, -math.inf, _xyz(point), module_id,
                                 "its cable would meet the payload")
            column = structure_matrix_from_units(u, lever)[:, 0]
            for pull in (spec.t_min, MOVING_MOST * spec.t_min):
                need = (self._gravity - pull * column)[self._rows]
                result = self.solver.solve(J, need, lo, hi, members=tuple(ids))
                if not result.feasible:
                    cable = _short(ids, result.tensions, hi)
                    return MoveCheck(False, worst if math.isfinite(worst) else -math.inf,
                                     _xyz(point), cable,
                                     f"with {module_id} pulling {pull:.0f} N from "
                                     f"({', '.join(f'{v:.2f}' for v in point)}) m, "
                                     f"{cable or 'the others'} cannot hold the payload "
                                     f"{margin:g} N inside its bounds")
                worst = min(worst, float(np.min(hi - result.tensions)) + margin)
        return MoveCheck(True, worst)


def _points(path: Sequence[Sequence[float]], step: float) -> list[np.ndarray]:
    """The checked points of a path of straight legs, at most ``step`` apart."""
    corners = [np.asarray(p, dtype=float) for p in path]
    if not corners:
        raise ValueError("a path needs at least its start")
    out = [corners[0]]
    for a, b in itertools.pairwise(corners):
        n = max(1, math.ceil(float(np.linalg.norm(b - a)) / step))
        out += [a + (b - a) * k / n for k in range(1, n + 1)]
    return out


def _short(ids: Sequence[str], tensions: np.ndarray, hi: np.ndarray) -> str:
    """The cable that runs out: the one pulling nearest its ceiling."""
    k = int(np.argmin(hi - tensions))
    return ids[k]


def _xyz(p: np.ndarray) -> tuple[float, float, float]:
    return (float(p[0]), float(p[1]), float(p[2]))


RELOCATION = Machine("relocation", (
    Edge(Phase.RAMP_OUT, Event.FLOOR, Phase.DRIVE, Act.DRIVE),
    Edge(Phase.DRIVE, Event.STANDS, Phase.SETTLE),
    Edge(Phase.DRIVE, Event.LATE, Phase.STUCK, Act.STOP_BASE),
    Edge(Phase.DRIVE, Event.STOP, Phase.HELD, Act.STOP_BASE),
    Edge(Phase.HELD, Event.RELEASE, Phase.DRIVE, Act.DRIVE),
    Edge(Phase.SETTLE, Event.RELEASE, Phase.SETTLE, Act.FORGET),
    Edge(Phase.SETTLE, Event.READ, Phase.RAMP_IN, Act.PLACE),
    Edge(Phase.SETTLE, Event.LOOSE, Phase.STUCK),
    Edge(Phase.RAMP_IN, Event.RAMPED, Phase.DONE),
))
"""A relocation's phases (docs/design.md draws them from this table). While the rig is
stopped (the coordinator SAFE) a relocation takes no step but :attr:`Event.STOP` and
:attr:`Event.RELEASE`: a share ramping out or in goes on with the coordinator's own
resumption, a base driving stops where it is and drives on once released, readings taken
while stopped are taken anew, and the time a base is given to arrive does not run."""


class Relocation(BaseMove):
    """One module's relocation, pure (issue 31), by the table :data:`RELOCATION`: ramp its
    share out to its floor, order its base to ``site`` and ``heading`` (:attr:`order`, which
    the caller hands to the base's vehicle once, then clears), follow its odometry while it
    drives, read its cable against the payload's pose once it stands, estimate its new base
    (:func:`estimate_base`, the odometry the prior) and ramp it back in. ``membership``,
    ``placement`` and ``estimator`` are the coordinator's parts; ``drive_time`` the drive's
    planned time (s)."""

    machine = RELOCATION

    def __init__(self, rig: Rig, module_id: str, site: Sequence[float], heading: float,
                 drive_time: float, now: float, membership: Membership,
                 placement: Placement, estimator: PoseEstimator) -> None:
        self.rig, self.module_id = rig, module_id
        x, y, z = (float(v) for v in site)
        self.site = (x, y, z)
        self.heading = float(heading)
        self.drive_time = drive_time
        self.membership, self.placement, self.estimator = membership, placement, estimator
        self.phase = Phase.RAMP_OUT
        self.taken: list[Edge] = []  # the edges of :data:`RELOCATION` taken, in order
        self.order: Order | None = None
        self.found: BaseEstimate | None = None
        self._since = now
        self._driven_for = 0.0  # s its base drove before the last stop
        self._moving_seen = False
        i = placement.index[module_id]
        self._start = placement.bases[i].copy()
        self._count = Count(self._start, float(placement.headings[i]))
        self._readings: list[tuple[np.ndarray, float, np.ndarray]] = []
        self._estimates = 0  # made from the readings at the new site
        self._attachment = rig.attachments_from_com()[rig.module_ids.index(module_id)]
        membership.begin_move(module_id, now)

    def why(self) -> str:
        """Why it is stuck, in words ("" if it is not)."""
        if self.phase is not Phase.STUCK or not self.taken:
            return ""
        if self.taken[-1].event is Event.LATE:
            return "its base did not arrive in its time"
        found = self.found
        assert found is not None
        return f"its new base not found within {BASE_BOUND * 1e3:.0f} mm and " \
               f"{math.degrees(HEADING_BOUND):.1f} deg in {SETTLE_LIMIT:.0f} s (its bound " \
               f"{found.base_3sigma * 1e3:.0f} mm, {math.degrees(found.heading_3sigma):.1f} deg)"

    @property
    def modules(self) -> tuple[str, ...]:
        """The module whose base moves."""
        return (self.module_id,)

    def on_odometry(self, odometry: Odometry) -> None:
        """The base's newest odometry (the first, where it stood, is what it counts from)."""
        self._count.on_odometry(odometry)

    def take_orders(self) -> list[Order]:
        """Its orders to its base not yet handed on (each once)."""
        out, self.order = ([self.order] if self.order is not None else []), None
        return out

    def bounds(self) -> dict[str, float]:
        """Its new base's 3-sigma bound (m), by module, once found."""
        return {self.module_id: self.found.base_3sigma} if self.found is not None else {}

    def step(self, now: float) -> Phase:
        """One coordinator cycle of the relocation while the rig runs; its phase after it."""
        phase = self.phase
        if phase is Phase.RAMP_OUT and self.membership.moved(self.module_id, now):
            self._take(Event.FLOOR, now)
        elif phase is Phase.DRIVE:
            self._follow(now)
        elif phase is Phase.SETTLE:
            self._settle(now)
        elif phase is Phase.RAMP_IN and now - self._since >= self.rig.safety.ramp_in:
            self._take(Event.RAMPED, now)
        return self.phase

    def _act(self, edge: Edge, now: float) -> None:
        if edge.action is Act.DRIVE:
            self.order = Order(self.module_id, self.site, self.heading)
            self._moving_seen = False  # it stands once it has driven on this order
        elif edge.action is Act.STOP_BASE:
            o = self._count.newest
            self.order = Order(self.module_id, o.position if o is not None else self.site,
                               self.heading, go=False)  # a stop's place: the vehicle's count
        elif edge.action is Act.FORGET:
            self._readings.clear()
            self._estimates = 0
        elif edge.action is Act.PLACE:
            assert self.found is not None
            self.placement.set_base(self.module_id, np.asarray(self.found.base),
                                    self.found.heading)
            self.membership.end_move(self.module_id, now)

    def _follow(self, now: float) -> None:
        o = self._count.newest
        counted = self._count.counted(now)
        if counted is not None and o is not None and (o.moving or self._moving_seen):
            self.placement.set_base(self.module_id, counted[0], counted[1])
        if o is not None and o.moving:
            self._moving_seen = True
        elif counted is not None and self._moving_seen and \
                math.dist(counted[0], self.site) <= \
                3.0 * ODOMETRY_PRIOR * max(math.dist(self._start, self.site), 0.2):
            self._take(Event.STANDS, now)
            return
        if self._driven_for + now - self._since > self.drive_time + ARRIVAL_SLACK:
            self._take(Event.LATE, now)  # it stays at its floor: the others hold the payload

    def _settle(self, now: float) -> None:
        state = self.membership.members[self.module_id].state
        if state is None:
            return
        e = self.estimator
        self._readings.append((*self.placement.chord_of(state),
                               e.position + e.rotation @ self._attachment))
        if not self._estimate_due(now):
            return
        u = np.mean([r[0] for r in self._readings], axis=0)
        pointing = Pointing(_xyz(np.mean([r[2] for r in self._readings], axis=0)),
                            _xyz(u / np.linalg.norm(u)),
                            float(np.mean([r[1] for r in self._readings])))
        counted = self._count.counted()
        assert counted is not None
        driven = float(np.linalg.norm(np.subtract(self.site, self._start)))
        base, heading = counted
        self.found = estimate_base(self.rig, self.module_id, state.tilt, base.tolist(), heading,
                                   max(ODOMETRY_PRIOR * driven, 0.01),
                                   math.radians(ODOMETRY_HEADING_PRIOR), [pointing])
        self._judge(self.found.tight(BASE_BOUND, HEADING_BOUND), now)
