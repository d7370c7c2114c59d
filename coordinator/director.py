"""The motion director, pure: which wrench source leads the payload, and where it is now.

It holds the active source (:mod:`coordinator.sources`) and the one it took over from,
blended out over :data:`HANDOVER` so that a new operator motion never steps the reference; the
goal the motion goes to; the lift from rest on the first cycle and the resumption after every
member was lost; and the reference each cycle asks of them. Operator commands
(:mod:`coordinator.commands`) start motions through :meth:`MotionDirector.switch` and
:meth:`MotionDirector.move_to`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from coordinator.estimator import PoseEstimator
from coordinator.motion import Limits, Reference, blend, smoothstep
from coordinator.setdown import SPEED, SetDown, SetDownMove
from coordinator.sources import Amplify, Box, Goto, Jog, Path, Source, Stop
from schemas.frames import matrix_to_rotation_vector, rpy_to_matrix
from schemas.rig import Rig

HANDOVER = 0.3  # s over which a new wrench source takes over from the last one


class MotionDirector:
    """The rig's wrench sources and reference (see the module's docstring); it reads the
    payload's pose from ``estimator``. ``now`` is the clock the coordinator follows."""

    def __init__(self, rig: Rig, estimator: PoseEstimator, box: Box) -> None:
        self.rig = rig
        self.estimator = estimator
        self.box = box
        c = rig.control
        self.limits = Limits(c.max_speed, c.max_acceleration, c.max_angular_speed,
                             c.max_angular_acceleration)
        self.rotation_axes = np.isin(np.arange(3, 6), rig.dof).astype(float)
        self.source: Source | None = None  # None: lift to ``goal`` on the first cycle
        self.motion = 0  # counts the accepted motion commands
        self.reference: Reference | None = None
        self.goal = np.asarray(c.hold_position, dtype=float)
        self.goal_rotation = rpy_to_matrix(c.hold_rpy)
        self.lost = False  # every member was lost while a source ran
        self._previous: Source | None = None
        self._switched_t = -math.inf
        self._stopped: Source | None = None  # the motion a suspect anchor stopped

    def switch(self, source: Source, now: float) -> Source:
        """Make ``source`` the wrench source from ``now``, a new operator motion; the last
        one is blended out over :data:`HANDOVER`."""
        self._previous, self._switched_t = self.source, now
        self.source = source
        self.motion += 1
        return source

    def current_reference(self) -> Reference:
        """Where the reference is now (a new source starts from it): the last one given, or
        the estimated pose at rest before the first cycle."""
        if self.reference is not None:
            return self.reference
        return self._at_rest()

    def _at_rest(self) -> Reference:
        return Reference.at_rest(self.estimator.position, self.estimator.rotation)

    def move_to(self, goal: Sequence[float], now: float, speed: float | None = None,
                rotation: np.ndarray | None = None, limits: Limits | None = None) -> Goto:
        """Move the payload in a straight line to ``goal`` (and ``rotation``; default: the
        orientation it is being held at) at ``speed`` (default: the rig's top speed), or
        within ``limits`` (a glide's, its bases' own). The caller checks the target
        (:mod:`coordinator.commands`)."""
        start = self.current_reference()
        self.goal = np.asarray(goal, dtype=float).copy()
        self.goal_rotation = start.rotation.copy() if rotation is None else rotation.copy()
        source = Goto(start, self.goal, self.goal_rotation,
                      limits or self.limits.with_speed(speed), now)
        self.switch(source, now)
        return source

    def set_down(self, plan: SetDown, now: float) -> None:
        """The controlled set-down (:mod:`coordinator.setdown`): a straight move at its slow
        :data:`~coordinator.setdown.SPEED` to its goal from where the payload is (not from the
        reference, which it could not follow), at once."""
        self.reference, self._previous = None, None
        self.goal, self.goal_rotation = plan.goal.copy(), plan.rotation.copy()
        self.source = SetDownMove(self._at_rest(), self.goal, self.goal_rotation,
                                  self.limits.with_speed(SPEED), now)
        self.motion += 1

    def lift(self, now: float) -> None:
        """A goto from the estimated pose (at rest) to ``goal`` at the lift speed."""
        self.reference = None
        self._previous = None
        self.source = Goto(self._at_rest(), self.goal, self.goal_rotation,
                           self.limits.with_speed(self.rig.control.lift_speed), now)

    def resume(self, now: float) -> None:
        """After every member was lost (a stalled network, a restarted rig): force
        amplification and a jog go on from the payload at rest (the operator's mode is kept);
        any other motion is given up for a lift to its goal from where the payload is."""
        self.lost = False
        start = self._at_rest()
        source = self.source
        self.reference, self._previous = None, None
        if isinstance(source, Amplify):
            self.source = Amplify(start, self.limits, self.box, source.admittance)
        elif isinstance(source, Jog):
            self.source = Jog(start, self.limits, self.box, self.rotation_axes)
        else:
            self.lift(now)

    def stop_for_loss(self, now: float) -> None:
        """A member was lost while a goto, a path or the lift ran (a broken cable, a fault, a
        stall, issue 34): the motion stops along its path at the acceleration limits and the
        payload holds there, on the cables left, until the operator moves it again. The
        operator's own motions (amplification, a jog) go on: the operator is at the
        payload."""
        if isinstance(self.source, Goto | Path) and \
                not isinstance(self.source, SetDownMove) and not self.source.done(now):
            self.switch(Stop(self.current_reference(), self.limits, now), now)

    def stop_for_watch(self, now: float) -> None:
        """A module's base moved: stop and hold; the motion stopped is remembered."""
        self._stopped = self.source
        self.switch(Stop(self.current_reference(), self.limits, now), now)

    def resume_after_watch(self, now: float) -> None:
        """The moved base is re-estimated: a goto the watch stopped goes on to its goal;
        anything else holds where it stopped."""
        stopped, self._stopped = self._stopped, None
        if isinstance(stopped, Goto):
            goal = stopped.profile.goal
            self.move_to((float(goal[0]), float(goal[1]), float(goal[2])), now,
                         rotation=stopped.profile.goal_rotation)

    def reference_now(self, now: float, dt: float, external: np.ndarray) -> Reference:
        """The source's reference, blended from the last source's during a hand-over (a
        source is needed: :meth:`lift` gives the first)."""
        assert self.source is not None
        ref = self.source.reference(now, dt, external)
        if self._previous is not None:
            w = smoothstep((now - self._switched_t) / HANDOVER)
            if w < 1.0:
                ref = blend(self._previous.reference(now, dt, external), ref, w)
            else:
                self._previous = None
        if not isinstance(self.source, Goto | Path):  # no goal of its own: it is where it is
            self.goal, self.goal_rotation = ref.position, ref.rotation
        self.reference = ref
        return ref

    def errors(self) -> tuple[float, float]:
        """Distance (m) and angle (rad) from the estimated pose to the goal, on the
        controlled rows."""
        e = self.estimator
        distance = float(np.linalg.norm((self.goal - e.position) * self.box.axes))
        turn = matrix_to_rotation_vector(self.goal_rotation @ e.rotation.T) * self.rotation_axes
        return distance, float(np.linalg.norm(turn))

    def arrived(self, now: float) -> bool:
        """The motion is over and the payload is at its goal within the tolerances (the
        caller says whether the coordinator leads the rig at all)."""
        if self.source is None or not self.source.done(now):
            return False
        distance, angle = self.errors()
        c = self.rig.control
        return distance <= c.position_tolerance and angle <= c.orientation_tolerance
