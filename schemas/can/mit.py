"""The MIT motor protocol (mini cheetah actuators, CubeMars AK series and others), pure.

A command is 8 bytes: position (16 bits), velocity (12), kp (12), kd (12) and feed-forward
torque (12), each a linear map of the drive's configured range onto its unsigned bits, big
endian, packed without gaps, sent on the drive's node id. A reply starts with the drive's id,
position (16), velocity (12) and torque (12), six bytes, sent on the host's ("master") id; the
drives add to it what they have: Ben Katz's motorcontrol firmware (``Core/Src/can.c``
``pack_reply``, since 2023) a seventh byte, the bus voltage over 0-40 V; the CubeMars AK series
an eighth, byte 6 the temperature (degrees C) and byte 7 an error code (:data:`AK_ERRORS`, as
``neurobionics/TMotorCANControl`` ``mit_can.py`` reads them). Three special 8-byte frames enter
and exit motor mode and set the zero. Tension control sends kp = kd = 0 and the torque only.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

ENTER = bytes([0xFF] * 7 + [0xFC])
EXIT = bytes([0xFF] * 7 + [0xFD])
ZERO = bytes([0xFF] * 7 + [0xFE])


@dataclass(frozen=True, slots=True)
class MitRanges:
    """The ranges a drive model maps onto its bits: position (rad), velocity (rad/s), kp
    (N m/rad), kd (N m s/rad), torque (N m); position, velocity and torque are symmetric."""

    p_max: float
    v_max: float
    kp_max: float
    kd_max: float
    t_max: float


@dataclass(frozen=True, slots=True)
class DriveModel:
    """A drive model's ranges, the length of its replies (6, 7 or 8 bytes) and where the
    figures come from (a repository, its file and commit, or a manual)."""

    ranges: MitRanges
    reply_bytes: int
    source: str


_TMOTOR = "neurobionics/TMotorCANControl src/TMotorCANControl/mit_can.py MIT_Params @bb8d071"
DRIVE_MODELS: dict[str, DriveModel] = {
    # motorcontrol's defaults (Core/Inc/can.h, commented there: they are set in the drive's
    # flash; the torque range is I_MAX*KT*GR, 18 N m for the mini cheetah actuator)
    "mini-cheetah": DriveModel(MitRanges(12.5, 65.0, 500.0, 5.0, 18.0), 7,
                               "bgkatz/motorcontrol Core/Inc/can.h @3586419"),
    "ak80-9": DriveModel(MitRanges(12.5, 50.0, 500.0, 5.0, 18.0), 8, _TMOTOR),
    "ak80-6": DriveModel(MitRanges(12.5, 76.0, 500.0, 5.0, 12.0), 8, _TMOTOR),
    "ak80-64": DriveModel(MitRanges(12.5, 8.0, 500.0, 5.0, 144.0), 8, _TMOTOR),
    # AK70-10 and AK60-6: CubeMars' manuals of older firmware give 24 N m and 45 rad/s; a drive
    # configured so needs t_max / v_max in its rig file
    "ak70-10": DriveModel(MitRanges(12.5, 50.0, 500.0, 5.0, 25.0), 8, _TMOTOR),
    "ak10-9": DriveModel(MitRanges(12.5, 50.0, 500.0, 5.0, 65.0), 8, _TMOTOR),
    "ak60-6": DriveModel(MitRanges(12.5, 50.0, 500.0, 5.0, 15.0), 8, _TMOTOR),
}
"""The drive models a rig file may name (hardware option ``model``), each with its source."""

AK_ERRORS = {  # the AK series' error code, byte 7 of its reply (TMotorCANControl's ERROR_CODES)
    1: "over temperature", 2: "over current", 3: "over voltage", 4: "under voltage",
    5: "encoder fault", 6: "phase current unbalance",
}
VB_MAX = 40.0  # V: motorcontrol's bus voltage range in its reply (VB_MIN 0, 8 bits)


def error_name(code: int) -> str:
    """An AK drive's error code by name (unknown codes as a number)."""
    return AK_ERRORS.get(code, f"error code {code}")


def ranges_of(options: Mapping[str, Any]) -> MitRanges:
    """A drive's ranges from a module's hardware options: its ``model`` (default ak80-9),
    with any of ``p_max``, ``v_max``, ``kp_max``, ``kd_max``, ``t_max`` given instead
    (a drive configured otherwise); ValueError naming an unknown model or a bad value."""
    model = options.get("model", "ak80-9")
    if model not in DRIVE_MODELS:
        raise ValueError(f"unknown MIT drive model {model!r}; known: {', '.join(DRIVE_MODELS)} "
                         "(or give p_max, v_max, kp_max, kd_max, t_max)")
    base = DRIVE_MODELS[model].ranges
    values = []
    for name in ("p_max", "v_max", "kp_max", "kd_max", "t_max"):
        value = options.get(name, getattr(base, name))
        if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
            raise ValueError(f"hardware option {name} must be a number > 0, got {value!r}")
        values.append(float(value))
    return MitRanges(*values)


@dataclass(frozen=True, slots=True)
class MitCommand:
    """One MIT command (SI units at the motor shaft)."""

    position: float = 0.0
    velocity: float = 0.0
    kp: float = 0.0
    kd: float = 0.0
    torque: float = 0.0


@dataclass(frozen=True, slots=True)
class MitReply:
    """A drive's reply: its id, shaft position, velocity and torque; and where the drive sends
    them, its bus voltage (V, 7 bytes), temperature (degrees C) and error code (8 bytes)."""

    node_id: int
    position: float
    velocity: float
    torque: float
    bus_voltage: float | None = None
    temperature: float | None = None
    error: int | None = None


def to_uint(x: float, lo: float, hi: float, bits: int) -> tuple[int, bool]:
    """``x`` in ``[lo, hi]`` as an unsigned ``bits``-bit integer, and whether it was clamped
    (outside the range, or not a number)."""
    clamped = not lo <= x <= hi
    if x != x:  # NaN
        x = 0.0 if lo <= 0.0 <= hi else lo
    x = min(max(x, lo), hi)
    top = (1 << bits) - 1
    return round((x - lo) * top / (hi - lo)), clamped


def to_float(u: int, lo: float, hi: float, bits: int) -> float:
    """The inverse of :func:`to_uint`."""
    return lo + u * (hi - lo) / ((1 << bits) - 1)


def pack_command(c: MitCommand, r: MitRanges) -> tuple[bytes, int]:
    """The 8-byte frame of a command, and how many of its fields were clamped."""
    p, cp = to_uint(c.position, -r.p_max, r.p_max, 16)
    v, cv = to_uint(c.velocity, -r.v_max, r.v_max, 12)
    kp, ckp = to_uint(c.kp, 0.0, r.kp_max, 12)
    kd, ckd = to_uint(c.kd, 0.0, r.kd_max, 12)
    t, ct = to_uint(c.torque, -r.t_max, r.t_max, 12)
    data = bytes([p >> 8, p & 0xFF, v >> 4, ((v & 0xF) << 4) | (kp >> 8), kp & 0xFF,
                  kd >> 4, ((kd & 0xF) << 4) | (t >> 8), t & 0xFF])
    return data, sum((cp, cv, ckp, ckd, ct))


def unpack_command(data: bytes, r: MitRanges) -> MitCommand:
    """A command from its 8 bytes (what the drive does with it); ValueError if it is not 8."""
    if len(data) != 8:
        raise ValueError(f"an MIT command has 8 bytes, got {len(data)}")
    p = (data[0] << 8) | data[1]
    v = (data[2] << 4) | (data[3] >> 4)
    kp = ((data[3] & 0xF) << 8) | data[4]
    kd = (data[5] << 4) | (data[6] >> 4)
    t = ((data[6] & 0xF) << 8) | data[7]
    return MitCommand(to_float(p, -r.p_max, r.p_max, 16), to_float(v, -r.v_max, r.v_max, 12),
                      to_float(kp, 0.0, r.kp_max, 12), to_float(kd, 0.0, r.kd_max, 12),
                      to_float(t, -r.t_max, r.t_max, 12))


def pack_reply(reply: MitReply, r: MitRanges, length: int = 6) -> tuple[bytes, int]:
    """The reply frame of ``length`` bytes (6, 7 or 8: the drive's side), and how many fields
    were clamped; a 7-byte reply carries ``bus_voltage``, an 8-byte one ``temperature`` and
    ``error`` (0 where they are None)."""
    if length not in REPLY_LENGTHS:
        raise ValueError(f"an MIT reply has 6, 7 or 8 bytes, not {length}")
    p, cp = to_uint(reply.position, -r.p_max, r.p_max, 16)
    v, cv = to_uint(reply.velocity, -r.v_max, r.v_max, 12)
    t, ct = to_uint(reply.torque, -r.t_max, r.t_max, 12)
    data = bytes([reply.node_id & 0xFF, p >> 8, p & 0xFF, v >> 4, ((v & 0xF) << 4) | (t >> 8),
                  t & 0xFF])
    if length == 7:
        data += bytes([to_uint(reply.bus_voltage or 0.0, 0.0, VB_MAX, 8)[0]])
    elif length == 8:
        temperature = min(max(round(reply.temperature or 0.0), 0), 255)
        data += bytes([temperature, (reply.error or 0) & 0xFF])
    return data, cp + cv + ct


REPLY_LENGTHS = (6, 7, 8)


def unpack_reply(data: bytes, r: MitRanges) -> MitReply:
    """A reply from its 6, 7 or 8 bytes; ValueError for any other length."""
    if len(data) not in REPLY_LENGTHS:
        raise ValueError(f"an MIT reply has 6, 7 or 8 bytes, got {len(data)}")
    p = (data[1] << 8) | data[2]
    v = (data[3] << 4) | (data[4] >> 4)
    t = ((data[4] & 0xF) << 8) | data[5]
    voltage = to_float(data[6], 0.0, VB_MAX, 8) if len(data) == 7 else None
    temperature, error = (float(data[6]), data[7]) if len(data) == 8 else (None, None)
    return MitReply(data[0], to_float(p, -r.p_max, r.p_max, 16),
                    to_float(v, -r.v_max, r.v_max, 12), to_float(t, -r.t_max, r.t_max, 12),
                    voltage, temperature, error)
