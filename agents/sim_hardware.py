"""The ``sim`` hardware backend: a module's drive and sensors in the simulated world.

The world (``co3mandr sim``) is the module's hardware bus: a UDP endpoint on which it takes
ActuatorCommands and sends SensorFrames, one datagram each, as a drive on a field bus would
(the rig's zenoh traffic stays what a real rig's would be). The endpoint comes from the
``link`` option (``udp/127.0.0.1:7500``) or, by default, from the sim's answer on
``co3mandr/R/sim/link``. Until frames flow the backend asks again and re-attaches every
``REATTACH`` s, so the agent and the sim may start in either order.
"""

from __future__ import annotations

import contextlib
import socket
import struct
import time
from collections.abc import Mapping
from typing import Any

from agents.hardware import Command, Frame
from runtime.bridge import Bridge, Request
from runtime.session import parse_endpoint
from schemas import keys
from schemas.errors import SchemaError
from schemas.frames import tilt_from_gravity
from schemas.messages import ActuatorCommand, SensorFrame, SimLink
from schemas.rig import ModuleSpec, Rig

REATTACH = 0.5  # s without a frame before asking the sim again
MAX_DATAGRAM = 65536


class SimHardware:
    """Frames from and commands to the simulated world, over its link."""

    name = "sim"

    def __init__(self, rig: Rig, spec: ModuleSpec, bridge: Bridge,
                 options: Mapping[str, Any]) -> None:
        self._rig, self._spec, self._bridge = rig, spec, bridge
        link = options.get("link")
        self._fixed: tuple[str, int] | None = None
        if link is not None:
            if not isinstance(link, str):
                raise ValueError(f"module {spec.id}: hardware option link must be a string "
                                 f"like udp/127.0.0.1:7500, got {link!r}")
            self._fixed = parse_endpoint(link)
        self._sim: tuple[str, int] | None = self._fixed
        self._sock: socket.socket | None = None
        self._request: Request | None = None
        self._last_frame = -1e9
        self._last_attach = -1e9
        self._seq = 0
        self._frame_seq = 0  # the last frame read
        self._timeout = -1.0
        self._key = keys.sim_sensors(rig.name, spec.id)

    def open(self) -> None:
        """Bind this module's socket and find the sim."""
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
            self._send(ActuatorCommand(id=self._spec.id, seq=0, current=0.0, brake=True))

    def read(self, timeout: float) -> Frame | None:
        """The next SensorFrame of this module, or None after ``timeout`` s."""
        assert self._sock is not None, "open() first"
        now = time.monotonic()
        if now - self._last_frame > REATTACH:
            self._find_sim(now)
        if timeout != self._timeout:
            # the kernel's receive timeout: one system call per frame (Python's own timeout
            # polls first, which is two)
            micros = max(int(timeout * 1e6), 1)
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO,
                                  struct.pack("ll", micros // 1_000_000, micros % 1_000_000))
            self._timeout = timeout
        try:
            data = self._sock.recv(MAX_DATAGRAM)
        except (TimeoutError, BlockingIOError):
            return None
        except OSError:  # e.g. the sim's port closed: try again at the next read
            return None
        try:
            (module_id, seq, t, load_cell, yaw, pitch, drum_angle, drum_speed, current,
             ax, ay, az, _command_seq) = SensorFrame.unpack(data)
        except SchemaError as exc:
            self._bridge.count_invalid(self._key, str(exc))
            return None
        if module_id != self._spec.id:
            self._bridge.count_invalid(self._key, f"a frame of module {module_id!r}")
            return None
        self._last_frame = now
        self._frame_seq = seq
        return Frame(load_cell, yaw, pitch, drum_angle, drum_speed, current, t,
                     tilt=tilt_from_gravity((ax, ay, az)))

    def write(self, command: Command) -> None:
        """Send the command to the sim's drive, stamped with the loop step's time and the
        frame it answers."""
        self._seq += 1
        self._send(ActuatorCommand(id=self._spec.id, seq=self._seq, current=command.current,
                                   brake=command.brake, stamp=time.time(),
                                   frame_seq=self._frame_seq))

    def _send(self, command: ActuatorCommand) -> None:
        if self._sock is None or self._sim is None:
            return
        # a full buffer or a sim that is gone: this period's command is lost
        with contextlib.suppress(OSError):
            self._sock.sendto(command.encode(), self._sim)

    def close(self) -> None:
        """Close the socket."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None
