"""Hardware backends of a module, chosen by name from a registry.

A backend delivers the module's sensor frames (each one paces the tension loop: the hardware is
the loop's clock) and takes its actuator commands. Only ``sim`` exists now: the simulated
world's frames over zenoh. CAN drives register here under their own names.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol

from agents.core import Command, Frame
from schemas import keys
from schemas.bus import Bus
from schemas.messages import ActuatorCommand, SensorFrame
from schemas.rig import ModuleSpec, Rig

FrameHandler = Callable[[Frame], None]


class Hardware(Protocol):
    """What the agent needs of its module's hardware."""

    name: str

    def start(self, on_frame: FrameHandler) -> None:
        """Begin delivering frames to ``on_frame``, on the backend's own thread."""

    def send(self, command: Command) -> None:
        """Apply one period's command."""


class SimHardware:
    """The module's drive and sensors in the simulated world (``co3mandr sim``)."""

    name = "sim"

    def __init__(self, rig: Rig, spec: ModuleSpec, bus: Bus) -> None:
        self._rig, self._spec, self._bus = rig, spec, bus
        self._pub = bus.publisher(keys.sim_command(rig.name, spec.id))
        self._seq = 0

    def start(self, on_frame: FrameHandler) -> None:
        """Deliver the sim's SensorFrames for this module (on zenoh's thread)."""

        def handle(f: SensorFrame, _key: str) -> None:
            on_frame(Frame(f.load_cell, f.yaw, f.pitch, f.drum_angle, f.drum_speed, f.current,
                           f.t))

        self._bus.subscribe(keys.sim_sensors(self._rig.name, self._spec.id), SensorFrame, handle,
                            inline=True)

    def send(self, command: Command) -> None:
        """Publish the command to the sim's drive, stamped with the loop step's time."""
        self._seq += 1
        self._pub.put(ActuatorCommand(id=self._spec.id, seq=self._seq, current=command.current,
                                      brake=command.brake, stamp=time.time()))


HardwareFactory = Callable[[Rig, ModuleSpec, Bus], Hardware]
REGISTRY: dict[str, HardwareFactory] = {"sim": SimHardware}


def create(name: str, rig: Rig, spec: ModuleSpec, bus: Bus) -> Hardware:
    """The backend registered as ``name``; ValueError listing the known ones."""
    try:
        factory = REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown hardware backend {name!r} for module {spec.id}; "
                         f"known: {', '.join(sorted(REGISTRY))}") from None
    return factory(rig, spec, bus)
