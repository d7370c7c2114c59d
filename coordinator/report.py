"""The coordinator's status (``co3mandr/R/coordinator/status``) from its core's parts: pure."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from coordinator.allocation import Allocation
from coordinator.anchorwatch import AnchorWatch
from coordinator.carry import Carry
from coordinator.director import MotionDirector
from coordinator.estimator import PoseEstimator
from coordinator.glide import Glide
from coordinator.membership import Membership
from coordinator.placement import Placement
from coordinator.relocation import Relocation
from coordinator.setdown import SetDown
from schemas.frames import matrix_to_quat, quat4, vec3
from schemas.messages import CoordinatorMode, CoordinatorStatus, PayloadState, PoseSource
from schemas.rig import Rig
from schemas.rows import MODES, NO_MODE


class Reported(Protocol):
    """What the status is read from (:class:`coordinator.core.CoordinatorCore`)."""

    rig: Rig
    epoch: int
    mode: CoordinatorMode
    membership: Membership
    director: MotionDirector
    allocation: Allocation
    estimator: PoseEstimator
    placement: Placement
    watch: AnchorWatch
    relocations: int
    carry: Carry | None
    set_down: SetDown | None

    def arrived(self, now: float) -> bool: ...

    def moves(self) -> list[Relocation | Glide]: ...


def payload_state(estimator: PoseEstimator, seq: int, source: PoseSource) -> PayloadState:
    """The estimate the coordinator controls on."""
    e = estimator
    return PayloadState(
        seq=seq, position=vec3(e.position), quaternion=quat4(matrix_to_quat(e.rotation)),
        velocity=vec3(e.velocity), angular_velocity=vec3(e.angular_velocity), source=source)


def _six(rows: tuple[int, ...], values: np.ndarray) -> tuple[float, ...]:
    out = np.zeros(6)
    out[list(rows)] = values
    return tuple(float(x) for x in out)


def status(core: Reported, now: float, qp_hz: float = 0.0, cycle_us: float = 0.0,
           clock: str = "", realtime_factor: float = 0.0, qp_target: float = 0.0,
           late_cycles: int = 0, rig_time: float = 0.0) -> CoordinatorStatus:
    """The coordinator's summary for its status topic (``clock``, ``realtime_factor``,
    ``qp_target``, ``late_cycles`` and ``rig_time``: its process's, which the core does not
    know)."""
    members, director, allocation = core.membership, core.director, core.allocation
    ids = members.active
    r = allocation.last_result if ids else None
    rows = core.rig.dof
    zeros = (0.0,) * 6
    ref = director.reference
    target = ref.position if ref is not None else director.goal
    target_rotation = ref.rotation if ref is not None else director.goal_rotation
    distance, angle = director.errors()
    places = members.places(ids)
    codes = members.newest.modes[places].tolist()
    modes = tuple(str(MODES[c]) if c != NO_MODE else "?" for c in codes)
    placed = core.placement
    return CoordinatorStatus(
        epoch=core.epoch, mode=core.mode, members=ids,
        tensions=tuple(allocation.commanded.get(i, 0.0) for i in ids),
        wrench_des=tuple(float(x) for x in allocation.wrench_des),
        wrench=_six(rows, r.wrench) if r is not None else zeros,
        residual=_six(rows, r.residual) if r is not None else zeros,
        feasible=bool(r.feasible) if r is not None else False,
        solve_us=float(allocation.last_result.solve_us)
        if allocation.last_result is not None else 0.0,
        seq=allocation.seq, qp_hz=qp_hz, cycle_us=cycle_us, pose_error=distance,
        position=vec3(core.estimator.position), target=vec3(target), modes=modes,
        loop_hz=tuple(members.loop_hz[places].tolist()),
        source=director.source.name if director.source is not None else "",
        motion=director.motion, arrived=core.arrived(now),
        quaternion=quat4(matrix_to_quat(core.estimator.rotation)),
        target_quaternion=quat4(matrix_to_quat(target_rotation)),
        orientation_error=angle, external=tuple(float(x) for x in allocation.external),
        out=tuple(f"{i}: {m.out_reason}" for i, m in members.members.items()
                  if m.out_reason and i not in ids),
        clock=clock, realtime_factor=realtime_factor,
        qp_target=qp_target or core.rig.rates.qp, loop_target=core.rig.rates.tension,
        late_cycles=late_cycles, anchor_watch=core.watch.reason, rig_time=rig_time,
        relocation=core.relocations, carry=core.carry.words() if core.carry else "",
        relocating=",".join(m for move in core.moves() for m in move.modules),
        phase=",".join(str(move.phase) for move in core.moves()),
        anchors=tuple(float(v) for i in ids for v in placed.anchors[placed.index[i]]),
        set_down=core.set_down.why if core.set_down is not None else "")
