"""co3mandr's sensor node on a module's CAN bus, pure: its frames, packed and read.

A sensor node is the small microcontroller board of a module that digitises its load cell
amplifier, its three 12-bit direction encoders (cable yaw, pulley roll, measurement-arm pitch),
its drum encoder (where it has one) and its IMU, as the paper's module has them. Its frames
(``co3mandr_sensor_node.dbc``, the contract a lab's firmware follows; docs/hardware.md) have the
arbitration id ``node_id << 5 | message``:

- ``Sample`` (1 kHz, paces the tension loop): Seq (8 bits), Tension (20 bits signed, 0.02 N;
  the lowest value: no reading), Yaw, Roll, Pitch (12-bit encoder counts of a turn);
- ``Drum`` (1 kHz, just before the Sample of the same Seq, where the node reads the drum):
  Seq, Count (32 bits signed, multi-turn encoder counts), Speed (24 bits signed, 0.001 rad/s);
- ``Imu`` (its own rate, 100 Hz): Seq, acceleration x, y, z (16 bits signed, 0.002 m/s^2);
- ``Status`` (10 Hz): Faults (:data:`FAULTS`), firmware version, the sample rate, samples lost;
- ``Time`` (optional, just before the Sample of the same Seq): Seq, Micros (56 bits), the node's
  sample clock in microseconds. A loop on the wall clock ignores it; the emulated node sends it
  on the sim's clock (``--clock sim``), where it carries the world's time and the loop steps on
  it, as on the ``sim`` backend's frames.

The packing here is plain integer arithmetic (the tension loop reads two frames a millisecond);
the tests check it against the DBC, read with cantools.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from functools import cache
from pathlib import Path
from typing import Any

NODE_BITS = 5
MAX_NODE = 0x3F
SENSOR_NODES = 32  # the sensor nodes' ids by default: 32 and up (the drives': 1 and up)
TENSION_STEP = 0.02  # N per count
TENSION_NONE = -(1 << 19)  # the Tension that says "no reading"
ENCODER_COUNTS = 4096  # the direction encoders' counts per turn (12 bits)
SPEED_STEP = 0.001  # rad/s per count
ACCEL_STEP = 0.002  # m/s^2 per count
FAULTS = {0x01: "load cell", 0x02: "yaw encoder", 0x04: "roll encoder", 0x08: "pitch encoder",
          0x10: "drum encoder", 0x20: "IMU"}
"""The Status frame's fault bits, by name."""


class Message(IntEnum):
    """The sensor node's message ids (the low five bits of the arbitration id)."""

    SAMPLE = 0x01
    DRUM = 0x02
    IMU = 0x03
    STATUS = 0x04
    TIME = 0x05


@dataclass(frozen=True, slots=True)
class Sample:
    """One period's direction encoders and tension: radians (yaw and roll in (-pi, pi],
    pitch likewise) and newtons (NaN: no reading)."""

    seq: int
    tension: float
    yaw: float
    roll: float
    pitch: float


@dataclass(frozen=True, slots=True)
class Drum:
    """The drum encoder's count (multi-turn) and the drum's speed (rad/s)."""

    seq: int
    count: int
    speed: float


@dataclass(frozen=True, slots=True)
class Imu:
    """The IMU's acceleration (m/s^2, the node's frame; gravity included)."""

    seq: int
    accel: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Status:
    """The node's fault bits, firmware version, sample rate (Hz) and samples lost."""

    faults: int
    firmware: tuple[int, int]
    rate: int
    lost: int

    def fault_names(self) -> list[str]:
        """The names of the faults set."""
        return [name for bit, name in FAULTS.items() if self.faults & bit]


@dataclass(frozen=True, slots=True)
class Time:
    """The node's sample clock (s) at the Sample of the same Seq."""

    seq: int
    t: float


Frame = Sample | Drum | Imu | Status | Time
MICROS_BITS = 56


def frame_id(node_id: int, message: Message) -> int:
    """The arbitration id of ``message`` from node ``node_id`` (0-63)."""
    if not 0 <= node_id <= MAX_NODE:
        raise ValueError(f"a sensor node's id is 0-63, got {node_id}")
    return (node_id << NODE_BITS) | message


def _signed(value: int, bits: int) -> int:
    return value - (1 << bits) if value & (1 << (bits - 1)) else value


def _clamp(x: int, bits: int) -> int:
    top = (1 << (bits - 1)) - 1
    return min(max(x, -top - 1), top)


def angle_to_counts(angle: float) -> int:
    """An angle (rad) as a 12-bit encoder's count of a turn."""
    return round(angle / (2.0 * math.pi) * ENCODER_COUNTS) % ENCODER_COUNTS


def counts_to_angle(counts: int) -> float:
    """A 12-bit encoder's count as an angle in (-pi, pi]."""
    a = counts * (2.0 * math.pi / ENCODER_COUNTS)
    return a - 2.0 * math.pi if a > math.pi else a


def pack_sample(seq: int, tension: float, yaw: float, roll: float, pitch: float) -> bytes:
    """A Sample's 8 bytes (tension NaN: no reading)."""
    if math.isnan(tension):
        t = TENSION_NONE
    else:  # a reading at the bottom of the range (or below) is not "none"
        t = max(_clamp(round(max(min(tension, 1e7), -1e7) / TENSION_STEP), 20),
                TENSION_NONE + 1)
    word = (seq & 0xFF) | (t & 0xFFFFF) << 8 | angle_to_counts(yaw) << 28 | \
        angle_to_counts(roll) << 40 | angle_to_counts(pitch) << 52
    return word.to_bytes(8, "little")


def pack_drum(seq: int, count: int, speed: float) -> bytes:
    """A Drum frame's 8 bytes."""
    word = (seq & 0xFF) | (_clamp(count, 32) & 0xFFFFFFFF) << 8 | \
        (_clamp(round(speed / SPEED_STEP), 24) & 0xFFFFFF) << 40
    return word.to_bytes(8, "little")


def pack_imu(seq: int, accel: tuple[float, float, float]) -> bytes:
    """An Imu frame's 8 bytes."""
    word = seq & 0xFF
    for k, a in enumerate(accel):
        word |= (_clamp(round(a / ACCEL_STEP), 16) & 0xFFFF) << (8 + 16 * k)
    return word.to_bytes(8, "little")


def pack_status(status: Status) -> bytes:
    """A Status frame's 8 bytes."""
    word = (status.faults & 0xFF) | (status.firmware[0] & 0xFF) << 8 | \
        (status.firmware[1] & 0xFF) << 16 | (status.rate & 0xFFFF) << 24 | \
        (status.lost & 0xFFFF) << 40
    return word.to_bytes(8, "little")


def pack_time(seq: int, t: float) -> bytes:
    """A Time frame's 8 bytes (``t`` in s, 0 or more, to the microsecond)."""
    micros = min(max(round(t * 1e6), 0), (1 << MICROS_BITS) - 1)
    return ((seq & 0xFF) | micros << 8).to_bytes(8, "little")


def decode(arbitration_id: int, data: bytes) -> tuple[int, Frame]:
    """``(node_id, frame)`` of a sensor node's frame; ValueError for an unknown message or a
    frame that is not 8 bytes."""
    node, raw = arbitration_id >> NODE_BITS, arbitration_id & ((1 << NODE_BITS) - 1)
    if len(data) != 8:
        raise ValueError(f"a sensor node's frame has 8 bytes, got {len(data)}")
    word = int.from_bytes(data, "little")
    seq = word & 0xFF
    if raw == Message.SAMPLE:
        t = _signed((word >> 8) & 0xFFFFF, 20)
        return node, Sample(seq, math.nan if t == TENSION_NONE else t * TENSION_STEP,
                            counts_to_angle((word >> 28) & 0xFFF),
                            counts_to_angle((word >> 40) & 0xFFF),
                            counts_to_angle((word >> 52) & 0xFFF))
    if raw == Message.DRUM:
        return node, Drum(seq, _signed((word >> 8) & 0xFFFFFFFF, 32),
                          _signed((word >> 40) & 0xFFFFFF, 24) * SPEED_STEP)
    if raw == Message.IMU:
        return node, Imu(seq, tuple(_signed((word >> (8 + 16 * k)) & 0xFFFF, 16) * ACCEL_STEP
                                    for k in range(3)))  # type: ignore[arg-type]
    if raw == Message.STATUS:
        return node, Status(word & 0xFF, ((word >> 8) & 0xFF, (word >> 16) & 0xFF),
                            (word >> 24) & 0xFFFF, (word >> 40) & 0xFFFF)
    if raw == Message.TIME:
        return node, Time(seq, (word >> 8) * 1e-6)
    raise ValueError(f"sensor node message 0x{raw:02x} is not one of co3mandr's")


@cache
def database() -> Any:
    """The sensor node's messages (a cantools database): what a lab's firmware, a monitor
    and the tests read."""
    import cantools

    return cantools.database.load_file(str(Path(__file__).with_name("co3mandr_sensor_node.dbc")))
