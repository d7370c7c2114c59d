"""Hardware backends of a module: what the tension loop reads from and writes to.

A backend is chosen by name from :data:`HARDWARE` (built in: ``sim``, ``mit-can``,
``odrive-can`` and their ``-emulated`` twins; a lab's own through the entry-point group
``co3mandr.hardware``). Its ``read`` paces the tension loop: it blocks until
the hardware's next frame (the hardware is the loop's clock) or a timeout; ``write`` applies
one period's command. Both run on the module's tension-loop thread only (ros2_control's
``read``/``write``; the core's ``step`` is the ``update`` between them). A backend may also
have ``counts() -> Mapping[str, float]``, what it counted (a CAN driver's frames by kind),
which the module's stats query reports.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

from agents.backends import HARDWARE
from agents.core import Command, Frame
from runtime.bridge import Bridge
from schemas.rig import ModuleSpec, Rig


class Hardware(Protocol):
    """What the agent needs of its module's hardware."""

    name: str

    def open(self) -> None:
        """Connect (called once, before the first ``read``)."""

    def read(self, timeout: float) -> Frame | None:
        """The next frame, or None when none came within ``timeout`` s."""

    def write(self, command: Command) -> None:
        """Apply one period's command (never blocks)."""

    def close(self) -> None:
        """Release the hardware (after the last ``write``)."""


class HardwareFactory(Protocol):
    """A backend's constructor: the rig, the module, the process's bridge and the module's
    ``hardware_options`` (from the rig file, overridden by the command line)."""

    def __call__(self, rig: Rig, spec: ModuleSpec, bridge: Bridge,
                 options: Mapping[str, Any]) -> Hardware: ...


def create(name: str, rig: Rig, spec: ModuleSpec, bridge: Bridge,
           options: Mapping[str, Any] | None = None) -> Hardware:
    """The backend registered as ``name`` for a module; ValueError naming the module and the
    known backends if there is none."""
    try:
        factory: HardwareFactory = HARDWARE.get(name)
    except ValueError as exc:
        raise ValueError(f"module {spec.id}: {exc}") from None
    merged = {**spec.hardware_options, **(options or {})}
    return factory(rig, spec, bridge, merged)
