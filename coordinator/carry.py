"""A carry made (issue 31), pure: a plan's steps (:mod:`coordinator.planner`) given to the
coordinator one by one as the operator's commands would be, each checked anew as it begins."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol

from coordinator.director import MotionDirector
from coordinator.glide import Glide
from coordinator.plan import MARGIN, Step
from coordinator.relocation import Relocation
from schemas.messages import CoordinatorMode, OperatorReply

SETTLED = 0.003  # m: how near its goal a moved payload is before a relocation begins
SETTLE_WAIT = 5.0  # s after its arrival that a relocation waits at most for that
RUN_MARGIN = 0.5  # of the plan's margin: what a relocation's check asks when it is made (the
# payload then stands where the cables hold it, a few mm and a little pitch off the plan's pose)


class Coordinated(Protocol):
    """What a carry reads of the coordinator (its core)."""

    mode: CoordinatorMode
    director: MotionDirector
    relocation: Relocation | None
    relocations: int
    glide: Glide | None
    glides: int

    def arrived(self, now: float) -> bool:
        """The motion is over and the payload at its goal."""


Execute = Callable[[str, dict[str, Any], float], OperatorReply]
"""Carry out an operator command (name, args, now) on the coordinator and answer it."""


class Carry:
    """A plan under way, pure (issue 31): each step given to the coordinator in turn as the
    operator's command would be (``execute``: ``goto`` for a move, ``relocate`` for a
    relocation, ``glide`` for a glide, each checked anew as it begins, a relocation and a
    glide with :data:`RUN_MARGIN` of the plan's ``margin``), the next once it is over (the
    payload arrived, and before a relocation settled within :data:`SETTLED` of its goal or
    :data:`SETTLE_WAIT` after it arrived, so that the relocation holds it where it stands;
    the module placed anew and ramped in; the glided bases placed anew). The rig stopping
    (SAFE) holds it; a move the stop cut short is given again from where the payload is once
    the rig resumes. It ends ``done``, or ``failed`` with the reason: a step refused, a
    relocation or glide stuck, or a motion that another command replaced."""

    def __init__(self, steps: Sequence[Step], execute: Execute,
                 margin: float = MARGIN) -> None:
        self.steps = tuple(steps)
        self.margin = margin
        self.execute = execute
        self.index = -1  # the step under way (-1: none yet)
        self.done = False
        self.failed = ""
        self._motion = -1  # the motion number of the move under way
        self._relocation = -1  # the relocation number of the relocation under way
        self._glide = -1  # the glide number of the glide under way
        self._stopped = False
        self._arrived: float | None = None  # when the move under way arrived

    @property
    def over(self) -> bool:
        """Done or failed."""
        return self.done or bool(self.failed)

    def words(self) -> str:
        """Where it stands, for the status."""
        if self.failed:
            return f"failed at step {self.index + 1}: {self.failed}"
        if self.done:
            return f"done: {len(self.steps)} steps"
        if self.index < 0:
            return "begins"
        return f"step {self.index + 1} of {len(self.steps)}: {self.steps[self.index].words()}"

    def step(self, core: Coordinated, now: float) -> None:
        """One coordinator cycle of the carry (after the core's)."""
        if self.over:
            return
        if core.mode is not CoordinatorMode.ACTIVE:
            self._stopped = True
            return
        if self.index < 0:
            self._begin(core, 0, now)
            return
        step = self.steps[self.index]
        if step.kind == "move":
            if self._stopped:  # the rig's resumption lifted from where the payload is
                self._begin(core, self.index, now)
            elif core.director.motion != self._motion:
                self.failed = f"motion {self._motion} was replaced by motion " \
                              f"{core.director.motion}"
            elif core.arrived(now) and self._settled(core, now):
                self._next(core, now)
            return
        if step.kind == "glide":
            g = core.glide
            if core.glides != self._glide:
                self.failed = "another glide began"
            elif g is None:
                self._next(core, now)
            elif g.over:
                self.failed = f"the glide of {', '.join(g.modules)} is stuck ({g.why()}): " \
                              "the payload held"
            return
        r = core.relocation
        if core.relocations != self._relocation:
            self.failed = "another relocation began"
        elif r is None:
            self._next(core, now)
        elif r.over:
            self.failed = f"{r.module_id} is stuck ({r.why()}): it stays at its floor, " \
                          "the payload held"

    def _settled(self, core: Coordinated, now: float) -> bool:
        """Whether the arrived payload may be left to a relocation (a last move needs not)."""
        following = self.steps[self.index + 1] if self.index + 1 < len(self.steps) else None
        if following is None or following.kind != "relocate":
            return True
        if self._arrived is None:
            self._arrived = now
        return core.director.errors()[0] <= SETTLED or now - self._arrived >= SETTLE_WAIT

    def _next(self, core: Coordinated, now: float) -> None:
        if self.index + 1 >= len(self.steps):
            self.done = True
        else:
            self._begin(core, self.index + 1, now)

    def _begin(self, core: Coordinated, index: int, now: float) -> None:
        self.index, self._stopped, self._arrived = index, False, None
        step = self.steps[index]
        if step.kind == "move":
            reply = self.execute("goto", {"position": list(step.to)}, now)
            self._motion = core.director.motion
        elif step.kind == "glide":
            reply = self.execute("glide", {"modules": list(step.modules),
                                           "sites": [list(s) for s in step.sites],
                                           "to": list(step.to),
                                           "margin": RUN_MARGIN * self.margin}, now)
            self._glide = core.glides
        else:
            reply = self.execute("relocate", {"module": step.module, "to": list(step.to),
                                              "heading": step.heading,
                                              "margin": RUN_MARGIN * self.margin}, now)
            self._relocation = core.relocations
        if not reply.ok:
            self.failed = reply.message
