"""The hardware backends a module can run on, by name: the registry alone, light to import
(the CLI's help reads its names). What a backend is: :mod:`agents.hardware`; what each can do
(follow the sim's clock, emulate a drive, share a bus): its registry entry's
:class:`~schemas.backends.Abilities`."""

from __future__ import annotations

from runtime.registry import Registry
from schemas.backends import BUILT_IN, NONE, Abilities

HARDWARE = Registry("hardware backend", {
    "sim": "agents.sim_hardware:SimHardware",
    "mit-can": "agents.can.hardware:mit_can",
    "odrive-can": "agents.can.hardware:odrive_can",
    "mit-can-emulated": "agents.can.hardware:mit_can_emulated",
    "odrive-can-emulated": "agents.can.hardware:odrive_can_emulated",
    "can-sensor": "agents.can.sensors:CanSensors",
}, group="co3mandr.hardware", about=BUILT_IN, attribute="ABILITIES")
"""The hardware backends, by name: built in, and a lab's own through the entry-point group
``co3mandr.hardware`` (its abilities: its class's ``ABILITIES``, else none)."""


def abilities(name: str) -> Abilities:
    """What the backend ``name`` can do; ValueError naming the known backends for an unknown
    one."""
    found = HARDWARE.about(name, NONE)
    if not isinstance(found, Abilities):
        raise ValueError(f"hardware backend {name!r}: its ABILITIES is not an Abilities")
    return found


def backends_with(**wanted: bool) -> list[str]:
    """The known backends that have each ability given (``sim_clock=True``, ...)."""
    out = []
    for name in HARDWARE.names():
        try:
            found = abilities(name)
        except ValueError:  # a lab's backend that cannot be loaded here: not one of them
            continue
        if all(getattr(found, k) == v for k, v in wanted.items()):
            out.append(name)
    return out
