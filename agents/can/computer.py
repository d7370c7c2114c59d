"""A CAN module computer's modules in one tension loop (issue 33): the shared bus's
:class:`~agents.hardware.SharedHardware` ``cycle`` on python-can.

Each module keeps its own :class:`~agents.can.hardware.CanHardware` (its driver, its sensor
node's reader, its arming), all on the process's :class:`~agents.can.bus.SharedBus` of their
channels (their sensor nodes too: a module whose sensors are read otherwise, the sim's frames
beside a real drive, keeps a loop of its own, :func:`agents.service.shared_hardware`), so the
frames on the bus and its budget are what they were with a loop thread per module. What
changes is who reads: one thread, once a period, sends every module's command, then reads the
bus for all of them (:meth:`CanComputer.cycle`) and steps each module on its frame, as the sim
link's computer does (:class:`~agents.sim_hardware.SimBus`). Its modules' sensor nodes need
not send in step: a pass waits for the first Sample, then :data:`STRAGGLE` of a period for the
others; a module whose Sample is later is stepped at the next pass, and one that sends none (a
cut bus, a dead node) costs the others that alone (its own frame watchdog, in its agent, says
when it is gone).
"""

from __future__ import annotations

import time
from collections.abc import Mapping

from agents.can.bus import SharedBus
from agents.can.hardware import CanHardware
from agents.hardware import Command, ComputerPort, Frame, Health

STRAGGLE = 0.5  # of a tension-loop period: how long a pass waits for the later modules' Samples
PASSES = 10_000  # a bound on one cycle's waits (each waits for a frame or its deadline)


class CanComputer:
    """The modules of one module computer, each on its CAN drive and sensor node, cycled in
    one pass of one thread (``modules``: each one's hardware, by module; ``rate``: the tension
    loop's, Hz)."""

    def __init__(self, modules: Mapping[str, CanHardware], rate: float) -> None:
        if not modules:
            raise ValueError("a CAN module computer needs at least one module")
        self.modules = dict(modules)
        self.module_ids = tuple(self.modules)
        self.straggle = STRAGGLE / rate
        self._buses: list[SharedBus] = []

    def open(self) -> None:
        """Open every module's hardware (they join their channels' shared buses)."""
        for hardware in self.modules.values():
            hardware.open()
        buses: dict[int, SharedBus] = {}
        for hardware in self.modules.values():
            for bus in (hardware.shared, getattr(hardware.sensors, "shared", None)):
                if isinstance(bus, SharedBus):
                    buses[id(bus)] = bus
        self._buses = list(buses.values())

    def cycle(self, commands: Mapping[str, Command], timeout: float) -> dict[str, Frame]:
        """One period: each module's command to its drive, then the modules' next frames (by
        module: those whose Sample came by the first one's arrival and :attr:`straggle` after
        it; none after ``timeout`` s without any)."""
        modules = self.modules
        for module_id, command in commands.items():
            modules[module_id].write(command)
        frames: dict[str, Frame] = {}
        waiting = list(modules.items())
        deadline = time.monotonic() + timeout
        for _ in range(PASSES):
            for module_id, hardware in waiting:
                frame = hardware.read(0.0)  # what its port holds, and what the bus has now
                if frame is not None:
                    frames[module_id] = frame
            waiting = [(m, h) for m, h in waiting if m not in frames]
            now = time.monotonic()
            if not waiting or now >= deadline:
                break
            if frames and deadline - now > self.straggle:
                deadline = now + self.straggle  # the first came: the others have a moment
            self._wait(deadline - now)
        return frames

    def _wait(self, timeout: float) -> None:
        """Until a frame is on one of the buses, or ``timeout`` s (several buses take turns,
        a tenth of a millisecond each)."""
        buses = self._buses
        if len(buses) == 1:
            buses[0].poll(timeout)
            return
        end = time.monotonic() + timeout
        for _ in range(PASSES):
            for bus in buses:
                if bus.poll(min(1e-4, max(end - time.monotonic(), 0.0))):
                    return
            if time.monotonic() >= end:
                return

    def port(self, module_id: str) -> CanComputerPort:
        """One module's hardware, for its agent's lifecycle (arming, health, counts); its
        reads and writes are this computer's :meth:`cycle`."""
        if module_id not in self.modules:
            raise KeyError(f"module {module_id!r} is not on this CAN computer "
                           f"({', '.join(self.module_ids)})")
        return CanComputerPort(self.modules[module_id], module_id)

    def health(self) -> Health:
        """Armed when every module's drive is; else the first problem."""
        healths = [h.health() for h in self.modules.values()]
        problems = [h.problem for h in healths if h.problem]
        return Health(all(h.armed for h in healths), problems[0] if problems else "",
                      f"{len(healths)} CAN modules in one loop")

    def close(self) -> None:
        """Disarm every drive and leave the buses (the last module out shuts each down)."""
        for hardware in self.modules.values():
            hardware.close()


class CanComputerPort(ComputerPort):
    """A module's CAN hardware inside a :class:`CanComputer`: armed, watched and counted as
    its own, read and written by the computer's loop alone (the computer opens and closes
    it)."""

    cycle = "CanComputer.cycle"

    def __init__(self, hardware: CanHardware, module_id: str) -> None:
        self.hardware, self.module_id = hardware, module_id
        self.name = hardware.name

    def arm(self) -> None:
        """Let its drive be armed (:meth:`CanHardware.arm`)."""
        self.hardware.arm()

    def disarm(self) -> None:
        """Stop its drive (:meth:`CanHardware.disarm`)."""
        self.hardware.disarm()

    def health(self) -> Health:
        """Its drive's."""
        return self.hardware.health()

    def counts(self) -> dict[str, float]:
        """Its driver's, sensors' and bus's counts (:meth:`CanHardware.counts`)."""
        return self.hardware.counts()
