"""The coordinator's cycle, pure: it wires the parts and keeps the coordinator's mode.

The process (:mod:`coordinator.service`) feeds it what arrives over zenoh and publishes what
``cycle`` returns; everything here is plain data and arithmetic, tested directly. The parts,
each a class of its own with its own tests:

- :class:`~coordinator.membership.Membership`: who is in, joining and leaving, the held
  shares, the ramp bounds, the broken-cable watch;
- :class:`~coordinator.placement.Placement`: where the modules stand (bases, headings,
  tilts, exit points, length zeros) and the rest alignment;
- :class:`~coordinator.estimator.PoseEstimator`: the payload's pose;
- :class:`~coordinator.director.MotionDirector`: the wrench sources and the reference;
- :class:`~coordinator.allocation.Allocation`: the wrenches, the QP and the setpoints;
- :class:`~coordinator.anchorwatch.AnchorWatch`: whether a base moved;
- :class:`~coordinator.setdown.SetDownPlanner`: where to set the payload down.

The coordinator's mode changes only along :data:`coordinator.modes.COORDINATOR`'s edges
(:meth:`CoordinatorCore._enter`). When the members cannot carry the payload's weight even with
their full bounds, it is set down (SET_DOWN): lowered to where they can, or to the ground.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from coordinator import report
from coordinator.allocation import Allocation
from coordinator.anchorwatch import AnchorWatch
from coordinator.carry import Carry
from coordinator.director import MotionDirector
from coordinator.estimator import PoseEstimator, estimated_dof
from coordinator.geometry import structure_matrix_from_units
from coordinator.glide import Glide
from coordinator.intake import FEW
from coordinator.membership import Membership
from coordinator.modes import COORDINATOR, Action, Event
from coordinator.moves import Phase
from coordinator.placement import Placement, RestPose
from coordinator.qp import Bounds, TensionResult
from coordinator.relocation import Relocation
from coordinator.sag import Cables
from coordinator.setdown import LANDED, SetDown, SetDownPlanner
from coordinator.workspace import Reach
from schemas.frames import quat_to_matrix, rpy_to_matrix
from schemas.messages import (
    CoordinatorMode,
    CoordinatorStatus,
    MocapPose,
    ModuleInfo,
    ModuleMode,
    ModuleState,
    PayloadState,
    PoseSource,
    TensionSetpoint,
)
from schemas.odometry import BaseDrive, Odometry
from schemas.rig import Rig
from schemas.rows import AT_TILT, AT_U, MODE_CODE, StateRows


@dataclass(slots=True)
class CycleOutput:
    """What one cycle publishes."""

    setpoints: list[TensionSetpoint] = field(default_factory=list)
    payload: PayloadState | None = None
    result: TensionResult | None = None
    joined: tuple[str, ...] = ()
    left: tuple[str, ...] = ()
    drives: list[BaseDrive] = field(default_factory=list)
    """A relocation's or a glide's orders to modules' bases, each once
    (``co3mandr/R/module/ID/drive``)."""


class CoordinatorCore:
    """One rig's coordinator logic. Call the ``on_*`` methods as messages arrive and
    ``cycle(now)`` at the QP rate; ``now`` is any monotonic clock in seconds.

    A cycle is a few named steps: the members (:meth:`Membership.update`), the rest pose
    before the first lift, the pose estimate (:meth:`estimate`), the anchor watch, the
    structure matrix and ``Wdes`` (:meth:`desired_wrench`), the mode (:meth:`decide_mode`),
    the QP (:meth:`solve`) and the setpoints.
    """

    def __init__(self, rig: Rig, epoch: int, backend: str | None = None,
                 pose_source: str | None = None) -> None:
        self.rig = rig
        self.epoch = epoch
        self.membership = Membership(rig)
        self.placement = Placement(rig)
        self.estimator = PoseEstimator(estimated_dof(rig.dof), rig.payload.home_position,
                                       rpy_to_matrix(rig.payload.home_rpy))
        self.reach = Reach(rig, anchors=self.placement.anchors)  # its own warm solver: checks
        # do not disturb the cycle's; the exit points where the placement has them now
        self.director = MotionDirector(rig, self.estimator, self.reach.box)
        self.allocation = Allocation(rig, epoch, backend)
        self.watch = AnchorWatch(estimated_dof(rig.dof))
        self.watching = rig.safety.anchor_watch  # or once calibrated (:meth:`place`)
        self.rest = RestPose()
        self.mode = CoordinatorMode.IDLE
        self.pose_source = PoseSource(pose_source or rig.control.pose_source)
        self.estopped = False
        self._J: tuple[tuple[str, ...], np.ndarray] | None = None  # the last cycle's
        self._held = np.zeros(6)  # what lost members' braked cables carry this cycle
        self._last_cycle: float | None = None
        self._mocap_t = -math.inf
        self.relocation: Relocation | None = None  # a module's base moving (issue 31)
        self.relocations = 0  # relocations begun (:meth:`begin`)
        self.glide: Glide | None = None  # modules driving while they carry (issue 31)
        self.glides = 0  # glides begun (:meth:`begin`)
        self.carry: Carry | None = None  # a carry's plan under way (issue 31)
        self.set_downs = SetDownPlanner(rig, self.placement.anchors)  # issue 34
        self.set_down: SetDown | None = None  # the set-down under way or last
        self._orders = 0  # BaseDrive orders sent

    # ------------------------------------------------------------------ inputs

    def on_alive(self, module_id: str, alive: bool) -> None:
        """A module's liveliness token appeared (True) or went (False)."""
        self.membership.on_alive(module_id, alive)

    def on_info(self, info: ModuleInfo) -> str:
        """A module's info; returns a problem ("" if it matches the rig file)."""
        return self.membership.on_info(info)

    def on_state(self, state: ModuleState, now: float) -> None:
        """A module's state (:meth:`on_states`)."""
        self.on_states(StateRows.of([state]), now)

    def on_states(self, rows: StateRows, now: float) -> None:
        """States, oldest first (a drain's, of any modules): into their members, their
        directions into the world, for each of :meth:`Membership.passes` (over arrays from
        :data:`~coordinator.intake.FEW` states, else one by one)."""
        for idx, part in self.membership.passes(rows):
            self.membership.take(idx, part, now)
            if len(idx) < FEW:
                for i, values in zip(idx.tolist(), part.values, strict=True):
                    self.placement.orient_one(i, values[AT_TILT], values[AT_U])
            else:
                self.placement.orient(idx, part.tilt, part.u)

    def on_mocap(self, pose: MocapPose, now: float) -> None:
        """A motion-capture pose (``co3mandr/R/mocap/pose``)."""
        if self.pose_source is PoseSource.MOCAP:
            self.estimator.set_measured(pose.position, quat_to_matrix(pose.quaternion),
                                        pose.velocity, pose.angular_velocity, now)
            self._mocap_t = now

    def on_odometry(self, module_id: str, odometry: Odometry) -> None:
        """A mobile base's odometry (the relocation or glide in progress follows it)."""
        for move in self.moves():
            if module_id in move.modules:
                move.on_odometry(odometry)

    def moves(self) -> list[Relocation | Glide]:
        """The relocation or glide under way (none, one or both)."""
        return [m for m in (self.relocation, self.glide) if m is not None]

    def on_estop(self, engage: bool) -> None:
        """An e-stop locks every cable until it is released."""
        self.estopped = engage

    def begin(self, move: Relocation | Glide) -> None:
        """A relocation or a glide begins (checked by its command)."""
        if isinstance(move, Glide):
            self.glide, self.glides = move, self.glides + 1
        else:
            self.relocation, self.relocations = move, self.relocations + 1

    def reset(self, module_id: str) -> str:
        """A module's fault reset on the coordinator's side (:meth:`Membership.reset`)."""
        return self.membership.reset(module_id)

    def place(self, modules: Sequence[str], bases: np.ndarray, headings: np.ndarray,
              length_offsets: np.ndarray, watch: bool = False) -> str:
        """A calibration's bases (:meth:`Placement.place`); ``watch``: the anchor watch
        starts. Returns why not ("" when placed)."""
        problem = self.placement.place(modules, bases, headings, length_offsets)
        self.watching = self.watching or (watch and not problem)
        return problem

    def stand_by(self) -> None:
        """Another coordinator holds the rig's token: this one commands nothing."""
        self._enter(Event.STAND_BY, 0.0, ())

    def take_rig(self) -> None:
        """This coordinator now holds the rig's token (the other's went)."""
        self._enter(Event.TAKE_RIG, 0.0, ())

    # ------------------------------------------------------------------ the cycle

    def cycle(self, now: float, stamp: float | None = None) -> CycleOutput:
        """One QP cycle at ``now``: returns the setpoints (one per member, carrying
        ``stamp``, default ``now``) and the payload state."""
        change = self.membership.update(now, self._J)
        for module_id in change.joined:
            self.allocation.forget(module_id)
        for module_id in change.left:
            self.watch.forget(module_id)  # judged afresh when it is back
        if change.ids and self.membership.lost(change):  # a loss mid-move stops the move
            self.director.stop_for_loss(now)
        out = CycleOutput(joined=change.joined, left=change.left)
        ids = change.ids
        dt = 0.0 if self._last_cycle is None else now - self._last_cycle
        self._last_cycle = now
        if not ids:
            self._enter(Event.NO_MEMBERS, now, ids)
            return out
        idx = self.membership.places(ids)
        newest = self.membership.newest
        if self._at_rest(ids, idx, now):
            return out  # the members hold their floor: the rest pose's readings (no setpoint)
        cables = self.placement.cables(idx, newest)
        source = self.estimate(ids, cables, now)
        if self.relocation is not None or self.glide is not None:
            self._move_bases(now, out)
        if self.watching and self.director.source is not None:
            placed = self.membership.placed(ids)  # a base moving by plan is no fault
            if self.glide is not None:
                placed = tuple(i for i in placed if i not in self.glide.modules)
            self.watch_anchors(placed, ids, cables, now)
        J = self.desired_wrench(ids, cables, now, dt)
        self.decide_mode(J, ids, cables, now)
        out.result = self.solve(J, ids, cables, now)
        if self.mode is CoordinatorMode.SET_DOWN:
            self._follow_set_down(J, ids, cables, bool(change.left), now)
        out.setpoints = self.allocation.setpoints(
            ids, newest.tension_cmd[idx], newest.seq[idx], cables.at_pulleys(out.result.tensions),
            self.mode is CoordinatorMode.SAFE, now if stamp is None else stamp)
        out.payload = report.payload_state(self.estimator, self.allocation.seq, source)
        if self.carry is not None:
            self.carry.step(self, now)
        return out

    def _move_bases(self, now: float, out: CycleOutput) -> None:
        """The relocation's or glide's cycle while the rig runs: its orders to its bases go
        out once each; once done it is over (a stuck one stays: a relocated module held at
        its floor, glided bases where their odometry has them)."""
        for move in self.moves():
            done = self.mode is CoordinatorMode.ACTIVE and move.step(now) is Phase.DONE
            if done and move is self.relocation:
                self.relocation = None
            elif done:
                self.glide = None
            bounds = move.bounds() if move.phase is Phase.DONE else {}
            for module_id in move.modules:  # judged afresh once placed, as well as known
                if module_id in bounds:
                    self.watch.placed(module_id, bounds[module_id])
                else:
                    self.watch.forget(module_id)  # a base moving by plan is no fault
            for o in move.take_orders():
                self._orders += 1
                out.drives.append(BaseDrive(id=o.module, epoch=self.epoch, seq=self._orders,
                                            site=o.site, heading=o.heading, go=o.go))

    def _at_rest(self, ids: tuple[str, ...], idx: np.ndarray, now: float) -> bool:
        """Before its first lift, while every member (at rig places ``idx``) is in STANDBY
        (holding its floor, never commanded: the payload rests where the rig starts), the
        rest pose's readings (:class:`RestPose`); once read, the rest alignment, where the
        rig file asks."""
        if self.director.source is not None or self.rest.done:
            return False
        if np.any(self.membership.newest.modes[idx] != MODE_CODE[ModuleMode.STANDBY]):
            self.rest.done = True  # a rig already at work (a takeover): no rest pose
            return False
        if self.rest.gather(ids, self.membership.states(ids), now):
            return True
        if self.rig.safety.align_at_rest:
            self.placement.align_at_rest(self.rest.readings())
        return False

    def estimate(self, ids: tuple[str, ...], cables: Cables, now: float) -> PoseSource:
        """Update the pose estimate: fresh motion capture when the rig uses it, otherwise
        forward kinematics from the members' cables (their chords)."""
        if self.pose_source is PoseSource.MOCAP and \
                now - self._mocap_t <= self.rig.safety.mocap_timeout:
            return PoseSource.MOCAP
        placed = self.membership.placed(ids)  # a moving base's exit point is not known
        if placed != ids and len(placed) >= 2:
            ids, cables = placed, cables.subset([ids.index(i) for i in placed])
        anchors, attachments = self.placement.of(ids)
        self.estimator.update(anchors, attachments, cables.lengths, cables.units, now)
        return PoseSource.FK

    def watch_anchors(self, ids: tuple[str, ...], members: tuple[str, ...], cables: Cables,
                      now: float) -> None:
        """The anchor watch's cycle (:mod:`coordinator.anchorwatch`) over ``ids`` of the
        cycle's ``members`` and their ``cables``: a module that moved holds the payload; once
        its exit point is re-estimated, its base is moved there and the motion stopped
        resumes (:meth:`MotionDirector.resume_after_watch`)."""
        keep = [k for k, m in enumerate(members) if m in ids]
        watched = cables.subset(keep)
        anchors, attachments = self.placement.of(ids)
        tilts = self.membership.newest.tilt[self.membership.places(ids)].tolist()
        verdict = self.watch.update(
            now, ids, anchors, attachments, watched.lengths, watched.units,
            [(a, b) for a, b in tilts], self.estimator.position, self.estimator.rotation)
        if verdict.moved:
            self.director.stop_for_watch(now)
        elif verdict.reestimated and verdict.anchor is not None:
            self.placement.move_exit(verdict.reestimated, verdict.anchor)
            self.director.resume_after_watch(now)

    def desired_wrench(self, ids: tuple[str, ...], cables: Cables, now: float,
                       dt: float) -> np.ndarray:
        """The structure matrix of the members (6 x n, from their cables' pulls at the
        payload) and, as side effects, the external wrench estimate and ``Wdes``: gravity
        plus the pose PID toward the wrench source's reference."""
        director, allocation = self.director, self.allocation
        if director.source is None:  # first cycle with members: lift from where it is
            allocation.pid.reset()
            director.lift(now)
        elif director.lost:  # members again after none: go on from where the payload is
            director.resume(now)
        levers = self.placement.of(ids)[1] @ self.estimator.rotation.T
        J = structure_matrix_from_units(cables.pulls, levers)
        self._J = (ids, J)
        self._held = self.membership.held_wrench(now)
        allocation.estimate_external(J, cables.tensions, self._held, self.estimator.velocity,
                                     dt)
        ref = director.reference_now(now, dt, allocation.external)
        assert director.source is not None
        allocation.desire(ref, self.estimator, dt, integrate=director.source.done(now))
        return J

    def decide_mode(self, J: np.ndarray, ids: tuple[str, ...], cables: Cables,
                    now: float) -> None:
        """SAFE on an e-stop; out of SAFE once released and the members can carry the weight."""
        if self.estopped:
            self._enter(Event.ESTOP, now, ids)
        elif self.mode is CoordinatorMode.SAFE:
            if not self.set_downs.keeps_locked(self.set_down, ids) and \
                    self.can_carry(J, ids, cables):
                self._enter(Event.CAN_CARRY, now, ids)
        else:
            self._enter(Event.MEMBERS, now, ids)

    def solve(self, J: np.ndarray, ids: tuple[str, ...], cables: Cables,
              now: float) -> TensionResult:
        """The tension QP (at the attachments) over the members' bounds (ramping in or out;
        their cables' sag floors); a set-down when the answer is infeasible and the members
        could not carry the weight even with full bounds."""
        bounds = Bounds(*cables.bounds(*self.membership.bounds(ids, now)), len(ids))
        result = self.allocation.solve(J, self._held, bounds, ids)
        if self.mode is CoordinatorMode.ACTIVE and not result.feasible and \
                not self.can_carry(J, ids, cables):
            self._plan_set_down(ids, now)
        return result

    def can_carry(self, J: np.ndarray, ids: tuple[str, ...], cables: Cables) -> bool:
        """Whether the members could hold the payload's weight with their full bounds."""
        bounds = Bounds(*cables.bounds(*self.membership.full_bounds(ids)), len(ids))
        return self.allocation.can_carry(J, bounds, ids)

    def _enter(self, event: Event, now: float, ids: tuple[str, ...]) -> None:
        """Take the table's edge for ``event`` in this mode, if there is one: the one place
        the coordinator's mode changes."""
        edge = COORDINATOR.next(self.mode, event)
        if edge is None:
            return
        self.mode = CoordinatorMode(edge.target)
        if self.mode is CoordinatorMode.SAFE:
            for move in self.moves():
                move.stop(now)  # its bases stop where they are
        if edge.action is Action.LOSE:
            self.director.lost = self.director.source is not None
            self.allocation.pid.reset()
        elif edge.action is Action.SET_DOWN and self.set_down is not None:
            self.director.set_down(self.set_down, now)
            self.allocation.pid.reset()
        elif edge.action is Action.RESUME:
            placed = self.membership.placed(ids)
            for module_id in ids:
                if module_id in placed:
                    self.membership.join(module_id, now)
                else:  # a moving base's module: down to its floor anew, from what it holds
                    self.membership.begin_move(module_id, now)
                self.allocation.forget(module_id)
            self.allocation.pid.reset()
            self.director.lift(now)
            for move in self.moves():
                move.release(now)

    def _plan_set_down(self, ids: tuple[str, ...], now: float) -> None:
        """Where members ``ids`` can hold the payload near where it is: SET_DOWN there, or
        SAFE where they can nowhere near."""
        e = self.estimator
        self.set_down = plan = self.set_downs.plan(e.position, e.rotation, ids)
        self._enter(Event.CANNOT_CARRY if plan.held else Event.NOWHERE_NEAR, now, ids)

    def _follow_set_down(self, J: np.ndarray, ids: tuple[str, ...], cables: Cables, left: bool,
                         now: float) -> None:
        """SET_DOWN's cycle: LANDED on the ground; HELD once moved where the members carry it;
        planned anew when another member goes or its goal did not hold (SAFE if none)."""
        assert self.director.source is not None and self.set_down is not None
        done = self.director.source.done(now)
        if self.estimator.position[2] <= self.set_downs.ground + LANDED:
            self.set_down = self.set_down.landed()
            self._enter(Event.LANDED, now, ids)
        elif done and self.can_carry(J, ids, cables):  # its weight, where it is now
            self._enter(Event.HELD, now, ids)
        elif left or done:
            self._plan_set_down(ids, now)

    # ------------------------------------------------------------------ outputs

    def arrived(self, now: float) -> bool:
        """The motion is over and the payload is at its goal within the tolerances."""
        return self.mode is CoordinatorMode.ACTIVE and self.director.arrived(now)

    def status(self, now: float, qp_hz: float = 0.0, cycle_us: float = 0.0, clock: str = "",
               realtime_factor: float = 0.0, qp_target: float = 0.0,
               late_cycles: int = 0, rig_time: float = 0.0) -> CoordinatorStatus:
        """The status topic's summary (:func:`coordinator.report.status`: the process's args)."""
        return report.status(self, now, qp_hz, cycle_us, clock, realtime_factor, qp_target,
                             late_cycles, rig_time)
