"""The bus budget, pure: how many bits a module's frames take on its CAN bus each second, and
whether a bus carries its modules.

A classic CAN data frame of ``n`` data bytes takes, in the worst case of bit stuffing
(Davis, Burns, Bril, Lukkien, "Controller Area Network (CAN) schedulability analysis", Real-Time
Systems 35, 2007, eq. 2 with the 3-bit interframe space), ``g + 8 n + 13 + floor((g + 8 n -
1) / 4)`` bits, ``g`` = 34 with an 11-bit id, 54 with a 29-bit one: 135 bits for 8 bytes with a
standard id. A bus is refused over :data:`LOAD_MAX` of its bitrate.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

LOAD_MAX = 0.8
"""The largest fraction of a bus's bitrate its modules' frames may take."""


def frame_bits(data_bytes: int, extended: bool = False) -> int:
    """The worst-case bits of one classic CAN data frame (stuffing and interframe space in)."""
    g = 54 if extended else 34
    return g + 8 * data_bytes + 13 + (g + 8 * data_bytes - 1) // 4


@dataclass(frozen=True, slots=True)
class Traffic:
    """A module's frames on its bus: (what, data bytes, per second) for each kind."""

    module: str
    frames: tuple[tuple[str, int, float], ...]

    @property
    def bits_per_second(self) -> float:
        """Its worst-case bits each second."""
        return sum(frame_bits(n) * rate for _, n, rate in self.frames)


def module_traffic(module: str, protocol: str, options: Mapping[str, Any], loop_hz: float,
                   reply_bytes: int = 8) -> Traffic:
    """What a module of ``protocol`` ("mit" or "odrive") puts on its bus at ``loop_hz``: the
    drive's command and replies each period, and its sensor node's frames where its sensors
    are on the bus (hardware option ``sensors`` "can-sensor", the default; ``drum``
    "sensor" adds the Drum frame)."""
    frames: list[tuple[str, int, float]] = []
    if protocol == "mit":
        frames += [("MIT command", 8, loop_hz), ("MIT reply", reply_bytes, loop_hz)]
    else:
        estimates = loop_hz if options.get("drum", "sensor") == "drive" else 100.0
        frames += [("Set_Input_Torque", 8, loop_hz), ("Get_Encoder_Estimates", 8, estimates),
                   ("Get_Iq", 8, loop_hz), ("Heartbeat", 8, 10.0)]
    if options.get("sensors", "can-sensor") == "can-sensor":
        frames += [("Sample", 8, loop_hz), ("Imu", 8, 100.0), ("Status", 8, 10.0)]
        if options.get("drum", "sensor") == "sensor":
            frames.append(("Drum", 8, loop_hz))
    return Traffic(module, tuple(frames))


@dataclass(frozen=True, slots=True)
class BusLoad:
    """One bus's modules, bitrate and worst-case load (a fraction of the bitrate)."""

    name: str
    bitrate: int
    modules: tuple[Traffic, ...]

    @property
    def load(self) -> float:
        """The fraction of the bitrate its modules' frames take, worst case."""
        return sum(m.bits_per_second for m in self.modules) / self.bitrate

    def describe(self) -> str:
        """One line: the bus, its modules and its load."""
        return (f"bus {self.name} at {self.bitrate / 1e6:g} Mbit/s: "
                f"{', '.join(m.module for m in self.modules)} take {self.load:.0%} "
                f"({sum(m.bits_per_second for m in self.modules) / 1e3:.0f} kbit/s worst case)")


def over_budget(buses: Iterable[BusLoad]) -> list[BusLoad]:
    """The buses whose load is over :data:`LOAD_MAX`."""
    return [b for b in buses if b.load > LOAD_MAX]




def rig_buses(rig: Any) -> list[BusLoad]:
    """The CAN buses of a rig (a :class:`schemas.rig.Rig`): its CAN modules grouped by module
    computer, interface and channel (their hardware options), each with its traffic at the
    rig's tension-loop rate."""
    from schemas.backends import BUILT_IN
    from schemas.can.mit import DRIVE_MODELS

    grouped: dict[tuple[str, str, str], list[Traffic]] = {}
    bitrates: dict[tuple[str, str, str], int] = {}
    for m in rig.modules:
        found = BUILT_IN.get(m.hardware)
        if found is None or not found.drive:
            continue
        protocol = found.drive
        o = m.hardware_options
        interface = str(o.get("interface", found.interface))
        key = (m.computer or m.id, interface, str(o.get("channel", "can0")))
        model = DRIVE_MODELS.get(str(o.get("model", "ak80-9")))
        grouped.setdefault(key, []).append(module_traffic(
            m.id, protocol, o, rig.rates.tension, model.reply_bytes if model else 8))
        bitrates[key] = int(o.get("bitrate", 1_000_000))
    return [BusLoad(f"{channel} ({interface}) of {computer}", bitrates[key], tuple(traffic))
            for key, traffic in grouped.items() for computer, interface, channel in [key]]
