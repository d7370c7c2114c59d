"""The coordinator's cycle, pure: membership, pose estimate, wrench source, QP, setpoints.

The process (:mod:`coordinator.service`) feeds it what arrives over zenoh and publishes what
``cycle`` returns; everything here is plain data and arithmetic, tested directly.

Membership (docs/design.md): a module is a member while its liveliness token is alive, its info is
known and valid, and its newest state is younger than ``lost_after``; a FAULT module is not.
A joining module is ramped in over ``ramp_in``: its tension bounds start pinned at the tension it
holds when it joins and widen linearly to ``[Tmin, Tmax]``, so that neither a fresh module
(holding its pretension) nor a rig taken over from another coordinator (holding the payload)
sees a tension jump. When the members cannot carry the payload's weight even with their full
bounds, every member is commanded SAFE (lock the cable length).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from coordinator.anchorwatch import AnchorWatch
from coordinator.control import PosePID
from coordinator.estimator import PoseEstimator
from coordinator.geometry import structure_matrix_from_units
from coordinator.modes import COORDINATOR, Action, Event
from coordinator.motion import Limits, Reference, blend, smoothstep
from coordinator.qp import TensionResult
from coordinator.sources import Amplify, Goto, Jog, Path, Source, Stop
from coordinator.statics import rig_solver
from coordinator.workspace import Reach
from schemas.detectors import CableRules, CableWatch
from schemas.frames import (
    base_rotation,
    matrix_to_quat,
    matrix_to_rotation_vector,
    quat4,
    quat_to_matrix,
    rpy_to_matrix,
    vec3,
)
from schemas.messages import (
    LEAVING,
    CoordinatorMode,
    CoordinatorStatus,
    MocapPose,
    ModuleInfo,
    ModuleMode,
    ModuleState,
    PayloadState,
    PoseSource,
    SetpointMode,
    TensionSetpoint,
)
from schemas.rig import Rig


@dataclass(slots=True)
class Member:
    """What the coordinator knows of one module."""

    alive: bool = False
    info: ModuleInfo | None = None
    state: ModuleState | None = None
    state_t: float = -math.inf
    joined_t: float | None = None  # when it last became a member
    join_tension: float = 0.0
    loop_hz: float = 0.0  # its tension-loop rate, from its states' seq and stamps
    rate_ref: tuple[int, float] | None = None
    leaving_t: float | None = None  # when it said it is leaving (its state's faults)
    leave_tension: float = 0.0
    # the coordinator's own broken-cable detector (with the module's floor: CoordinatorCore)
    cable: CableWatch = field(default_factory=lambda: CableWatch(CableRules(), 0.0))
    cable_clock: tuple[int, float] | None = None  # (seq, stamp) of its last state judged
    out_reason: str = ""  # why it is not a member (a fault, a broken cable), "" if it is
    # its cable's direction in the world: its state's (in its base's frame) turned by its base
    # orientation, which its heading and its IMU's tilt give
    u: tuple[float, float, float] = (0.0, 0.0, 1.0)
    tilt: tuple[float, float] | None = None  # the tilt its base orientation was made for
    rotation: list[list[float]] = field(default_factory=lambda: [[1.0, 0.0, 0.0],
                                                                 [0.0, 1.0, 0.0],
                                                                 [0.0, 0.0, 1.0]])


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


@dataclass(slots=True)
class CycleOutput:
    """What one cycle publishes."""

    setpoints: list[TensionSetpoint] = field(default_factory=list)
    payload: PayloadState | None = None
    result: TensionResult | None = None
    joined: list[str] = field(default_factory=list)
    left: list[str] = field(default_factory=list)


def estimated_dof(dof: tuple[int, ...]) -> tuple[int, ...]:
    """The pose coordinates the estimator solves for: the controlled ones, plus the rotation
    in the plane of a planar x-z rig (uncontrolled, but the payload still turns in it)."""
    return tuple(sorted(set(dof) | {4})) if set(dof) == {0, 2} else dof


HANDOVER = 0.3  # s over which a new wrench source takes over from the last one
REST_TIME = 0.3  # s of readings at rest before the first lift (the calibration's rest pose)
ALIGN_LENGTH = 0.005  # m: a misfit at rest beyond the sensors' noise (the rest alignment)
ALIGN_DIRECTION = 0.005  # rad: likewise, of a cable's direction
TILT_STEP = 1e-4  # rad: a base orientation is made anew when its IMU's tilt changes this much
JOIN_TAUT = 0.8  # of its floor: a joining module's cable carries this much once taken up
PLACE_MOST = 0.5  # m: the most a `place` moves a base from its rig file's (a tape errs 0.2)


def _six(rows: tuple[int, ...], values: np.ndarray) -> tuple[float, ...]:
    out = np.zeros(6)
    out[list(rows)] = values
    return tuple(float(x) for x in out)


class CoordinatorCore:
    """One rig's coordinator logic. Call the ``on_*`` methods as messages arrive and
    ``cycle(now)`` at the QP rate; ``now`` is any monotonic clock in seconds.

    A cycle is a few named steps, each a method tested on its own: :meth:`update_members`
    (who is in), :meth:`estimate` (the payload's pose), :meth:`desired_wrench` (the
    structure matrix and ``Wdes`` from the pose PID on the target), :meth:`decide_mode`
    (e-stop, resuming from SAFE), :meth:`solve` (the tension QP, and SAFE when the members
    cannot carry the weight) and :meth:`setpoints` (one per member, stepped no more than
    ``setpoint_step_max``).
    """

    def __init__(self, rig: Rig, epoch: int, backend: str | None = None,
                 pose_source: str | None = None) -> None:
        self.rig = rig
        self.epoch = epoch
        self.solver = rig_solver(rig, backend)
        self.pid = PosePID(rig)
        self.members: dict[str, Member] = {
            m.id: Member(cable=CableWatch(rig.safety.cable, m.t_min))
            for m in rig.modules}
        self.active: tuple[str, ...] = ()
        self.mode = CoordinatorMode.IDLE
        self.pose_source = PoseSource(pose_source or rig.control.pose_source)
        self.estimator = PoseEstimator(estimated_dof(rig.dof), rig.payload.home_position,
                                       rpy_to_matrix(rig.payload.home_rpy))
        c = rig.control
        self.limits = Limits(c.max_speed, c.max_acceleration, c.max_angular_speed,
                             c.max_angular_acceleration)
        self.reach = Reach(rig)  # its own warm solver: checks do not disturb the cycle's
        self.box = self.reach.box
        self.rotation_axes = np.isin(np.arange(3, 6), rig.dof).astype(float)
        # the wrench source, and the one it took over from (blended out over HANDOVER)
        self.source: Source | None = None  # None: lift to ``goal`` on the first cycle
        self.motion = 0  # counts the accepted motion commands
        self.reference: Reference | None = None
        self._previous: Source | None = None
        self._switched_t = -math.inf
        self._lost = False  # every member was lost while a source ran
        self.goal = np.asarray(c.hold_position, dtype=float)
        self.goal_rotation = rpy_to_matrix(c.hold_rpy)
        self.external = np.zeros(6)  # estimated external wrench on the payload (filtered)
        self._velocity_before: np.ndarray | None = None
        self._acceleration = np.zeros(3)
        self.seq = 0
        self.last_result: TensionResult | None = None
        self.wrench_des = np.zeros(6)
        self.held: dict[str, HeldShare] = {}  # lost members' cables, still carrying
        self._held_wrench = np.zeros(6)  # what they carry this cycle
        self._J: tuple[tuple[str, ...], np.ndarray] | None = None  # the last cycle's members, J
        self.commanded: dict[str, float] = {}
        self.estopped = False
        self._last_cycle: float | None = None
        self._mocap_t = -math.inf
        self._index = {m: i for i, m in enumerate(rig.module_ids)}
        self._anchors = rig.anchors()
        self._bases = np.array([m.base_position for m in rig.modules], dtype=float)
        self._headings = np.array([m.heading for m in rig.modules], dtype=float)
        self._exits = np.array([m.exit for m in rig.modules], dtype=float)
        self._length_offsets = np.zeros(len(rig.modules))  # added to a module's length reading
        self.aligned: dict[str, float] = {}  # the rest alignment's move of each anchor (m)
        self._attachments = rig.attachments_from_com()
        self._t_min = np.array([m.t_min for m in rig.modules])
        self._t_max = np.array([m.t_max for m in rig.modules])
        self._rows = list(rig.dof)
        self._geometry_ids: tuple[str, ...] = ()
        self.watch = AnchorWatch(estimated_dof(rig.dof))
        self.watching = rig.safety.anchor_watch  # or once calibrated (the service's place)
        if rig.safety.align_at_rest:
            # imported now, not in the cycle that aligns (scipy's import: 1 s, a stall)
            import coordinator.calibration  # noqa: F401
        self._stopped_for_watch: Source | None = None
        self._rest_since: float | None = None  # gathering the rest pose's readings since
        self._rest_done = False  # read, or never to be (the rig was at work)
        self._rest: dict[str, list[float]] = {}
        self._rest_ids: tuple[str, ...] = ()  # the members whose readings they are
        self._geometry = (self._anchors[[]], self._attachments[[]])

    # ------------------------------------------------------------------ inputs

    def on_alive(self, module_id: str, alive: bool) -> None:
        """A module's liveliness token appeared (True) or went (False): a new process starts
        afresh (its cable judged anew)."""
        member = self.members.get(module_id)
        if member is not None:
            member.alive = alive
            if not alive:
                member.state_t = -math.inf
                self._clear_cable(member)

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
        """A module's state."""
        member = self.members.get(state.id)
        if member is not None:
            before = member.state
            member.state, member.state_t = state, now
            self._orient(member, state)
            if before is not None and before.mode is ModuleMode.FAULT and \
                    state.mode is not ModuleMode.FAULT:
                self._clear_cable(member)  # the module's fault was reset
            self._watch_cable(member, state)
            if state.mode is ModuleMode.FAULT and state.faults and not member.out_reason:
                member.out_reason = state.faults[0]
            ref = member.rate_ref  # seq counts loop steps: steps per second of the clock the
            # coordinator follows (over a second or more: arrival jitter averages out)
            if ref is None or now - ref[1] >= 1.0 or state.seq < ref[0]:
                if ref is not None and state.seq > ref[0] and now > ref[1]:
                    member.loop_hz = (state.seq - ref[0]) / (now - ref[1])
                member.rate_ref = (state.seq, now)

    def _orient(self, member: Member, state: ModuleState) -> None:
        """The state's direction into the world, by the module's base orientation (made anew,
        with its anchor, when its IMU's tilt has changed by more than :data:`TILT_STEP`)."""
        tilt, used = state.tilt, member.tilt
        if used is None or abs(tilt[0] - used[0]) > TILT_STEP or \
                abs(tilt[1] - used[1]) > TILT_STEP:
            self._place(state.id, tilt)
        (r0, r1, r2), (ux, uy, uz) = member.rotation, state.u
        member.u = (r0[0] * ux + r0[1] * uy + r0[2] * uz, r1[0] * ux + r1[1] * uy + r1[2] * uz,
                    r2[0] * ux + r2[1] * uy + r2[2] * uz)

    def _place(self, module_id: str, tilt: tuple[float, float]) -> None:
        """A module's base orientation and exit point for its heading and ``tilt``."""
        i, member = self._index[module_id], self.members[module_id]
        rotation = base_rotation(float(self._headings[i]), tilt)
        self._anchors[i] = self._bases[i] + rotation @ self._exits[i]
        member.rotation, member.tilt = rotation.tolist(), tilt
        self._geometry_ids = ()  # the members' anchors are made anew

    def set_base(self, module_id: str, base: np.ndarray, heading: float,
                 length_offset: float | None = None) -> None:
        """Where a module's base stands now (re-estimated: the anchor watch; aligned at rest)
        and, given, what its length readings lack (m, added to each)."""
        i, member = self._index[module_id], self.members[module_id]
        self._bases[i], self._headings[i] = base, heading
        if length_offset is not None:
            self._length_offsets[i] = length_offset
        self._place(module_id, member.tilt if member.tilt is not None else
                    self.rig.module(module_id).tilt)

    def place(self, modules: Sequence[str], bases: np.ndarray, headings: np.ndarray,
              length_offsets: np.ndarray, watch: bool = False) -> str:
        """Where ``modules`` stand (a calibration's: ``co3mandr calibrate`` between its poses),
        all or none: each base (m, world) at most :data:`PLACE_MOST` from its rig file's, its
        heading (rad) and what its length readings lack (m); ``watch``: the anchor watch
        starts. Returns why not ("" when placed); KeyError for an unknown module."""
        for module_id in modules:
            self.rig.module(module_id)
        bases = np.asarray(bases, dtype=float).reshape(len(modules), 3)
        headings = np.asarray(headings, dtype=float).reshape(len(modules))
        offsets = np.asarray(length_offsets, dtype=float).reshape(len(modules))
        if not (np.all(np.isfinite(bases)) and np.all(np.isfinite(headings))
                and np.all(np.isfinite(offsets))):
            return "a base, heading or length offset is not finite"
        far = [m for m, b in zip(modules, bases, strict=True)
               if np.linalg.norm(b - self.rig.module(m).base_position) > PLACE_MOST]
        if far:
            return (f"{', '.join(far)} more than {PLACE_MOST:g} m from the rig file's base: "
                    f"not a calibration's correction")
        for module_id, base, heading, offset in zip(modules, bases, headings, offsets,
                                                    strict=True):
            self.set_base(module_id, base, float(heading), float(offset))
        self.watching = self.watching or watch
        return ""

    def _watch_cable(self, member: Member, state: ModuleState) -> None:
        """The coordinator's own check for a broken cable, whatever the agent says: the one
        detector of :mod:`schemas.detectors`, on the module's own time (its states' ``seq``
        counts its tension-loop steps; a fall between two states is a snap only if neither
        their steps nor their stamps put them further apart than ``snap_time``; never their
        arrival). Only the states of a driven cable (ACTIVE, HOLD) are
        judged: one cut while its module was SAFE is caught once it stays slack through
        ``cable_takeup_time`` after the module resumes."""
        rate = self.rig.rates.tension
        t = state.seq / rate  # the module's own time: its loop's steps
        clock = member.cable_clock  # the gap since its last state: the longer of its steps
        # and its stamps (a frozen agent's steps stop while the world goes on); not the
        # stamps for how long a cable stays slack (a loaded machine stretches them)
        gap = None if clock is None else max((state.seq - clock[0]) / rate,
                                             state.stamp - clock[1])
        member.cable_clock = (state.seq, state.stamp)
        tracked = state.tension_cmd if state.mode is ModuleMode.ACTIVE else -math.inf
        verdict = member.cable.update(t, state.tension, tracked, state.speed > 0.0,
                                      state.mode in (ModuleMode.ACTIVE, ModuleMode.HOLD), gap)
        if verdict and not member.out_reason:
            member.out_reason = verdict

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
        self._clear_cable(member)
        return ""

    @staticmethod
    def _clear_cable(member: Member) -> None:
        if member.cable.verdict and member.out_reason == member.cable.verdict:
            member.out_reason = ""
        member.cable.clear()
        member.cable_clock = None

    def on_mocap(self, pose: MocapPose, now: float) -> None:
        """A motion-capture pose (``co3mandr/R/mocap/pose``)."""
        if self.pose_source is PoseSource.MOCAP:
            self.estimator.set_measured(pose.position, quat_to_matrix(pose.quaternion),
                                        pose.velocity, pose.angular_velocity, now)
            self._mocap_t = now

    def on_estop(self, engage: bool) -> None:
        """An e-stop locks every cable until it is released."""
        self.estopped = engage

    def switch(self, source: Source, now: float) -> Source:
        """Make ``source`` the wrench source from ``now``, a new operator motion; the last
        one is blended out over ``HANDOVER``."""
        self._previous, self._switched_t = self.source, now
        self.source = source
        self.motion += 1
        return source

    def current_reference(self) -> Reference:
        """Where the reference is now (a new source starts from it): the last one given, or
        the estimated pose at rest before the first cycle."""
        if self.reference is not None:
            return self.reference
        return Reference.at_rest(self.estimator.position, self.estimator.rotation)

    def move_to(self, goal: tuple[float, float, float], now: float,
                speed: float | None = None, rotation: np.ndarray | None = None) -> Goto:
        """Move the payload in a straight line to ``goal`` (and ``rotation``; default: the
        orientation it is being held at) at ``speed`` (default: the rig's top speed). The
        caller checks the target (:mod:`coordinator.commands`)."""
        start = self.current_reference()
        self.goal = np.asarray(goal, dtype=float).copy()
        self.goal_rotation = start.rotation.copy() if rotation is None else rotation.copy()
        source = Goto(start, self.goal, self.goal_rotation, self.limits.with_speed(speed), now)
        self.switch(source, now)
        return source

    # ------------------------------------------------------------------ the cycle's steps

    def current_members(self, now: float) -> tuple[str, ...]:
        """Members now, in rig order."""
        lost = self.rig.safety.lost_after
        out = []
        for module_id, m in self.members.items():
            if (m.alive and m.info is not None and m.state is not None
                    and now - m.state_t <= lost and m.state.mode is not ModuleMode.FAULT
                    and not m.cable.verdict and (module_id in self.active or self._taut(m))):
                out.append(module_id)
        return tuple(out)

    def _taut(self, member: Member) -> bool:
        """Whether a module that would join has taken up its cable: a fresh one (STANDBY: it
        takes up its slack on its own, at its floor) once it carries :data:`JOIN_TAUT` of its
        floor. A slack cable joined at its floor would be counted on for a share it cannot
        carry until it is taken up: the others would let the payload down by the slack (0.45 m
        for a lower module of the paper rig joining at the hold). A module that held before
        (SAFE or HOLD after a stall, an e-stop) joins at once: it resumes on setpoints only."""
        s = member.state
        assert s is not None
        return s.mode is not ModuleMode.STANDBY or \
            s.tension >= JOIN_TAUT * self._t_min[self._index[s.id]]

    def update_members(self, now: float, out: CycleOutput) -> tuple[str, ...]:
        """Who is in this cycle; a module that joins is pinned at the tension it holds (its
        ramp-in starts), one that left is out. Records both in ``out``."""
        ids = self.current_members(now)
        previous = set(self.active)
        out.joined = [i for i in ids if i not in previous]
        out.left = [i for i in self.active if i not in ids]
        for module_id in out.joined:
            self._join(module_id, now)
        for module_id in out.left:
            self.watch.forget(module_id)  # judged afresh when it is back
            self._hold_share(module_id, now)
        for module_id in out.joined:
            self.held.pop(module_id, None)  # back: it carries as a member again
        self.active = ids
        return ids

    def _hold_share(self, module_id: str, now: float) -> None:
        """Keep the share of a member just lost while it carried (:class:`HeldShare`); not
        of one whose cable is judged broken or slack (it carries nothing), nor of one that
        left on its own (its share was ramped out before)."""
        m = self.members[module_id]
        if self._J is None or m.state is None or m.cable.verdict or m.leaving_t is not None:
            return
        ids, J = self._J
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

    def estimate(self, ids: tuple[str, ...], now: float) -> PoseSource:
        """Update the pose estimate: fresh motion capture when the rig uses it, otherwise
        forward kinematics from the members' cables."""
        if self.pose_source is PoseSource.MOCAP and \
                now - self._mocap_t <= self.rig.safety.mocap_timeout:
            return PoseSource.MOCAP
        anchors, attachments = self._geometry_of(ids)
        self.estimator.update(anchors, attachments, self._lengths(ids),
                              np.array([self.members[i].u for i in ids]), now)
        return PoseSource.FK

    def _lengths(self, ids: tuple[str, ...]) -> np.ndarray:
        """The members' cable lengths (their newest states', with their length offsets)."""
        return np.array([s.length + self._length_offsets[self._index[i]] for i in ids
                         if (s := self.members[i].state) is not None])

    def _geometry_of(self, ids: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
        """The members' anchors and attachments (rebuilt only when the members change)."""
        if self._geometry_ids != ids:
            idx = [self._index[i] for i in ids]
            self._geometry = (self._anchors[idx], self._attachments[idx])
            self._geometry_ids = ids
        return self._geometry

    def desired_wrench(self, ids: tuple[str, ...], now: float, dt: float) -> np.ndarray:
        """The structure matrix of the members (6 x n, from their measured unit vectors) and,
        as side effects, the external wrench estimate and ``wrench_des``: gravity plus the
        pose PID toward the wrench source's reference."""
        position, rotation = self.estimator.position, self.estimator.rotation
        if self.source is None:  # first cycle with members: lift from where it is
            self.pid.reset()
            self._lift(now)
        elif self._lost:  # members again after none: go on from where the payload is
            self._lost = False
            self._resume(now)
        units = np.array([self.members[i].u for i in ids])
        levers = self._geometry_of(ids)[1] @ rotation.T
        J = structure_matrix_from_units(units, levers)
        self._J = (ids, J)
        self._held_wrench = self.held_wrench(now)
        self._estimate_external(J, ids, dt)
        ref = self._reference(now, dt)
        assert self.source is not None
        self.wrench_des = self.pid.wrench(ref.position, ref.rotation, position, rotation,
                                          self.estimator.velocity,
                                          self.estimator.angular_velocity, dt,
                                          integrate=self.source.done(now),
                                          target_velocity=ref.velocity,
                                          target_angular_velocity=ref.angular_velocity)
        return J

    def _lift(self, now: float) -> None:
        """A goto from the estimated pose (at rest) to ``goal`` at the lift speed."""
        start = Reference.at_rest(self.estimator.position, self.estimator.rotation)
        self.reference = None
        self._previous = None
        self.source = Goto(start, self.goal, self.goal_rotation,
                           self.limits.with_speed(self.rig.control.lift_speed), now)

    def _resume(self, now: float) -> None:
        """After every member was lost (a stalled network, a restarted rig): force
        amplification and a jog go on from the payload at rest (the operator's mode is kept);
        any other motion is given up for a lift to its goal from where the payload is."""
        start = Reference.at_rest(self.estimator.position, self.estimator.rotation)
        source = self.source
        self.reference, self._previous = None, None
        if isinstance(source, Amplify):
            self.source = Amplify(start, self.limits, self.box, source.admittance)
        elif isinstance(source, Jog):
            self.source = Jog(start, self.limits, self.box, self.rotation_axes)
        else:
            self._lift(now)

    def _reference(self, now: float, dt: float) -> Reference:
        """The source's reference, blended from the last source's during a hand-over."""
        assert self.source is not None
        ref = self.source.reference(now, dt, self.external)
        if self._previous is not None:
            w = smoothstep((now - self._switched_t) / HANDOVER)
            if w < 1.0:
                ref = blend(self._previous.reference(now, dt, self.external), ref, w)
            else:
                self._previous = None
        if not isinstance(self.source, Goto | Path):  # no goal of its own: it is where it is
            self.goal, self.goal_rotation = ref.position, ref.rotation
        self.reference = ref
        return ref

    def _estimate_external(self, J: np.ndarray, ids: tuple[str, ...], dt: float) -> None:
        """The external wrench on the payload, from the measured tensions, the payload's
        motion and its weight: ``W_ext = M a - J T + m g``, low-passed (no extra sensor)."""
        if not dt > 0.0:
            return
        tensions = np.array([s.tension for i in ids if (s := self.members[i].state) is not None])
        velocity = self.estimator.velocity
        a = 1.0 - math.exp(-2.0 * math.pi * self.rig.amplify.filter * dt)
        if self._velocity_before is not None:
            accel = (velocity - self._velocity_before) / dt
            self._acceleration += a * (accel - self._acceleration)
        self._velocity_before = velocity.copy()
        wrench = self.pid.gravity - J @ tensions - self._held_wrench
        wrench[:3] += self.rig.payload.mass * self._acceleration
        self.external += a * (np.where(self.pid.mask, wrench, 0.0) - self.external)

    def decide_mode(self, J: np.ndarray, ids: tuple[str, ...], now: float) -> None:
        """SAFE on an e-stop; out of SAFE once released and the members can carry the weight
        again: every member is ramped in anew from what it holds, and the target starts from
        where the payload is (no tension jump, no lunge)."""
        if self.estopped:
            self._enter(Event.ESTOP, now, ids)
        elif self.mode is CoordinatorMode.SAFE:
            if self.can_carry(J, ids):
                self._enter(Event.CAN_CARRY, now, ids)
        else:
            self._enter(Event.MEMBERS, now, ids)

    def stand_by(self) -> None:
        """Another coordinator holds the rig's token: this one commands nothing."""
        self._enter(Event.STAND_BY, 0.0, ())

    def take_rig(self) -> None:
        """This coordinator now holds the rig's token (the other's went)."""
        self._enter(Event.TAKE_RIG, 0.0, ())

    def _enter(self, event: Event, now: float, ids: tuple[str, ...]) -> None:
        """Take the table's edge for ``event`` in this mode, if there is one: the one place
        the coordinator's mode changes."""
        edge = COORDINATOR.next(self.mode, event)
        if edge is None:
            return
        self.mode = CoordinatorMode(edge.target)
        if edge.action is Action.LOSE:
            self._lost = self.source is not None
            self.pid.reset()
        elif edge.action is Action.RESUME:
            for module_id in ids:
                self._join(module_id, now)
            self.pid.reset()
            self._lift(now)

    def solve(self, J: np.ndarray, ids: tuple[str, ...], now: float) -> TensionResult:
        """The tension QP over the members' bounds (ramping in or out); SAFE when the answer
        is infeasible and the members could not carry the weight even with full bounds."""
        lo, hi = self._bounds(ids, now)
        result = self.solver.solve(J[self._rows],
                                   (self.wrench_des - self._held_wrench)[self._rows], lo, hi,
                                   members=ids)
        self.last_result = result
        if self.mode is CoordinatorMode.ACTIVE and not result.feasible and \
                not self.can_carry(J, ids):
            self._enter(Event.CANNOT_CARRY, now, ids)
        return result

    def setpoints(self, ids: tuple[str, ...], result: TensionResult) -> list[TensionSetpoint]:
        """One setpoint per member: the QP's tension, stepped no more than
        ``setpoint_step_max`` from the last one since it joined (the agents rate-limit too);
        in SAFE, lock at what each module tracks."""
        safe = self.mode is CoordinatorMode.SAFE
        step_max = self.rig.safety.setpoint_step_max
        mode = SetpointMode.SAFE if safe else SetpointMode.ACTIVE
        stamp = time.time()
        self.seq += 1
        out = []
        for k, module_id in enumerate(ids):
            state = self.members[module_id].state
            assert state is not None
            tension = float(state.tension_cmd if safe else result.tensions[k])
            last = self.commanded.get(module_id)
            if last is not None and not safe:
                tension = min(max(tension, last - step_max), last + step_max)
            self.commanded[module_id] = tension
            out.append(TensionSetpoint(
                id=module_id, seq=self.seq, epoch=self.epoch, tension=max(tension, 0.0),
                mode=mode, state_seq=state.seq, stamp=stamp))
        return out

    def payload_state(self, source: PoseSource) -> PayloadState:
        """The estimate the coordinator controls on."""
        e = self.estimator
        return PayloadState(
            seq=self.seq, position=vec3(e.position), quaternion=quat4(matrix_to_quat(e.rotation)),
            velocity=vec3(e.velocity), angular_velocity=vec3(e.angular_velocity), source=source)

    def cycle(self, now: float) -> CycleOutput:
        """One QP cycle: returns the setpoints (one per member) and the payload state."""
        out = CycleOutput()
        ids = self.update_members(now, out)
        dt = 0.0 if self._last_cycle is None else now - self._last_cycle
        self._last_cycle = now
        if not ids:
            self._enter(Event.NO_MEMBERS, now, ids)
            return out
        if self._at_rest(ids, now):
            return out  # the members hold their floor: the rest pose's readings (no setpoint)
        source = self.estimate(ids, now)
        if self.watching and self.source is not None:
            self.watch_anchors(ids, now)
        J = self.desired_wrench(ids, now, dt)
        self.decide_mode(J, ids, now)
        out.result = self.solve(J, ids, now)
        out.setpoints = self.setpoints(ids, out.result)
        out.payload = self.payload_state(source)
        return out

    def _at_rest(self, ids: tuple[str, ...], now: float) -> bool:
        """Before its first lift, while every member is in STANDBY (holding its floor, never
        commanded: the payload rests where the rig starts, the world frame's pose), the
        coordinator gathers the members' readings for :data:`REST_TIME` before it lifts:
        ``co3mandr calibrate``'s rest pose (:meth:`rest_readings`). A module that joins
        meanwhile starts the gathering anew: the readings are those of one set of members,
        every one taut at rest (one that joined 0.28 s after the others, still taking up its
        cable, was aligned on a few readings, and the payload held 7 cm from its goal)."""
        if self.source is not None or self._rest_done:
            return False
        if any((s := self.members[i].state) is None or s.mode is not ModuleMode.STANDBY
               for i in ids):
            self._rest_done = True  # a rig already at work (a takeover): no rest pose
            return False
        if self._rest_since is None or ids != self._rest_ids:
            self._rest_since, self._rest_ids = now, ids
            self._rest.clear()
        if now - self._rest_since >= REST_TIME:
            self._rest_done = True
            if self.rig.safety.align_at_rest:
                self.align_at_rest(ids)
            return False
        for module_id in ids:
            s = self.members[module_id].state
            assert s is not None
            total = self._rest.setdefault(module_id, [0.0] * 8)
            for k, value in enumerate((*s.u, s.length, s.tension, *s.tilt, 1.0)):
                total[k] += value
        return True

    def watch_anchors(self, ids: tuple[str, ...], now: float) -> None:
        """The anchor watch's cycle (:mod:`coordinator.anchorwatch`): a module that moved holds
        the payload (the motion it stopped is remembered); once its base is re-estimated, the
        base is moved there and that motion resumes (a goto goes on to its goal; anything
        else holds where it stopped)."""
        anchors, attachments = self._geometry_of(ids)
        states = [self.members[i].state for i in ids]
        verdict = self.watch.update(
            now, ids, anchors, attachments, self._lengths(ids),
            np.array([self.members[i].u for i in ids]),
            [s.tilt for s in states if s is not None],
            self.estimator.position, self.estimator.rotation)
        if verdict.moved:
            self._stopped_for_watch = self.source
            self.switch(Stop(self.current_reference(), self.limits, now), now)
        elif verdict.reestimated and verdict.anchor is not None:
            i, member = self._index[verdict.reestimated], self.members[verdict.reestimated]
            rotation = np.array(member.rotation)
            self.set_base(verdict.reestimated,
                          np.asarray(verdict.anchor) - rotation @ self._exits[i],
                          float(self._headings[i]))
            stopped, self._stopped_for_watch = self._stopped_for_watch, None
            if isinstance(stopped, Goto):
                self.move_to(vec3(stopped.profile.goal), now,
                             rotation=stopped.profile.goal_rotation)

    def rest_misfit(self, ids: Sequence[str]) -> dict[str, tuple[float, float]]:
        """Each member's misfit at rest against its base pose: ``(length, m; direction,
        rad)`` between its readings at rest and its cable from its anchor to the payload at
        its ``home_position``."""
        rest = self.rest_readings()
        home = np.asarray(self.rig.payload.home_position, dtype=float)
        turn = rpy_to_matrix(self.rig.payload.home_rpy)
        out = {}
        for module_id in ids:
            if module_id not in rest:
                continue
            i, r = self._index[module_id], rest[module_id]
            d = self._anchors[i] - (home + turn @ self._attachments[i])
            length = float(np.linalg.norm(d))
            u = np.array(self.members[module_id].rotation) @ np.array(r[:3])
            out[module_id] = (abs(length - r[3] - self._length_offsets[i]),
                              float(np.linalg.norm(u - d / length)))
        return out

    def align_at_rest(self, ids: Sequence[str]) -> None:
        """Where a member's readings at rest disagree with its base pose by more than
        :data:`ALIGN_LENGTH` or :data:`ALIGN_DIRECTION` (a tape-measured rig), every member's
        base pose and length zero become those that agree with the readings at rest and with
        the rig file's as closely as they allow (``[safety] align_at_rest``)."""
        from coordinator.calibration import PoseReadings, calibrate, rest_reading

        misfit = self.rest_misfit(ids)
        if not misfit or all(length <= ALIGN_LENGTH and direction <= ALIGN_DIRECTION
                             for length, direction in misfit.values()):
            return
        rest = PoseReadings(self.rig.payload.home_position, self.rig.payload.home_rpy,
                            {m: rest_reading(r) for m, r in self.rest_readings().items()})
        found = calibrate(self.rig, rest, [], modules=list(rest.readings)).modules
        for module_id, m in found.items():
            i = self._index[module_id]
            before = self._anchors[i].copy()
            self.set_base(module_id, np.array(m.base), m.heading,
                          m.length_zero - self.rig.module(module_id).length_zero)
            self.aligned[module_id] = float(np.linalg.norm(self._anchors[i] - before))

    def rest_readings(self) -> dict[str, tuple[float, ...]]:
        """Each module's mean reading at rest before the lift: ``(ux, uy, uz, length,
        tension, roll, pitch)`` (its direction in its base's frame, renormalised)."""
        out = {}
        for module_id, total in self._rest.items():
            n = total[7]
            u = np.array(total[:3]) / n
            u /= np.linalg.norm(u)
            out[module_id] = (*u.tolist(), *(v / n for v in total[3:7]))
        return out

    # ------------------------------------------------------------------ helpers

    def _bounds(self, ids: tuple[str, ...], now: float) -> tuple[np.ndarray, np.ndarray]:
        idx = [self._index[i] for i in ids]
        lo, hi = self._t_min[idx].copy(), self._t_max[idx].copy()
        ramp = self.rig.safety.ramp_in
        for k, module_id in enumerate(ids):
            m = self.members[module_id]
            assert m.joined_t is not None
            f = min(max((now - m.joined_t) / ramp, 0.0), 1.0)
            pinned = min(max(m.join_tension, lo[k]), hi[k])
            lo[k] = pinned + f * (lo[k] - pinned)
            hi[k] = pinned + f * (hi[k] - pinned)
            state = m.state
            if state is not None and LEAVING in state.faults and m.leaving_t is None:
                m.leaving_t, m.leave_tension = now, min(max(state.tension, lo[k]), hi[k])
            if m.leaving_t is not None:  # ramp out: its share goes down to Tmin over ramp_in
                g = min(max((now - m.leaving_t) / ramp, 0.0), 1.0)
                hi[k] = min(hi[k], m.leave_tension + g * (lo[k] - m.leave_tension))
        return lo, hi

    def _join(self, module_id: str, now: float) -> None:
        m = self.members[module_id]
        m.joined_t = now
        m.out_reason = ""
        m.cable.rearm()  # taken up anew: judged once taut again
        m.join_tension = m.state.tension if m.state is not None else 0.0
        m.leaving_t = None
        self.commanded.pop(module_id, None)  # its ramp starts from what it holds

    def can_carry(self, J: np.ndarray, ids: tuple[str, ...]) -> bool:
        """Whether the members could hold the payload's weight with their full bounds."""
        idx = [self._index[i] for i in ids]
        check = self.solver.solve(J[self._rows], self.pid.gravity[self._rows],
                                  self._t_min[idx], self._t_max[idx], members=ids)
        return check.feasible

    def errors(self) -> tuple[float, float]:
        """Distance (m) and angle (rad) from the estimated pose to the goal, on the
        controlled rows."""
        e = self.estimator
        axes = self.box.axes
        distance = float(np.linalg.norm((self.goal - e.position) * axes))
        turn = matrix_to_rotation_vector(self.goal_rotation @ e.rotation.T) * self.rotation_axes
        return distance, float(np.linalg.norm(turn))

    def arrived(self, now: float) -> bool:
        """The motion is over and the payload is at its goal within the tolerances."""
        if self.source is None or self.mode is not CoordinatorMode.ACTIVE or \
                not self.source.done(now):
            return False
        distance, angle = self.errors()
        c = self.rig.control
        return distance <= c.position_tolerance and angle <= c.orientation_tolerance

    def status(self, now: float, qp_hz: float = 0.0, cycle_us: float = 0.0, clock: str = "",
               realtime_factor: float = 0.0, qp_target: float = 0.0,
               late_cycles: int = 0) -> CoordinatorStatus:
        """The coordinator's summary for its status topic (``clock``, ``realtime_factor``,
        ``qp_target`` and ``late_cycles``: its process's, which the core does not know)."""
        ids = self.active
        r = self.last_result
        rows = self.rig.dof
        zeros = (0.0,) * 6
        ref = self.reference
        target = ref.position if ref is not None else self.goal
        target_rotation = ref.rotation if ref is not None else self.goal_rotation
        position = self.estimator.position
        distance, angle = self.errors()
        modes = tuple(str(s.mode) if (s := self.members[i].state) is not None else "?"
                      for i in ids)
        return CoordinatorStatus(
            epoch=self.epoch, mode=self.mode, members=ids,
            tensions=tuple(self.commanded.get(i, 0.0) for i in ids),
            wrench_des=tuple(float(x) for x in self.wrench_des),
            wrench=_six(rows, r.wrench) if r is not None and ids else zeros,
            residual=_six(rows, r.residual) if r is not None and ids else zeros,
            feasible=bool(r.feasible) if r is not None and ids else False,
            solve_us=float(r.solve_us) if r is not None else 0.0, seq=self.seq, qp_hz=qp_hz,
            cycle_us=cycle_us, pose_error=distance, position=vec3(position),
            target=vec3(target), modes=modes,
            loop_hz=tuple(self.members[i].loop_hz for i in ids),
            source=self.source.name if self.source is not None else "",
            motion=self.motion, arrived=self.arrived(now),
            quaternion=quat4(matrix_to_quat(self.estimator.rotation)),
            target_quaternion=quat4(matrix_to_quat(target_rotation)),
            orientation_error=angle, external=tuple(float(x) for x in self.external),
            out=tuple(f"{i}: {m.out_reason}" for i, m in self.members.items()
                      if m.out_reason and i not in ids),
            clock=clock, realtime_factor=realtime_factor,
            qp_target=qp_target or self.rig.rates.qp, loop_target=self.rig.rates.tension,
            late_cycles=late_cycles, anchor_watch=self.watch.reason)
