"""The simulated world's messages, pure: the sim link's records (a module's SensorFrame and
ActuatorCommand, in a fixed binary layout on UDP, as a drive's frames on its bus), and the
sim's own messages on ``co3mandr/R/sim/**`` (its link, clock, true pose, disturbances and
injected faults)."""

from __future__ import annotations

import functools
import struct
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, ClassVar, Self

from schemas.codec import Message
from schemas.errors import SchemaError
from schemas.fields import (
    ID_PATTERN,
    MAX_MEMBERS,
    SEQ,
    STAMP,
    VEC3,
    VEC6,
    boolean,
    choice,
    f64,
    ident,
    spec,
    text,
    vector,
)

LINK_VERSION = 1
"""Version of the sim link's binary layout (the first byte of every datagram)."""
_LINK_HEAD = struct.Struct("<BBB")  # version, kind, length of the module id
_FRAME_BODY = struct.Struct("<Q10dQ")
_COMMAND_BODY = struct.Struct("<QQd?d")
_FRAME_KIND, _COMMAND_KIND = ord("F"), ord("C")


def _link_records(msg: str, payload: bytes, kind: int, body: struct.Struct
                  ) -> list[tuple[str, int]]:
    """The module id and body start of each record of a sim-link datagram (one record, or
    several back to back: the frames or the commands of the modules of one module computer);
    SchemaError if a record's version, kind or size is not this layout's."""
    out, start, size = [], 0, len(payload)
    while True:
        if size - start < _LINK_HEAD.size:
            raise SchemaError(msg, "", f"is {size} bytes: too short for the header of its "
                              f"record at byte {start}")
        version, got, n = _LINK_HEAD.unpack_from(payload, start)
        if version != LINK_VERSION or got != kind:
            raise SchemaError(msg, "", f"is not a sim-link {chr(kind)} datagram of version "
                              f"{LINK_VERSION} (version {version}, kind {got})")
        begin = start + _LINK_HEAD.size
        end = begin + n + body.size
        if size < end:
            raise SchemaError(msg, "", f"is {size} bytes: its record at byte {start} needs "
                              f"{end}")
        try:
            module_id = payload[begin:begin + n].decode()
        except UnicodeDecodeError:
            raise SchemaError(msg, "id", "is not UTF-8") from None
        if not ID_PATTERN.fullmatch(module_id):
            raise SchemaError(msg, "id", f"{module_id!r} is not a module id")
        out.append((module_id, begin + n))
        if end == size:
            return out
        start = end


def _link_id(msg: str, payload: bytes, kind: int, body: struct.Struct) -> tuple[str, int]:
    """The module id of a sim-link datagram of one record and where its body starts;
    SchemaError if it is not one record of this layout."""
    records = _link_records(msg, payload, kind, body)
    if len(records) != 1:
        raise SchemaError(msg, "", f"holds {len(records)} records, not one")
    return records[0]


@functools.lru_cache(maxsize=4096)  # the sim's and the agents' hot path: a few ids, each often
def _link_head(module_id: str, kind: int) -> bytes:
    raw = module_id.encode()
    return _LINK_HEAD.pack(LINK_VERSION, kind, len(raw)) + raw


@dataclass(frozen=True, slots=True)
class SensorFrame(Message):
    """One module's raw sensor readings from the simulated world (its hardware's frame).

    On the sim link (a hardware bus, not the rig's network) it travels in a fixed binary
    layout, as a drive's frame would: :meth:`encode` and :meth:`decode` (and the tuple of
    :meth:`unpack`, the tension loop's hot path) check the layout and the id, not the values:
    a reading is what the sensor says, and the agent judges it (a non-finite one is a fault)."""

    NAME: ClassVar[str] = "SensorFrame"
    id: str = spec(ident)
    seq: int = spec(SEQ)
    t: float = spec(f64(0.0))  # world time, s
    load_cell: float = spec(f64(-1e7, 1e7))  # N
    yaw: float = spec(f64(-10.0, 10.0))  # rad, quantised by the encoder
    pitch: float = spec(f64(-10.0, 10.0))  # rad
    drum_angle: float = spec(f64(-1e9, 1e9))  # rad, the drum encoder
    drum_speed: float = spec(f64(-1e6, 1e6))  # rad/s
    current: float = spec(f64(-1e4, 1e4))  # A, measured motor current
    imu_accel: tuple[float, float, float] = spec(VEC3, default=(0.0, 0.0, 9.81))
    command_seq: int = spec(SEQ, default=0)  # seq of the last actuator command applied

    def encode(self) -> bytes:
        """The frame's sim-link datagram."""
        return _link_head(self.id, _FRAME_KIND) + _FRAME_BODY.pack(
            self.seq, self.t, self.load_cell, self.yaw, self.pitch, self.drum_angle,
            self.drum_speed, self.current, *self.imu_accel, self.command_seq)

    @staticmethod
    def pack(module_id: str, seq: int, t: float, load_cell: float, yaw: float, pitch: float,
             drum_angle: float, drum_speed: float, current: float,
             imu_accel: tuple[float, float, float], command_seq: int) -> bytes:
        """A frame's datagram from its values (the sim's hot path: no object built)."""
        return _link_head(module_id, _FRAME_KIND) + _FRAME_BODY.pack(
            seq, t, load_cell, yaw, pitch, drum_angle, drum_speed, current, *imu_accel,
            command_seq)

    @classmethod
    def unpack(cls, payload: bytes) -> tuple[Any, ...]:
        """``(id, seq, t, load_cell, yaw, pitch, drum_angle, drum_speed, current, ax, ay, az,
        command_seq)`` of a datagram; SchemaError if it is not a frame."""
        module_id, start = _link_id(cls.NAME, payload, _FRAME_KIND, _FRAME_BODY)
        return (module_id, *_FRAME_BODY.unpack_from(payload, start))

    @classmethod
    def unpack_all(cls, payload: bytes) -> list[tuple[Any, ...]]:
        """:meth:`unpack` of every frame of a datagram of one or more (a module computer's
        modules' frames of one period); SchemaError if any is not a frame."""
        unpack = _FRAME_BODY.unpack_from
        return [(module_id, *unpack(payload, start)) for module_id, start in
                _link_records(cls.NAME, payload, _FRAME_KIND, _FRAME_BODY)]

    @classmethod
    def decode(cls, payload: bytes | bytearray | memoryview) -> Self:
        """The frame of a sim-link datagram; SchemaError if it is not one."""
        v = cls.unpack(bytes(payload))
        return cls(v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8],
                   (v[9], v[10], v[11]), v[12])


@dataclass(frozen=True, slots=True)
class ActuatorCommand(Message):
    """A module's command to its simulated drive: motor current, or a locked drum.

    ``seq`` counts commands from 1; a command with ``seq`` 0 only attaches its sender to the
    sim link (the sim then sends it this module's frames) and commands nothing.
    ``frame_seq``: the frame this command answers (0: none), which a sim on its own clock
    waits for before it steps again; ``seq`` 0 with a ``frame_seq`` is that answer alone (an
    emulated CAN module's on the sim's clock: its command went to the drive over its bus).
    The same fixed binary layout as :class:`SensorFrame`."""

    NAME: ClassVar[str] = "ActuatorCommand"
    id: str = spec(ident)
    seq: int = spec(SEQ)
    current: float = spec(f64(-1e4, 1e4))  # A
    brake: bool = spec(boolean, default=False)
    stamp: float = spec(STAMP, default=0.0)  # wall-clock time of the loop step that sent it
    frame_seq: int = spec(SEQ, default=0)

    def encode(self) -> bytes:
        """The command's sim-link datagram."""
        return _link_head(self.id, _COMMAND_KIND) + _COMMAND_BODY.pack(
            self.seq, self.frame_seq, self.current, self.brake, self.stamp)

    @classmethod
    def decode(cls, payload: bytes | bytearray | memoryview) -> Self:
        """The command of a sim-link datagram; SchemaError if it is not one, or if its
        current is not finite (a drive must never be driven by one)."""
        raw = bytes(payload)
        return cls._command(raw, *_link_id(cls.NAME, raw, _COMMAND_KIND, _COMMAND_BODY))

    @classmethod
    def decode_all(cls, payload: bytes) -> list[Self]:
        """The commands of a datagram of one or more (a module computer's modules' commands
        of one period); SchemaError if any is not a command."""
        return [cls._command(payload, module_id, start) for module_id, start in
                _link_records(cls.NAME, payload, _COMMAND_KIND, _COMMAND_BODY)]

    @classmethod
    def _command(cls, raw: bytes, module_id: str, start: int) -> Self:
        seq, frame_seq, current, brake, stamp = _COMMAND_BODY.unpack_from(raw, start)
        if not -1e4 <= current <= 1e4:
            raise SchemaError(cls.NAME, "current", f"must be a finite current within 1e4 A, "
                              f"got {current}")
        return cls(module_id, seq, current, brake, stamp, frame_seq)


LINK_MESSAGES: tuple[type[Message], ...] = (SensorFrame, ActuatorCommand)
"""The sim link's messages: fixed binary datagrams on a hardware bus, not msgpack maps."""


@dataclass(frozen=True, slots=True)
class SimLink(Message):
    """Where the sim takes its modules' actuator commands and sends their sensor frames: a UDP
    endpoint (``udp/HOST:PORT``), the simulated hardware bus (the sim answers it on
    ``co3mandr/R/sim/link``)."""

    NAME: ClassVar[str] = "SimLink"
    endpoint: str = spec(text(256))


CLOCKS = ("wall", "sim")
"""What a rig's processes step on: the wall clock (the default: an operator expects real
time), or the sim's time, which the sim advances in lockstep with its modules and
coordinator (``--clock sim``: a simulated rig that is right however slow the machine)."""


def checked_clock(clock: str) -> str:
    """``clock`` if it is one of :data:`CLOCKS`; ValueError saying which are, otherwise."""
    if clock not in CLOCKS:
        raise ValueError(f"clock must be one of {', '.join(CLOCKS)}, got {clock!r}")
    return clock


LOCKSTEP_WAIT = 0.25
"""s of wall clock the sim on its own clock waits for a module's command or the
coordinator's cycle before it steps without it (a process that stopped answering; its
watchdogs then act as on the wall clock)."""


@dataclass(frozen=True, slots=True)
class SimClock(Message):
    """The sim's time (``co3mandr/R/sim/clock``): on the sim clock, one tick per QP period of
    simulated time, which the coordinator cycles on and answers with a CoordinatorCycle; on
    the wall clock, ten a second, for the real-time factor. ``realtime_factor``: simulated
    seconds per wall second over about the last second."""

    NAME: ClassVar[str] = "SimClock"
    seq: int = spec(SEQ)
    t: float = spec(f64(0.0))  # simulated time, s
    realtime_factor: float = spec(f64(0.0))
    lockstep: bool = spec(boolean, default=False)  # the rig steps on this clock
    stamp: float = spec(STAMP, default=0.0)  # wall-clock time of the tick


@dataclass(frozen=True, slots=True)
class CoordinatorCycle(Message):
    """A coordinator on the sim's clock has cycled for the tick of time ``t`` and put its
    setpoints (``co3mandr/R/coordinator/cycle``): the sim steps on once it is in."""

    NAME: ClassVar[str] = "CoordinatorCycle"
    epoch: int = spec(SEQ)
    t: float = spec(f64(0.0))


@dataclass(frozen=True, slots=True)
class SimPose(Message):
    """The simulated payload's true pose (the motion-capture source in simulation)."""

    NAME: ClassVar[str] = "SimPose"
    seq: int = spec(SEQ)
    t: float = spec(f64(0.0))
    position: tuple[float, float, float] = spec(VEC3)
    quaternion: tuple[float, float, float, float] = spec(vector(4, unit=True))
    velocity: tuple[float, float, float] = spec(VEC3)
    angular_velocity: tuple[float, float, float] = spec(VEC3)
    tensions: tuple[float, ...] = spec(vector(max_len=MAX_MEMBERS), default=())  # true, N,
    # one per module of the rig file, in its order


@dataclass(frozen=True, slots=True)
class SimDisturbance(Message):
    """An external wrench on the simulated payload (an operator's push), held until replaced."""

    NAME: ClassVar[str] = "SimDisturbance"
    wrench: tuple[float, ...] = spec(VEC6)


class FaultKind(StrEnum):
    """A fault the sim can inject into one module: into the world (the first six and
    ``anchor-shift``), or into the module's emulated CAN bus and drive (``can-*``,
    ``drive-fault``; a module without an emulated drive refuses them)."""

    CUT_CABLE = "cut-cable"
    DROP_SENSOR = "drop-sensor"
    STICK_MOTOR = "stick-motor"
    FREEZE_SENSORS = "freeze-sensors"
    STICK_LOAD_CELL = "stick-load-cell"  # its load cell reads what it read then (issue 34)
    DRIFT_LOAD_CELL = "drift-load-cell"  # its load cell runs off at ``rate`` N/s
    CAN_SILENT = "can-silent"  # the drive hears and answers nothing (its CAN cable pulled)
    CAN_LATE = "can-late"  # the drive's replies arrive late (CAN_LATE_S)
    CAN_FOREIGN = "can-foreign"  # a node of another id talks on the bus
    CAN_GARBAGE = "can-garbage"  # frames the protocol cannot read
    CAN_ERROR_FRAMES = "can-error-frames"  # CAN error frames (a noisy bus)
    CAN_BUS_OFF = "can-bus-off"  # the module's bus goes bus-off (every node on it)
    DRIVE_FAULT = "drive-fault"  # the drive faults (ODrive: DRV_FAULT; MIT: it leaves motor mode)
    ANCHOR_SHIFT = "anchor-shift"  # the module's base slides by offset and tips by tilt


CAN_LATE_S = 0.005  # how late a drive's replies come under FaultKind.CAN_LATE


@dataclass(frozen=True, slots=True)
class SimFault(Message):
    """A fault injected into the simulated world (``co3mandr/R/sim/fault``): ``on`` False
    clears it (a cut cable stays cut)."""

    NAME: ClassVar[str] = "SimFault"
    module: str = spec(ident)
    fault: FaultKind = spec(choice(FaultKind))
    on: bool = spec(boolean, default=True)
    # anchor-shift: the slide (m, world), the tip (roll, pitch, rad), at once or over ``over`` s
    offset: tuple[float, ...] = spec(vector(3, lo=-1.0, hi=1.0), default=(0.0, 0.0, 0.0))
    tilt: tuple[float, ...] = spec(vector(2, lo=-0.2, hi=0.2), default=(0.0, 0.0))
    over: float = spec(f64(0.0, 3600.0), default=0.0)
    rate: float = spec(f64(-1e4, 1e4), default=0.0)  # drift-load-cell: N/s (0: none)
