"""The ``sim`` hardware backend: a module's drive and sensors in the simulated world.

The world (``co3mandr sim``) is the module's hardware bus: a UDP endpoint on which it takes
ActuatorCommands and sends SensorFrames, as drives on a field bus would
(the rig's zenoh traffic stays what a real rig's would be). The endpoint comes from the
``link`` option (``udp/127.0.0.1:7500``) or, by default, from the sim's answer on
``co3mandr/R/sim/link``. Until frames flow the backend asks again and re-attaches every
``REATTACH`` s, so the agent and the sim may start in either order. The modules of one module
computer share one socket (:class:`SimBus`): the sim sends all their frames of a period in one
datagram, and the computer's one loop sends all their commands in one.
"""

from __future__ import annotations

import contextlib
import socket
import struct
import time
from collections.abc import Mapping, Sequence
from typing import Any

from agents.hardware import Basic, Command, ComputerPort, Frame, Health
from runtime.bridge import Bridge, Request
from runtime.session import parse_endpoint
from schemas import keys
from schemas.errors import SchemaError
from schemas.frames import tilt_from_gravity
from schemas.link import ActuatorCommand, SensorFrame, SimLink
from schemas.rig import ModuleSpec, Rig

REATTACH = 0.5  # s without a frame before asking the sim again
MAX_DATAGRAM = 65536


class SimBus:
    """One socket on the sim link for the modules of one process: a module's own, or a
    module computer's, its :class:`~agents.hardware.SharedHardware` (the sim then sends all
    their frames of a period in one datagram, and :meth:`cycle` sends all their commands in
    one)."""

    def __init__(self, rig: Rig, module_ids: Sequence[str], bridge: Bridge,
                 options: Mapping[str, Any]) -> None:
        self._rig, self._bridge = rig, bridge
        self.module_ids = tuple(module_ids)
        link = options.get("link")
        self._fixed: tuple[str, int] | None = None
        if link is not None:
            if not isinstance(link, str):
                raise ValueError(f"module {', '.join(module_ids)}: hardware option link must "
                                 f"be a string like udp/127.0.0.1:7500, got {link!r}")
            self._fixed = parse_endpoint(link)
        self._sim: tuple[str, int] | None = self._fixed
        self._sock: socket.socket | None = None
        self._request: Request | None = None
        self._last_frame = -1e9
        self._last_attach = -1e9
        self._seq = dict.fromkeys(self.module_ids, 0)
        self._frame_seq = dict.fromkeys(self.module_ids, 0)  # the last frame read of each
        self._pending: list[bytes] = []
        self._timeout = -1.0
        self._key = keys.sim_sensors(rig.name, self.module_ids[0])

    def open(self) -> None:
        """Bind the socket."""
        host = self._fixed[0] if self._fixed else "127.0.0.1"
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((host if host in ("127.0.0.1", "localhost") else "", 0))

    def _find_sim(self, now: float) -> None:
        if self._fixed is None:
            if self._request is not None:
                for payload in self._request.drain():
                    try:
                        self._sim = parse_endpoint(SimLink.decode(payload).endpoint)
                    except (SchemaError, ValueError) as exc:
                        self._bridge.count_invalid(keys.sim_link(self._rig.name), str(exc))
            if self._request is None or self._request.expired(now):
                self._request = self._bridge.request(keys.sim_link(self._rig.name))
        if self._sim is not None and now - self._last_attach >= REATTACH:
            self._last_attach = now
            self._send(b"".join(ActuatorCommand(id=m, seq=0, current=0.0, brake=True).encode()
                                for m in self.module_ids))

    def cycle(self, commands: Mapping[str, Command], timeout: float) -> dict[str, Frame]:
        """One period: send the modules' ``commands`` (the last frames' answers, in one
        datagram), then the next frames, by module (empty after ``timeout`` s)."""
        for module_id, command in commands.items():
            self.write(module_id, command)
        self.flush()
        return self.read_all(timeout)

    def read_all(self, timeout: float) -> dict[str, Frame]:
        """The frames of the next datagram, by module (empty after ``timeout`` s, or if the
        datagram was not frames of these modules: counted as invalid)."""
        assert self._sock is not None, "open() first"
        now = time.monotonic()
        if now - self._last_frame > REATTACH:
            self._find_sim(now)
        if timeout != self._timeout:
            # the kernel's receive timeout: one system call per datagram (Python's own
            # timeout polls first, which is two)
            micros = max(int(timeout * 1e6), 1)
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO,
                                  struct.pack("ll", micros // 1_000_000, micros % 1_000_000))
            self._timeout = timeout
        try:
            data = self._sock.recv(MAX_DATAGRAM)
        except (TimeoutError, BlockingIOError):
            return {}
        except OSError:  # e.g. the sim's port closed: try again at the next read
            return {}
        try:
            records = SensorFrame.unpack_all(data)
        except SchemaError as exc:
            self._bridge.count_invalid(self._key, str(exc))
            return {}
        frames = {}
        frame_seq = self._frame_seq
        for (module_id, seq, t, load_cell, yaw, pitch, drum_angle, drum_speed, current,
             ax, ay, az, _command_seq) in records:
            if module_id not in frame_seq:
                self._bridge.count_invalid(self._key, f"a frame of module {module_id!r}")
                continue
            frame_seq[module_id] = seq
            frames[module_id] = Frame(load_cell, yaw, pitch, drum_angle, drum_speed, current,
                                      t, tilt=tilt_from_gravity((ax, ay, az)))
        if frames:
            self._last_frame = now
        return frames

    def write(self, module_id: str, command: Command) -> None:
        """Queue a module's command to the sim's drive, stamped with the loop step's time and
        the frame it answers (sent by :meth:`flush`)."""
        self._seq[module_id] += 1
        self._pending.append(ActuatorCommand(
            id=module_id, seq=self._seq[module_id], current=command.current,
            brake=command.brake, stamp=time.time(),
            frame_seq=self._frame_seq[module_id]).encode())

    def flush(self) -> None:
        """Send the queued commands, in one datagram."""
        if self._pending:
            pending, self._pending = self._pending, []
            self._send(b"".join(pending))

    def _send(self, payload: bytes) -> None:
        if self._sock is None or self._sim is None:
            return
        # a full buffer or a sim that is gone: this period's commands are lost
        with contextlib.suppress(OSError):
            self._sock.sendto(payload, self._sim)

    def port(self, module_id: str) -> SimPort:
        """One module's hardware on this bus, for an agent of a module computer whose loop
        cycles the bus (:meth:`cycle`)."""
        if module_id not in self._seq:
            raise KeyError(f"module {module_id!r} is not on this sim bus "
                           f"({', '.join(self.module_ids)})")
        return SimPort(self, module_id)

    def health(self) -> Health:
        """Armed (the sim's drives follow commands once frames flow), or why not."""
        if self._sock is None:
            return Health(False, "not open", "sim link")
        if self._sim is None:
            return Health(False, "no sim found on the link yet", "sim link")
        return Health(True, "", f"sim link {self._sim[0]}:{self._sim[1]}")

    def close(self) -> None:
        """Close the socket."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None


class SimPort(ComputerPort):
    """A module's hardware on a module computer's :class:`SimBus`: the computer's loop
    cycles the bus for all its modules (and opens and closes it), so a port reads and
    writes nothing itself."""

    name = "sim"
    cycle = "SimBus.cycle"

    def __init__(self, bus: SimBus, module_id: str) -> None:
        self.bus, self.module_id = bus, module_id

    def health(self) -> Health:
        """The bus's."""
        return self.bus.health()


class SimHardware(Basic):
    """Frames from and commands to the simulated world, over its link (a module's own
    :class:`SimBus`). Its drive needs no arming: armed from :meth:`arm`."""

    name = "sim"

    def __init__(self, rig: Rig, spec: ModuleSpec, bridge: Bridge,
                 options: Mapping[str, Any]) -> None:
        self._id = spec.id
        self._bus = SimBus(rig, [spec.id], bridge, options)

    def open(self) -> None:
        """Bind this module's socket."""
        self._bus.open()

    def read(self, timeout: float) -> Frame | None:
        """The next SensorFrame of this module, or None after ``timeout`` s."""
        return self._bus.read_all(timeout).get(self._id)

    def write(self, command: Command) -> None:
        """Send the command to the sim's drive, stamped with the loop step's time and the
        frame it answers."""
        self._bus.write(self._id, command)
        self._bus.flush()

    def health(self) -> Health:
        """Armed from :meth:`arm` until :meth:`disarm`, once the sim is found."""
        bus = self._bus.health()
        return Health(self._armed and bus.armed, bus.problem, bus.detail)

    def close(self) -> None:
        """Close the socket."""
        self._bus.close()
