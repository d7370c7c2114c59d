"""Tension allocation, pure: from the pose error to one tension setpoint per member.

Each cycle: the desired wrench ``Wdes`` (gravity compensation plus the pose PID toward the
reference, :class:`~coordinator.control.PosePID`), the external wrench on the payload
estimated from the measured tensions and its motion (no extra sensor), the tension QP over
the members' bounds (:class:`~coordinator.qp.TensionSolver`) for ``Wdes`` less what lost
members' braked cables still carry, and the setpoints, each stepped no more than
``setpoint_step_max`` from the last one sent.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from coordinator.control import PosePID
from coordinator.estimator import PoseEstimator, estimated_dof
from coordinator.motion import Reference
from coordinator.qp import Bounds, TensionResult
from coordinator.statics import SWING_ROWS, rig_solver
from schemas.messages import SetpointMode, TensionSetpoint
from schemas.rig import Rig


class Allocation:
    """The wrench and tension side of one rig's cycle (see the module's docstring)."""

    def __init__(self, rig: Rig, epoch: int, backend: str | None = None) -> None:
        self.rig = rig
        self.epoch = epoch
        self.solver = rig_solver(rig, backend)
        self.pid = PosePID(rig)
        self.rows = list(rig.dof)
        self.swing = rig.control.swing_damping if 4 not in rig.dof and \
            4 in estimated_dof(rig.dof) else 0.0
        self._swing_solver = rig_solver(rig, backend, swing=True) if self.swing else None
        self._pitch_rate = 0.0
        self.wrench_des = np.zeros(6)
        self.external = np.zeros(6)  # estimated external wrench on the payload (filtered)
        self.last_result: TensionResult | None = None
        self.commanded: dict[str, float] = {}  # the last setpoint sent to each member
        self.seq = 0
        self._velocity_before: np.ndarray | None = None
        self._acceleration = np.zeros(3)

    def forget(self, module_id: str) -> None:
        """A member (re)joins: its ramp starts from what it holds, not from its last
        setpoint."""
        self.commanded.pop(module_id, None)

    def desire(self, ref: Reference, estimator: PoseEstimator, dt: float,
               integrate: bool) -> np.ndarray:
        """``Wdes``: gravity plus the pose PID from the estimate toward ``ref``
        (``integrate``: the integral runs, once the motion is over)."""
        e = estimator
        self._pitch_rate = float(e.angular_velocity[1])
        self.wrench_des = self.pid.wrench(ref.position, ref.rotation, e.position, e.rotation,
                                          e.velocity, e.angular_velocity, dt,
                                          integrate=integrate, target_velocity=ref.velocity,
                                          target_angular_velocity=ref.angular_velocity)
        return self.wrench_des

    def estimate_external(self, J: np.ndarray, tensions: np.ndarray, held: np.ndarray,
                          velocity: np.ndarray, dt: float) -> None:
        """The external wrench on the payload, from the measured ``tensions`` (and the
        ``held`` shares' wrench), the payload's motion and its weight:
        ``W_ext = M a - J T + m g``, low-passed."""
        if not dt > 0.0:
            return
        a = 1.0 - math.exp(-2.0 * math.pi * self.rig.amplify.filter * dt)
        if self._velocity_before is not None:
            accel = (velocity - self._velocity_before) / dt
            self._acceleration += a * (accel - self._acceleration)
        self._velocity_before = velocity.copy()
        wrench = self.pid.gravity - J @ tensions - held
        wrench[:3] += self.rig.payload.mass * self._acceleration
        self.external += a * (np.where(self.pid.mask, wrench, 0.0) - self.external)

    def solve(self, J: np.ndarray, held: np.ndarray, bounds: Bounds,
              ids: tuple[str, ...]) -> TensionResult:
        """The tension QP over the controlled rows for ``Wdes`` less the ``held`` wrench."""
        rows = self.rows
        wanted = self.wrench_des - held
        if self._swing_solver is not None:  # the free pitch's swing damped: a moment row
            wanted[4] = -self.swing * self._pitch_rate
            swung = self._swing_solver.solve_within(J[SWING_ROWS], wanted[SWING_ROWS], bounds,
                                                    members=ids)
            result = dataclasses.replace(  # reported, and judged, on the controlled rows
                swung, wrench=swung.wrench[[0, 1]], residual=swung.residual[[0, 1]],
                feasible=self.solver.feasible(J[rows], wanted[rows], swung.tensions))
        else:
            result = self.solver.solve_within(J[rows], wanted[rows], bounds, members=ids)
        self.last_result = result
        return result

    def can_carry(self, J: np.ndarray, bounds: Bounds, ids: tuple[str, ...]) -> bool:
        """Whether tensions within ``bounds`` could hold the payload's weight."""
        rows = self.rows
        return self.solver.solve_within(J[rows], self.pid.gravity[rows], bounds,
                                        members=ids).feasible

    def setpoints(self, ids: Sequence[str], tracked: np.ndarray, state_seqs: np.ndarray,
                  tensions: np.ndarray, safe: bool, stamp: float) -> list[TensionSetpoint]:
        """One setpoint per member (in the QP's order; ``tracked`` and ``state_seqs``: what
        its newest state tracks and its ``seq``): the QP's tension (at its pulley:
        :meth:`coordinator.sag.Cables.at_pulleys`), stepped no more than
        ``setpoint_step_max`` from the last one since it joined (the agents rate-limit too);
        ``safe``: lock at what each module tracks. ``stamp``: the time the setpoints carry."""
        step_max = self.rig.safety.setpoint_step_max
        mode = SetpointMode.SAFE if safe else SetpointMode.ACTIVE
        self.seq += 1
        seq, epoch, commanded = self.seq, self.epoch, self.commanded
        out = []
        for module_id, tension, state_seq in zip(
                ids, (tracked if safe else tensions).tolist(), state_seqs.tolist(), strict=True):
            last = commanded.get(module_id)
            if last is not None and not safe:
                tension = min(max(tension, last - step_max), last + step_max)
            commanded[module_id] = tension
            out.append(TensionSetpoint(id=module_id, seq=seq, epoch=epoch,
                                       tension=max(tension, 0.0), mode=mode,
                                       state_seq=state_seq, stamp=stamp))
        return out
