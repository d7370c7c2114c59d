"""The plan of a carry beyond the modules' reach (issue 31), pure: the payload moves and
relocations that walk it to a goal its modules' present places cannot reach (made by
:mod:`coordinator.carry`).

The payload goes along the straight line from where it is to the goal, every tension a
``margin`` inside its bounds at every pose (:data:`PATH_STEP` apart). A plan alternates: move
the payload as far along the line as the modules' places hold it, or less; relocate one module
to the next of its sites either side, from a stop where the others carry the payload through
its drive (:class:`RelocationCheck`, at :data:`CHECK_STEP`; the coordinator checks again, finer,
when it makes the step). The planner searches these, best first (the furthest the payload can
then go, the fewest relocations), each placement of the modules once with the furthest stop it
was reached at, within :data:`MAX_EXPANDED` placements and ``budget`` s of CPU: a plan, or a
refusal naming the furthest the payload gets and the step that cannot be made there.
"""

from __future__ import annotations

import heapq
import itertools
import math
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from coordinator.estimator import estimated_dof
from coordinator.geometry import GeometryError, structure_matrix
from coordinator.moves import SETTLE_TIME
from coordinator.plan import MARGIN, Plan, Step
from coordinator.qp import TensionSolver
from coordinator.relocation import RelocationCheck
from coordinator.statics import rig_solver
from schemas.frames import base_rotation, exit_point
from schemas.profiles import trapezoid_time
from schemas.rig import Rig

PATH_STEP = 0.25  # m between two checked poses of the payload's way
STOP_STEP = 0.5  # m between two stops tried for a relocation
CHECK_STEP = 0.25  # m between two checked points of a relocating base's way, planning
MAX_EXPANDED = 2000  # placements of the modules the search looks from, at most
PITCH_MOST = math.radians(45.0)  # the most a plank is thought to pitch as it hangs
PLAN_BUDGET = 10.0  # s of CPU a plan may take (issue 31: at most 10 s on one core)
GLIDE_HEADROOM = 2.0  # of the margin: the headroom below the ceilings a glide is begun with
# where it can be (its payload accelerates with its bases; at the margin a cable went 29 N over
# its ceiling); else the most it can (the last glide onto the far bank: 44 N at its end)
GLIDE_WITH = (1.0, 0.5, 0.0)  # of its bases' way toward the goal: how far a glide's payload
# is tried going with them (less where the full way is short of headroom: near the goal)

Edge = tuple[float, float, dict[str, tuple[np.ndarray, float]], "Step"]
"""A step the search may take from a stop: (the stop the payload moves to first, where it is
after the step along the line, the modules' bases after it, the step)."""


class CarryPlanner:
    """The planner of one rig's carries (its own warm solver), each tension at least
    ``margin`` (N) inside its bounds at every step; ``glide``: its modules walk the payload
    by glides (:meth:`_glides`: a stack of modules drives to its next sites while it
    carries, the payload going with it), not by relocations."""

    def __init__(self, rig: Rig, margin: float = MARGIN,
                 solver: TensionSolver | None = None, glide: bool = False) -> None:
        self.rig = rig
        self.margin = margin
        self.glide = glide  # walk by glides (modules that drive while they carry), not relocations
        self.solver = solver or rig_solver(rig)
        self.coarse = RelocationCheck(rig, self.solver, CHECK_STEP)
        self._rows = list(rig.dof)
        self._gravity = rig.payload.gravity_wrench()[self._rows]
        self._attachments = rig.attachments_from_com()
        self._lo = np.array([m.t_min for m in rig.modules]) + margin
        self._hi = np.array([m.t_max for m in rig.modules]) - margin
        self._mobile = [m.id for m in rig.modules if m.mobility is not None]
        self.free_pitch = 4 not in rig.dof and 4 in estimated_dof(rig.dof)

    def plan(self, position: Sequence[float], goal: Sequence[float],
             bases: Mapping[str, tuple[Sequence[float], float]] | None = None,
             rotation: np.ndarray | None = None, budget: float = PLAN_BUDGET) -> Plan:
        """The plan from the payload at ``position`` (its COM, world m; its orientation
        ``rotation``, default level) to ``goal``, with the modules' bases where ``bases``
        says (module: (base, heading); default the rig file's), each mobile one standing at
        one of its sites; ``budget``: the CPU seconds it may take."""
        rig = self.rig
        start = np.asarray(position, dtype=float)
        end = np.asarray(goal, dtype=float)
        R = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)
        length = float(np.linalg.norm(end - start))
        direction = (end - start) / length if length > 0 else np.zeros(3)

        def point(at: float) -> np.ndarray:
            return start + direction * min(at, length)

        where = self._where(bases)
        if self._headroom(self._anchors(where), start, R) is None:
            return Plan((), False, f"the modules cannot hold the payload where it is, "
                                   f"({_xyz(start)}) m, {self.margin:g} N inside their bounds",
                        self.margin)
        began = time.process_time()
        counter = itertools.count()
        reach, headroom = self._reach(self._anchors(where), point, 0.0, length, R)
        Node = tuple[float, int, int, float, dict[str, tuple[np.ndarray, float]],
                     tuple[Step, ...]]
        frontier: list[Node] = [(-reach, 0, next(counter), 0.0, where, ())]
        seen: dict[tuple[tuple[float, ...], ...], float] = {}
        best: tuple[float, tuple[Step, ...]] = (reach, ())
        for _ in range(MAX_EXPANDED):
            if not frontier or time.process_time() - began > budget:
                break
            neg_reach, relocations, _, s, where, steps = heapq.heappop(frontier)
            reach = -neg_reach
            anchors = self._anchors(where)
            if reach >= length - 1e-9:
                _, headroom = self._reach(anchors, point, s, length, R)
                last = (self._move(point(s), end, headroom),) if length - s > 1e-9 else ()
                return Plan(steps + last, True, margin=self.margin)
            if reach > best[0]:
                best = (reach, steps)
            edges = self._glides(where, point, s, reach, length, R) if self.glide else \
                self._relocations(where, anchors, point, s, reach, R)
            for stop, after, moved, step in edges:
                key = tuple(tuple(np.round(moved[m][0], 3)) for m in rig.module_ids)
                if seen.get(key, -math.inf) >= after:
                    continue
                seen[key] = after
                further, _ = self._reach(self._anchors(moved), point, after, length, R)
                move: tuple[Step, ...] = ()
                if stop - s > 1e-9:
                    move = (self._move(point(s), point(stop),
                                       self._reach(anchors, point, s, stop, R)[1]),)
                heapq.heappush(frontier, (-further, relocations + 1, next(counter), after,
                                          moved, steps + move + (step,)))
        far, steps = best
        walk = "glide of a stack of modules" if self.glide else "relocation of one module"
        why = "its search ran out of its time or its placements" if frontier else \
            f"no {walk} to its next site takes it further with {self.margin:g} N of margin"
        return Plan(steps, False, f"the payload gets no further than ({_xyz(point(far))}) m: "
                                  + why, self.margin)

    def reach(self, position: Sequence[float], goal: Sequence[float],
              bases: Mapping[str, tuple[Sequence[float], float]] | None = None) -> float:
        """How far (m) along the line from ``position`` toward ``goal`` the modules, where
        ``bases`` says, hold the payload as it hangs with the planner's margin (the reach of a
        placement)."""
        start, end = np.asarray(position, dtype=float), np.asarray(goal, dtype=float)
        length = float(np.linalg.norm(end - start))
        return self._reach(self._anchors(self._where(bases)), lambda at: start + (end - start) * (
            min(at, length) / length if length else 0.0), 0.0, length, np.eye(3))[0]

    # ------------------------------------------------------------------ its parts

    def _where(self, bases: Mapping[str, tuple[Sequence[float], float]] | None
               ) -> dict[str, tuple[np.ndarray, float]]:
        """Each module's base and heading: ``bases``' where it gives them, else the rig
        file's."""
        out = {}
        for m in self.rig.modules:
            base, heading = bases[m.id] if bases and m.id in bases else \
                (m.base_position, m.heading)
            out[m.id] = (np.asarray(base, dtype=float), float(heading))
        return out

    def _anchors(self, where: Mapping[str, tuple[np.ndarray, float]]) -> np.ndarray:
        return np.array([exit_point(where[m.id][0], base_rotation(where[m.id][1], m.tilt),
                                    m.exit) for m in self.rig.modules])

    def _solve(self, anchors: np.ndarray, p: np.ndarray, R: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray] | None:
        """The tensions holding the payload at ``p``, ``R`` with every one ``margin`` inside
        its bounds, and the full structure matrix (None: they cannot)."""
        try:
            J = structure_matrix(anchors, self._attachments, p, R)
        except GeometryError:
            return None
        result = self.solver.solve(J[self._rows], self._gravity, self._lo, self._hi,
                                   members=self.rig.module_ids)
        return (result.tensions, J) if result.feasible else None

    def hanging(self, anchors: np.ndarray, p: np.ndarray, R: np.ndarray) -> np.ndarray:
        """The orientation the payload hangs at, at ``p``: ``R`` on a rig that controls its
        rotations; on a planar x-z rig, whose pitch is free, the pitch (from ``R``'s, within
        :data:`PITCH_MOST`) at which the cables' tensions put no moment about its COM, by the
        secant method (a plank held nearer one stack pitches by tens of degrees)."""
        if self.free_pitch is False:
            return R

        def moment(theta: float) -> float | None:
            found = self._solve(anchors, p, _pitch(theta))
            return None if found is None else float(found[1][4] @ found[0])

        a = math.atan2(R[0, 2], R[0, 0])
        ma = moment(a)
        if ma is None:
            return R
        b = a + 0.05
        for _ in range(8):
            mb = moment(b)
            if mb is None or abs(mb - ma) < 1e-9:
                break
            a, ma, b = b, mb, min(max(b - mb * (b - a) / (mb - ma), -PITCH_MOST), PITCH_MOST)
            if abs(b - a) < 1e-4:
                break
        return _pitch(b)

    def _headroom(self, anchors: np.ndarray, p: np.ndarray, R: np.ndarray) -> float | None:
        """The least any tension keeps below its ceiling holding the payload at ``p`` (as it
        hangs there, :meth:`hanging`) with every tension ``margin`` inside its bounds (None:
        they cannot)."""
        found = self._solve(anchors, p, self.hanging(anchors, p, R))
        if found is None:
            return None
        return float(np.min(self._hi - found[0])) + self.margin

    def _reach(self, anchors: np.ndarray, point: Any, s: float, limit: float,
               R: np.ndarray) -> tuple[float, float]:
        """How far along the way from ``s`` (at most ``limit``) the payload is held, every
        :data:`PATH_STEP`, and the least headroom on the way there."""
        least = math.inf
        at = s
        while at < limit - 1e-9:
            nxt = min(at + PATH_STEP, limit)
            h = self._headroom(anchors, point(nxt), R)
            if h is None:
                return at, least
            least, at = min(least, h), nxt
        return at, least

    def _neighbours(self, module: str, base: np.ndarray) -> list[tuple[float, float, float]]:
        """The sites next to where ``module`` stands, one either side along its sites."""
        mobility = self.rig.module(module).mobility
        assert mobility is not None
        others = [s for s in mobility.sites if math.dist(s, base) > 1e-3]
        out = []
        for side in (1.0, -1.0):
            ahead = [s for s in others if side * (s[0] - base[0]) + 1e-9 * (s[1] - base[1]) > 0]
            if ahead:
                out.append(min(ahead, key=lambda s: math.dist(s, base)))
        return out

    def _relocations(self, where: dict[str, tuple[np.ndarray, float]], anchors: np.ndarray,
                     point: Any, s: float, reach: float, R: np.ndarray) -> list[Edge]:
        """Each relocation of one mobile module to a next site of its, from the furthest stop
        (every :data:`STOP_STEP` back from ``reach``, not behind ``s``) where its new places
        hold the payload and the others carry it through its drive."""
        stops = [reach - k * STOP_STEP for k in range(int((reach - s) / STOP_STEP) + 1)]
        out: list[Edge] = []
        for module in self._mobile:
            base, heading = where[module]
            for site in self._neighbours(module, base):
                new = self._anchors({**where, module: (np.asarray(site, dtype=float), heading)})
                path = [base.tolist(), list(site)]
                for stop in stops:
                    if self._headroom(new, point(stop), R) is None:
                        continue
                    at = point(stop)
                    found = self.coarse.check(module, anchors, at,
                                              self.hanging(anchors, at, R), path, heading,
                                              heading, self.margin,
                                              members=self.rig.module_ids)
                    if found.ok:
                        out.append((stop, stop,
                                    {**where, module: (np.asarray(site, dtype=float), heading)},
                                    self._relocate(module, base, site, heading,
                                                   found.headroom)))
                        break
        return out

    def _glides(self, where: dict[str, tuple[np.ndarray, float]], point: Any, s: float,
                reach: float, length: float, R: np.ndarray) -> list[Edge]:
        """Each glide of a stack (the mobile modules standing together) to its next sites on
        one side, all its bases the same way, from the furthest stop back from ``reach``
        (every :data:`STOP_STEP`, not behind ``s``) from which the payload, going with them
        along the line by as far as they go toward the goal, or half that, or not at all (not
        back, not past the goal), is held all along by every module with
        :data:`GLIDE_HEADROOM` times the planner's margin below the ceilings, or where no stop
        gives that, the one with the most headroom (:data:`CHECK_STEP` apart)."""
        stacks: dict[tuple[float, ...], list[str]] = {}
        for module in self._mobile:
            stacks.setdefault(tuple(np.round(where[module][0], 3)), []).append(module)
        stops = [reach - k * STOP_STEP for k in range(int((reach - s) / STOP_STEP) + 1)]
        out: list[Edge] = []
        ahead = point(length) - point(0.0)
        ahead = ahead / max(float(np.linalg.norm(ahead)), 1e-12)
        for stack in stacks.values():
            base = where[stack[0]][0]
            for site in self._neighbours(stack[0], base):
                way = np.asarray(site, dtype=float) - base
                sites = [tuple(where[m][0] + way) for m in stack]
                if any(not any(math.dist(t, q) <= 1e-3 for q in
                               self.rig.module(m).mobility.sites)  # type: ignore[union-attr]
                       for m, t in zip(stack, sites, strict=True)):
                    continue  # not every base of the stack has that site
                tries = [(stop, after, h) for stop in stops for after in (
                    min(stop + f * max(float(way @ ahead), 0.0), length) for f in GLIDE_WITH)
                    if (h := self.glided(where, stack, way, point, stop, after, R)) is not None]
                found = next((t for t in tries if t[2] >= GLIDE_HEADROOM * self.margin),
                             max(tries, key=lambda t: t[2], default=None))
                if found is not None:
                    stop, after, headroom = found
                    moved = {**where, **{m: (where[m][0] + way, where[m][1]) for m in stack}}
                    out.append((stop, after, moved, self._glide(stack, sites, point(after),
                                                                float(np.linalg.norm(way)),
                                                                headroom)))
        return out

    def glided(self, where: Mapping[str, tuple[np.ndarray, float]], stack: Sequence[str],
               way: np.ndarray, point: Any, stop: float, after: float, R: np.ndarray
               ) -> float | None:
        """The least headroom through a glide of ``stack`` by ``way`` (m) with the payload
        from ``point(stop)`` to ``point(after)``, every :data:`CHECK_STEP` of the way, the
        payload as it hangs (None: the modules cannot hold it somewhere on the way)."""
        n = max(1, math.ceil(float(np.linalg.norm(way)) / CHECK_STEP))
        least = math.inf
        for k in range(1, n + 1):
            f = k / n
            anchors = self._anchors({**where, **{m: (where[m][0] + f * way, where[m][1])
                                                 for m in stack}})
            h = self._headroom(anchors, point(stop + f * (after - stop)), R)
            if h is None:
                return None
            least = min(least, h)
        return least

    def _move(self, a: np.ndarray, b: np.ndarray, headroom: float) -> Step:
        c = self.rig.control
        return Step("move", _tuple(b), headroom,
                    trapezoid_time(float(np.linalg.norm(b - a)), c.max_speed,
                                   c.max_acceleration))

    def _glide(self, stack: Sequence[str], sites: Sequence[tuple[float, ...]], to: np.ndarray,
               distance: float, headroom: float) -> Step:
        drive = max(trapezoid_time(distance, m.speed, m.acceleration)
                    for m in (self.rig.module(s).mobility for s in stack) if m is not None)
        return Step("glide", _tuple(to), headroom, drive + SETTLE_TIME,
                    modules=tuple(stack), sites=tuple(_tuple(np.asarray(s)) for s in sites))

    def _relocate(self, module: str, base: np.ndarray, site: Sequence[float], heading: float,
                  headroom: float) -> Step:
        m = self.rig.module(module).mobility
        assert m is not None
        drive = trapezoid_time(math.dist(base, site), m.speed, m.acceleration)
        return Step("relocate", _tuple(np.asarray(site, dtype=float)), headroom,
                    drive + 2 * self.rig.safety.ramp_in + SETTLE_TIME, module, heading)


def _pitch(theta: float) -> np.ndarray:
    """The rotation by ``theta`` (rad) about y."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _tuple(p: np.ndarray) -> tuple[float, float, float]:
    return (float(p[0]), float(p[1]), float(p[2]))


def _xyz(p: np.ndarray) -> str:
    return ", ".join(f"{v:.2f}" for v in p)
