"""What each built-in hardware backend of a rig file can do: pure data, the one owner of it.

A rig file names a module's backend (``hardware = "mit-can"``); the agents' registry
(:data:`agents.backends.HARDWARE`) carries these abilities on its entries, and everything that
depends on them asks there (or here, where a pure reader of the rig file must: the CAN bus
budget). A lab's own backend says its abilities on its class (``ABILITIES``).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Abilities:
    """What a hardware backend can do."""

    sim_clock: bool = False
    """It steps on the sim's frames in lockstep (``--clock sim``): the sim, or a drive the sim
    emulates."""
    drive: str = ""
    """The CAN drive protocol it speaks (``mit``, ``odrive``), "" for none."""
    emulated: bool = False
    """Its drive is the sim's emulation, over a CAN bus carried on UDP (``co3mandr-udp``)."""
    shared_bus: bool = False
    """A module computer's modules share one of its buses, stepped in one loop
    (:class:`agents.hardware.SharedHardware`)."""

    @property
    def interface(self) -> str:
        """The python-can interface its CAN bus opens by default ("" without a drive)."""
        return "" if not self.drive else "co3mandr-udp" if self.emulated else "socketcan"


NONE = Abilities()
"""A backend that says nothing of itself: real hardware of its own, on the wall clock."""

BUILT_IN = {
    "sim": Abilities(sim_clock=True, shared_bus=True),
    "mit-can": Abilities(drive="mit"),
    "odrive-can": Abilities(drive="odrive"),
    "mit-can-emulated": Abilities(sim_clock=True, drive="mit", emulated=True),
    "odrive-can-emulated": Abilities(sim_clock=True, drive="odrive", emulated=True),
    "can-sensor": NONE,
}
"""The built-in backends' abilities, by the name a rig file gives."""
