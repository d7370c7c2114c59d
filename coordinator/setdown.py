"""The controlled set-down (issue 34), pure: where the payload goes when the members left cannot
carry it where it is.

Locking every drum there (SAFE) leaves the payload hanging on cables of fixed length that
cannot hold it: it swings, and a cable can be pulled past its bound (the cable-break campaign,
``co3mandr experiment breaks``: 29-38 cm and 121-132 % of ``t_max`` on the spatial box). The
coordinator instead keeps solving the tension QP, whose best effort keeps every tension inside
its bounds, and moves the reference slowly (:data:`SPEED`) to the nearest pose the members can
hold with :data:`MARGIN` of each cable's range to spare, tried every :data:`STEP` along four
ways: down to the ground (the payload's rest height, ``payload.home_position``), back to the
hold pose, and toward beneath the members' exit points, level and down. Where none holds,
every cable locks as before: members that cannot hold the payload near where it is cannot
steer it either, and driven toward a goal they could not hold (the paper rig's left pair
alone) it swung on for seconds, where locked it came to rest on the ground.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from coordinator.sources import Goto
from coordinator.workspace import Reach
from schemas.rig import Rig

SPEED = 0.05  # m/s: the set-down's speed
STEP = 0.05  # m between two poses tried along a way
MARGIN = 0.1  # of each cable's tension range spare at a pose it is set down to
LANDED = 0.02  # m above its rest height: the payload is on the ground


class SetDownMove(Goto):
    """The set-down's straight move (a goto by its own name, for the status)."""

    name = "set-down"


@dataclass(frozen=True, slots=True)
class SetDown:
    """Where the payload is set down: ``goal`` (its COM, world frame) at ``rotation``;
    ``held``: ``members`` can hold it there (else: nowhere near, or it landed, and the cables
    stay locked while the members are these); ``why``: for the operator."""

    goal: np.ndarray
    rotation: np.ndarray
    held: bool
    why: str
    members: tuple[str, ...]

    def landed(self) -> SetDown:
        """The same, on the ground."""
        return dataclasses.replace(self, held=False, why=f"{self.why}; landed")


def _with_margin(rig: Rig, margin: float) -> Rig:
    """``rig`` with each module's tension bounds drawn in by ``margin`` of its range."""
    modules = tuple(dataclasses.replace(m, t_min=m.t_min + margin * (m.t_max - m.t_min),
                                        t_max=m.t_max - margin * (m.t_max - m.t_min))
                    for m in rig.modules)
    return dataclasses.replace(rig, modules=modules)


class SetDownPlanner:
    """The set-down of one rig: :meth:`plan` picks where (a QP solve per pose tried, nearest
    first, when the coordinator enters SET_DOWN or plans anew)."""

    def __init__(self, rig: Rig, anchors: np.ndarray | None = None) -> None:
        self.rig = rig
        self.anchors = rig.anchors() if anchors is None else anchors
        self.reach = Reach(_with_margin(rig, MARGIN), anchors=self.anchors)
        self.ground = float(rig.payload.home_position[2])
        self.hold = np.asarray(rig.control.hold_position, dtype=float)

    @staticmethod
    def keeps_locked(plan: SetDown | None, members: Sequence[str]) -> bool:
        """Whether SAFE stays for ``plan`` (the last set-down): it landed, or the members could
        hold the payload nowhere near, and the members are still those (a member back, and
        the rig may lift it again once they can carry it)."""
        return plan is not None and not plan.held and plan.members == tuple(members)

    def under(self, members: Sequence[str], height: float) -> np.ndarray:
        """The point at ``height`` beneath the members' exit points' centroid: where cables
        that cannot hold the payload elsewhere let it hang."""
        idx = [self.rig.module_ids.index(m) for m in members]
        x, y = np.mean(self.anchors[idx, :2], axis=0)
        return np.array([x, y, height])

    def ways(self, position: np.ndarray, members: Sequence[str]) -> list[np.ndarray]:
        """The poses tried from ``position``, nearest first: every :data:`STEP` down to the
        ground, back to the hold pose, and toward beneath the members (level and down)."""
        out: list[tuple[float, np.ndarray]] = []
        for end in (np.array([position[0], position[1], self.ground]), self.hold,
                    self.under(members, position[2]), self.under(members, self.ground)):
            span = float(np.linalg.norm(end - position))
            for k in range(1, int(span / STEP) + 1):
                p = position + (end - position) * (k * STEP / span)
                out.append((k * STEP, p))
        out.sort(key=lambda item: item[0])
        return [p for _, p in out]

    def plan(self, position: Sequence[float] | np.ndarray, rotation: np.ndarray,
             members: Sequence[str]) -> SetDown:
        """Where ``members`` can hold the payload nearest ``position`` (its estimated COM)
        of :meth:`ways`; not ``held`` (and at ``position``) where they can at none."""
        here, ids = np.asarray(position, dtype=float), tuple(members)
        lost = [m for m in self.rig.module_ids if m not in ids]
        who = f"{', '.join(lost)} lost: the {len(ids)} left" if lost else f"the {len(ids)}"
        who += " members cannot hold the payload"
        for p in self.ways(here, ids):
            if self.reach.in_box(p) and self.reach.holds(p, rotation, ids):
                return SetDown(p, rotation.copy(), True,
                               f"{who} where it is: set down to ({p[0]:.2f}, {p[1]:.2f}, "
                               f"{p[2]:.2f}) m, where they can", ids)
        return SetDown(here.copy(), rotation.copy(), False,
                       f"{who} where it is nor near it: every cable locked", ids)
