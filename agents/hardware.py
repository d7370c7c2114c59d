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




@dataclass(frozen=True, slots=True)
class Health:
    """How a module's hardware is (ros2_control's hardware ``error`` and its state): for the
    bring-up tools and the loop's faults."""

    armed: bool  # its drive follows the loop's commands
    problem: str = ""  # why it is not armed, or what it reports wrong ("" when well)
    detail: str = ""  # what it is, in a few words (its protocol, node id, bus)


class Hardware(Protocol):
    """What the agent needs of its module's hardware: its lifecycle (``open``, ``arm``,
    ``disarm``, ``close``: ros2_control's configure, activate, deactivate, cleanup), one
    period's ``read`` and ``write``, and its ``health``. :class:`Basic` gives the lifecycle
    and health of hardware with nothing to arm."""

    name: str

    def open(self) -> None:
        """Connect (called once, before the first ``read``)."""

    def arm(self) -> None:
        """Let the drive follow commands (at once, or on a thread of the backend's own once
        its bus is up: :meth:`health` says when it is armed, or why not). Never blocks."""

    def read(self, timeout: float) -> Frame | None:
        """The next frame, or None when none came within ``timeout`` s."""

    def write(self, command: Command) -> None:
        """Apply one period's command (never blocks)."""

    def health(self) -> Health:
        """Whether the drive is armed, and any problem it has."""

    def disarm(self) -> None:
        """Stop following commands, the drive braked (its drum held)."""

    def close(self) -> None:
        """Release the hardware (after the last ``write``; disarmed first if armed)."""


class Basic:
    """The lifecycle of hardware with nothing to arm (the sim's, a test's): armed from
    ``arm`` until ``disarm``; a backend overrides what it has."""

    name = "basic"
    _armed = False

    def arm(self) -> None:
        """Armed at once."""
        self._armed = True

    def disarm(self) -> None:
        """Disarmed at once."""
        self._armed = False

    def health(self) -> Health:
        """Armed from ``arm`` until ``disarm``, with no problem."""
        return Health(self._armed, "", self.name)


class ComputerPort(Basic):
    """A module's hardware inside a module computer's :class:`SharedHardware`: the
    computer's loop opens, reads, writes and closes it for all its modules (``cycle``, named
    in the errors), so the port does none of that itself."""

    cycle = "SharedHardware.cycle"  # the computer's method that reads and writes instead
    module_id: str

    def open(self) -> None:
        """Nothing: the computer opens its modules' hardware."""

    def read(self, timeout: float) -> Frame | None:
        """Not on a port: the computer's loop reads every module's frames in one pass."""
        raise RuntimeError(f"module {self.module_id}: its frames are read by its module "
                           f"computer's loop ({self.cycle})")

    def write(self, command: Command) -> None:
        """Not on a port: the computer's loop sends every module's command."""
        raise RuntimeError(f"module {self.module_id}: its commands are sent by its module "
                           f"computer's loop ({self.cycle})")

    def close(self) -> None:
        """Nothing: the computer closes its modules' hardware."""


class SharedHardware(Protocol):
    """The hardware of a module computer's modules on one bus, read and written together by
    the computer's one tension loop in one call a period (moteus's ``Transport.cycle``; the
    sim's :class:`~agents.sim_hardware.SimBus`)."""

    module_ids: tuple[str, ...]

    def open(self) -> None:
        """Connect (once, before the first ``cycle``)."""

    def cycle(self, commands: Mapping[str, Command], timeout: float) -> Mapping[str, Frame]:
        """One period: send the modules' ``commands`` (by module: the answers to the last
        frames), then return their next frames, by module (those that came; none after
        ``timeout`` s)."""

    def port(self, module_id: str) -> Hardware:
        """One module's hardware on the bus, for its agent's lifecycle and health (its reads
        and writes go through :meth:`cycle`)."""

    def health(self) -> Health:
        """The bus's health (armed: its drives follow commands)."""

    def close(self) -> None:
        """Release the bus (after the last ``cycle``)."""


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
