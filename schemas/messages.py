"""Message types of the wire contract: the rig's own (a module's info, state and setpoint, a
computer's batches, the payload's state, the coordinator's status, e-stops, operator commands,
motion capture), and, re-exported, the codec (:mod:`schemas.codec`), the field checks
(:mod:`schemas.fields`) and the simulated world's (:mod:`schemas.link`): one module to import
the wire from."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, ClassVar

from schemas.codec import Message, message_list
from schemas.errors import SchemaError
from schemas.fields import (
    FORCE,
    MAX_MEMBERS,
    SEQ,
    STAMP,
    VEC3,
    VEC6,
    arguments,
    boolean,
    choice,
    f64,
    id_list,
    ident,
    spec,
    text,
    text_list,
    vector,
)
from schemas.link import (
    ActuatorCommand,
    CoordinatorCycle,
    SensorFrame,
    SimClock,
    SimDisturbance,
    SimFault,
    SimLink,
    SimPose,
)
from schemas.odometry import BaseDrive, Odometry

LEAVING = "leaving"
"""In a ModuleState's ``faults``: the module is being stopped; ramp its share out."""


class ModuleMode(StrEnum):
    """Agent modes (docs/design.md), in their order of escalation."""

    STANDBY = "STANDBY"
    ACTIVE = "ACTIVE"
    HOLD = "HOLD"
    SAFE = "SAFE"
    FAULT = "FAULT"


class SetpointMode(StrEnum):
    """What a setpoint asks of a module: track its tension, or lock its cable length."""

    ACTIVE = "ACTIVE"
    SAFE = "SAFE"


class CoordinatorMode(StrEnum):
    """The coordinator's own mode."""

    IDLE = "IDLE"  # no module commanded yet
    ACTIVE = "ACTIVE"  # solving and commanding tensions
    SAFE = "SAFE"  # the e-stop, or the payload set down: every module commanded SAFE
    BACKUP = "BACKUP"  # another coordinator holds the rig: this one does not command
    SET_DOWN = "SET_DOWN"  # the members cannot carry it where it is: lowered where they can


class PoseSource(StrEnum):
    """Where a payload pose estimate came from."""

    FK = "fk"  # forward kinematics from the modules' cable lengths and directions
    MOCAP = "mocap"  # motion capture (in simulation, the sim's true pose)
    NONE = "none"  # no estimate yet


@dataclass(frozen=True, slots=True)
class ModuleInfo(Message):
    """What a module is: its geometry, limits and hardware. Published on join and queryable."""

    NAME: ClassVar[str] = "ModuleInfo"
    id: str = spec(ident)
    anchor: tuple[float, float, float] = spec(VEC3)
    attachment: tuple[float, float, float] = spec(VEC3)
    t_min: float = spec(FORCE)
    t_max: float = spec(FORCE)
    tension_rate_max: float = spec(f64(0.0, 1e9))
    backend: str = spec(text(64, re.compile(r"[A-Za-z0-9_.:-]+")))
    stamp: float = spec(STAMP, default=0.0)
    tension_source: str = spec(text(16), default="load-cell")  # or "current" (no load cell)

    def _validate(self) -> None:
        if self.t_min > self.t_max:
            raise SchemaError(self.NAME, "t_min", f"{self.t_min} exceeds t_max {self.t_max}")


@dataclass(frozen=True, slots=True)
class ModuleState(Message):
    """A module's measured state, published by its agent at >= 500 Hz."""

    NAME: ClassVar[str] = "ModuleState"
    id: str = spec(ident)
    seq: int = spec(SEQ)
    mode: ModuleMode = spec(choice(ModuleMode))
    tension: float = spec(f64(-1e7, 1e7))  # measured, N; a load cell can read below zero
    tension_cmd: float = spec(FORCE)
    u: tuple[float, float, float] = spec(vector(3, unit=True))
    length: float = spec(f64(0.0, 1e4))
    speed: float = spec(f64(-1e3, 1e3))
    current: float = spec(f64(-1e4, 1e4))
    faults: tuple[str, ...] = spec(text_list, default=())
    setpoint_seq: int = spec(SEQ, default=0)
    stamp: float = spec(STAMP, default=0.0)
    rejected: int = spec(SEQ, default=0)  # setpoints refused so far
    reject_reason: str = spec(text(256), default="")  # why the last one was
    # rad: its base's roll and pitch from its IMU (low-passed); u is in its base's frame
    tilt: tuple[float, float] = spec(vector(2, lo=-math.pi / 2, hi=math.pi / 2),
                                     default=(0.0, 0.0))


@dataclass(frozen=True, slots=True)
class TensionSetpoint(Message):
    """The coordinator's tension for one module. Within an ``epoch``, ``seq`` strictly
    increases: a module follows only a setpoint newer than the last it followed, and only
    for ``hold_after`` of its own clock (no time-to-live on the wire: judging a setpoint's age
    by its sender's stamp would need the machines' clocks in step).

    ``mode`` SAFE tells the module to lock its cable length. ``state_seq`` is the ``seq`` of
    the newest ModuleState of that module the QP saw (for round-trip measurement).
    """

    NAME: ClassVar[str] = "TensionSetpoint"
    id: str = spec(ident)
    seq: int = spec(SEQ)
    epoch: int = spec(SEQ)
    tension: float = spec(FORCE)
    mode: SetpointMode = spec(choice(SetpointMode), default=SetpointMode.ACTIVE)
    state_seq: int = spec(SEQ, default=0)
    stamp: float = spec(STAMP, default=0.0)


@dataclass(frozen=True, slots=True)
class ModuleStates(Message):
    """The states of one module computer's modules of one period, in one message
    (``co3mandr/R/computer/C/states``): each exactly its ModuleState, as the module would put
    it on its own key. The coordinator takes from it only the states of the modules the rig
    file gives that computer."""

    NAME: ClassVar[str] = "ModuleStates"
    computer: str = spec(ident)
    states: tuple[ModuleState, ...] = spec(message_list(ModuleState))


@dataclass(frozen=True, slots=True)
class TensionSetpoints(Message):
    """One cycle's setpoints of one module computer's modules, in one message
    (``co3mandr/R/computer/C/setpoints``): each exactly its TensionSetpoint, which each
    module follows as one on its own key."""

    NAME: ClassVar[str] = "TensionSetpoints"
    computer: str = spec(ident)
    setpoints: tuple[TensionSetpoint, ...] = spec(message_list(TensionSetpoint))


@dataclass(frozen=True, slots=True)
class PayloadState(Message):
    """The payload pose estimate the coordinator controls on (reference point: the COM)."""

    NAME: ClassVar[str] = "PayloadState"
    seq: int = spec(SEQ)
    position: tuple[float, float, float] = spec(VEC3)
    quaternion: tuple[float, float, float, float] = spec(vector(4, unit=True))  # w, x, y, z
    velocity: tuple[float, float, float] = spec(VEC3)
    angular_velocity: tuple[float, float, float] = spec(VEC3)
    source: PoseSource = spec(choice(PoseSource))
    stamp: float = spec(STAMP, default=0.0)


@dataclass(frozen=True, slots=True)
class CoordinatorStatus(Message):
    """The coordinator's summary, 10-50 Hz: members, their tensions and the QP's outcome.

    Wrenches are full 6-vectors ``[Fx, Fy, Fz, Mx, My, Mz]``; rows the rig does not control
    are zero.
    """

    NAME: ClassVar[str] = "CoordinatorStatus"
    epoch: int = spec(SEQ)
    mode: CoordinatorMode = spec(choice(CoordinatorMode))
    members: tuple[str, ...] = spec(id_list)
    tensions: tuple[float, ...] = spec(vector(max_len=MAX_MEMBERS))
    wrench_des: tuple[float, ...] = spec(VEC6)
    wrench: tuple[float, ...] = spec(VEC6)
    residual: tuple[float, ...] = spec(VEC6)
    feasible: bool = spec(boolean)
    solve_us: float = spec(f64(0.0))
    seq: int = spec(SEQ, default=0)
    qp_hz: float = spec(f64(0.0), default=0.0)
    cycle_us: float = spec(f64(0.0), default=0.0)
    pose_error: float = spec(f64(0.0), default=0.0)
    position: tuple[float, ...] = spec(VEC3, default=(0.0, 0.0, 0.0))
    target: tuple[float, ...] = spec(VEC3, default=(0.0, 0.0, 0.0))
    modes: tuple[str, ...] = spec(text_list, default=())
    loop_hz: tuple[float, ...] = spec(vector(max_len=MAX_MEMBERS, lo=0.0), default=())
    stamp: float = spec(STAMP, default=0.0)
    # the wrench source (hold, stop, goto, path, jog, amplify) and its motion: ``motion``
    # counts accepted motion commands (an OperatorReply gives the number of its own);
    # ``arrived``: that motion is over and the payload is at its goal within the rig's
    # position and orientation tolerances
    source: str = spec(text(16), default="")
    motion: int = spec(SEQ, default=0)
    arrived: bool = spec(boolean, default=False)
    quaternion: tuple[float, ...] = spec(vector(4, unit=True), default=(1.0, 0.0, 0.0, 0.0))
    target_quaternion: tuple[float, ...] = spec(vector(4, unit=True),
                                                default=(1.0, 0.0, 0.0, 0.0))
    orientation_error: float = spec(f64(0.0), default=0.0)  # rad, to the goal
    external: tuple[float, ...] = spec(VEC6, default=(0.0,) * 6)  # estimated, N and N m
    out: tuple[str, ...] = spec(text_list, default=())  # "module: why" of each dropped module
    # what the rig steps on ("wall", "sim"; "" from an older coordinator), the sim's real-time
    # factor (0: no sim heard), and the rates qp_hz and loop_hz are measured against
    clock: str = spec(text(8), default="")
    realtime_factor: float = spec(f64(0.0), default=0.0)
    qp_target: float = spec(f64(0.0), default=0.0)
    loop_target: float = spec(f64(0.0), default=0.0)
    # QP cycles since the coordinator started that began more than a period late (a deadline
    # missed: the machine could not keep the rate), reported, not averaged away
    late_cycles: int = spec(SEQ, default=0)
    # the anchor watch: why the payload is held for a module that moved ("" while all is well)
    anchor_watch: str = spec(text(256), default="")
    # s: the rig's time at this status, the one clock every tool reads the rig by: on the
    # sim's clock the sim's time, else the coordinator computer's wall clock (Unix time)
    rig_time: float = spec(f64(0.0), default=0.0)
    # relocations (issue 31): how many this coordinator began (as ``motion`` counts motions),
    # the module whose base moves now ("" for none: the last is over) and its phase
    # (ramp-out, drive, held, settle, ramp-in, stuck)
    relocation: int = spec(SEQ, default=0)
    relocating: str = spec(text(512), default="")  # a glide's modules, comma-separated
    phase: str = spec(text(16), default="")
    # the carry under way or last (issue 31): "step K of N: ...", "done: ...", "failed at ..."
    carry: str = spec(text(512), default="")
    # each member's exit point where the coordinator has it (world, m; x, y, z in the
    # members' order): a moving base's as it drives (issue 31)
    anchors: tuple[float, ...] = spec(vector(max_len=3 * MAX_MEMBERS), default=())
    # the controlled set-down (issue 34): why and where, from its start ("" for none)
    set_down: str = spec(text(512), default="")

    def _validate(self) -> None:
        if len(self.tensions) != len(self.members):
            raise SchemaError(self.NAME, "tensions", "must have one entry per member")
        for name in ("modes", "loop_hz"):
            if getattr(self, name) and len(getattr(self, name)) != len(self.members):
                raise SchemaError(self.NAME, name, "must have one entry per member")
        if self.anchors and len(self.anchors) != 3 * len(self.members):
            raise SchemaError(self.NAME, "anchors", "must have x, y, z per member")


@dataclass(frozen=True, slots=True)
class EStop(Message):
    """An emergency stop (``engage``) or its explicit release, from any operator tool."""

    NAME: ClassVar[str] = "EStop"
    engage: bool = spec(boolean)
    source: str = spec(text(128))
    reason: str = spec(text(1024), default="")
    stamp: float = spec(STAMP, default=0.0)


_COMMAND = re.compile(r"[a-z][a-z0-9_-]{0,31}")


@dataclass(frozen=True, slots=True)
class OperatorCommand(Message):
    """A request to the coordinator's command queryable (``co3mandr/R/coordinator/cmd/NAME``)."""

    NAME: ClassVar[str] = "OperatorCommand"
    command: str = spec(text(32, _COMMAND))
    args: dict[str, Any] = spec(arguments, default_factory=dict)
    stamp: float = spec(STAMP, default=0.0)


@dataclass(frozen=True, slots=True)
class OperatorReply(Message):
    """The coordinator's answer to an OperatorCommand."""

    NAME: ClassVar[str] = "OperatorReply"
    ok: bool = spec(boolean)
    message: str = spec(text(4096), default="")
    data: dict[str, Any] = spec(arguments, default_factory=dict)


@dataclass(frozen=True, slots=True)
class MocapPose(Message):
    """The payload's pose as a motion-capture system measures it (``co3mandr/R/mocap/pose``).

    The sim publishes it in place of a motion-capture system; a bridge for a real one publishes
    the same. A system that measures only the pose sends its differentiated pose as the
    velocities. ``stamp``: wall-clock time of the measurement.
    """

    NAME: ClassVar[str] = "MocapPose"
    seq: int = spec(SEQ)
    position: tuple[float, float, float] = spec(VEC3)
    quaternion: tuple[float, float, float, float] = spec(vector(4, unit=True))  # w, x, y, z
    velocity: tuple[float, float, float] = spec(VEC3)
    angular_velocity: tuple[float, float, float] = spec(VEC3)
    stamp: float = spec(STAMP, default=0.0)

ALL_MESSAGES: tuple[type[Message], ...] = (
    ModuleInfo, ModuleState, TensionSetpoint, PayloadState, CoordinatorStatus, EStop,
    OperatorCommand, OperatorReply, MocapPose, SensorFrame, ActuatorCommand, SimLink, SimPose,
    SimDisturbance, SimFault, SimClock, CoordinatorCycle, ModuleStates, TensionSetpoints,
    Odometry, BaseDrive,
)
