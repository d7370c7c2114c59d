"""Hardware backends of a module: what the tension loop reads from and writes to. This module
is the whole of the plugin API a lab implements: :class:`Hardware` (the Protocol),
:class:`Frame` and :class:`Command` (what goes in and out each period), :class:`Options` (its
options, typed and checked once) and :class:`HardwareFactory` (its constructor's signature).

A backend is chosen by name from :data:`HARDWARE` (built in: ``sim``, ``mit-can``,
``odrive-can`` and their ``-emulated`` twins, and ``can-sensor``, the sensors alone; a lab's
own through the entry-point group ``co3mandr.hardware``). Its ``read`` paces the tension loop:
it blocks until the hardware's next frame (the hardware is the loop's clock) or a timeout;
``write`` applies one period's command. Both run on the module's tension-loop thread only
(ros2_control's ``read``/``write``; the core's ``step`` is the ``update`` between them): slow
exchanges (arming a drive, SDO reads) belong on a thread of the backend's own. A backend may
also have ``counts() -> Mapping[str, float]``, what it counted (a CAN driver's frames by kind,
its bus's load), which the module's stats query reports.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, TypeVar

from agents.backends import HARDWARE
from schemas.rig import ModuleSpec, Rig

if TYPE_CHECKING:
    from runtime.bridge import Bridge

T = TypeVar("T")


@dataclass(frozen=True, slots=True)
class Frame:
    """One reading of the module's hardware (the sim's SensorFrame or a drive's reply)."""

    load_cell: float  # N
    yaw: float  # rad, direction of the cable from its exit point
    pitch: float  # rad
    drum_angle: float  # rad; 0 = no cable paid out
    drum_speed: float  # rad/s
    current: float  # A
    t: float  # s, the hardware's own clock: the loop's time step comes from it
    fault: str = ""  # a fault the hardware reports (a drive's error, a silent bus)
    tilt: tuple[float, float] | None = None  # rad, the base's roll and pitch from its IMU


@dataclass(frozen=True, slots=True)
class Command:
    """What the module tells its drive for one period."""

    current: float
    brake: bool


class Options:
    """A backend's options (the rig file's ``hardware_options`` over the command line's), each
    read once with its type and default; a wrong type is a ValueError naming the module and
    the option."""

    def __init__(self, spec: ModuleSpec, options: Mapping[str, Any]) -> None:
        self.spec = spec
        self.options = options

    def get(self, name: str, kind: type[T], default: T) -> T:
        """Option ``name`` as a ``kind`` (an int is taken for a float), else ``default``."""
        value = self.options.get(name, default)
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, kind) or (isinstance(value, bool) and kind is not bool):
            raise ValueError(f"module {self.spec.id}: hardware option {name} must be a "
                             f"{kind.__name__}, got {value!r}")
        return value

    def choice(self, name: str, choices: tuple[str, ...], default: str) -> str:
        """Option ``name``, one of ``choices``."""
        value = self.get(name, str, default)
        if value not in choices:
            raise ValueError(f"module {self.spec.id}: hardware option {name} must be one of "
                             f"{', '.join(choices)}, got {value!r}")
        return value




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


class SharedHardware(Protocol):
    """The hardware of a module computer's modules on one bus, read and written together by
    the computer's one tension loop (the sim's :class:`~agents.sim_hardware.SimBus`)."""

    module_ids: tuple[str, ...]

    def open(self) -> None:
        """Connect (once, before the first ``read_all``)."""

    def read_all(self, timeout: float) -> Mapping[str, Frame]:
        """The modules' next frames, by module (those that came), or none after
        ``timeout`` s."""

    def flush(self) -> None:
        """Send the period's commands the modules' ports were given."""

    def port(self, module_id: str) -> Hardware:
        """One module's hardware on the bus: its ``write`` is queued until ``flush``."""

    def close(self) -> None:
        """Release the bus (after the last ``flush``)."""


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
