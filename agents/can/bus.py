"""One CAN bus per channel in a module-computer process, shared by its modules.

USB adapters (PCAN, slcan, gs_usb) open a channel once; the modules of one module computer on
one channel therefore share one python-can bus. :func:`open_shared` opens it on first use; each
frame goes to the :class:`Port` that claims it: a sensor node's frames to that node's port
alone, a drive's replies to its driver's port alone (issue 33: eight drives on a bus each
read and discarded the seven others' replies), and every frame nobody claims (a stranger's,
garbage, error frames) to each drive's port, as each node on a bus sees them. A port is what
a driver takes for its bus: ``send`` and ``recv``. There is no receive thread: a port that has
nothing waiting reads the bus for every port (one reader at a time), so a process with one
module reads its bus on its tension-loop thread and pays no thread hand-over per frame
(python-can's Notifier cost the agent a third more CPU per step). The bus counts the bits it
carries (:mod:`schemas.can.budget`), its load beside the bitrate.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import can

from runtime.can_udp import bus_off_after
from schemas.can.budget import frame_bits

_OPEN: dict[tuple[str, str], SharedBus] = {}
_OPEN_LOCK = threading.Lock()


class Port:
    """One user's end of a shared bus: the frames its claim takes (and with ``strays``, or
    without a claim, every frame no claim takes), and sending on the bus."""

    def __init__(self, shared: SharedBus, claim: Callable[[can.Message], bool] | None,
                 size: int = 4096, strays: bool = False) -> None:
        self.shared = shared
        self.claim = claim
        self.strays = strays  # it also gets the frames nobody claims
        self._frames: deque[can.Message] = deque(maxlen=size)
        self._ready = threading.Condition()
        self.channel_info = shared.bus.channel_info

    def put(self, msg: can.Message) -> None:
        """A frame for this port (from the port that read the bus)."""
        with self._ready:
            self._frames.append(msg)
            self._ready.notify()

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next frame, waiting up to ``timeout`` s (None: for ever); CanError if the bus
        failed."""
        return self.shared.receive(self, math.inf if timeout is None else timeout)

    def pop(self) -> can.Message | None:
        """A frame already received for this port, if any."""
        with self._ready:
            return self._frames.popleft() if self._frames else None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Put a frame on the bus."""
        self.shared.send(msg, timeout)

    def close(self) -> None:
        """Leave the bus (the last port to leave closes it)."""
        self.shared.leave(self)


class SharedBus:
    """A python-can bus and the ports of the modules that share it."""

    def __init__(self, bus: can.BusABC, key: tuple[str, str], bitrate: int) -> None:
        self.bus = bus
        self.key = key
        self.bitrate = bitrate
        self.claimed: list[Port] = []  # their frames alone (a sensor node's)
        self.others: list[Port] = []  # their frames first, and every frame nobody claims
        self.error: str | None = None
        self.bus_off = False  # SocketCAN's bus-off error frame seen, and no restart since
        self.bits = 0  # carried, both ways, since it opened
        self.frames = 0
        self.opened = time.monotonic()
        self._send_lock = threading.Lock()
        self._load_ref = (self.opened, 0)
        self.load = 0.0  # fraction of the bitrate, over the last second or so
        self._reading = threading.Lock()  # one port reads the bus for all at a time

    def port(self, claim: Callable[[can.Message], bool] | None = None,
             strays: bool = False) -> Port:
        """A new port: the frames ``claim`` takes (after the claims of the ports without
        ``strays``), and with ``strays`` (or no claim) every frame no claim takes."""
        port = Port(self, claim, strays=strays or claim is None)
        (self.others if port.strays else self.claimed).append(port)
        return port

    def _count(self, msg: can.Message) -> None:
        self.bits += frame_bits(len(msg.data), msg.is_extended_id) if not msg.is_error_frame \
            else 0
        self.frames += 1
        now = time.monotonic()
        if now - self._load_ref[0] >= 1.0:
            self.load = (self.bits - self._load_ref[1]) / ((now - self._load_ref[0]) *
                                                           self.bitrate)
            self._load_ref = (now, self.bits)

    def receive(self, port: Port, timeout: float) -> can.Message | None:
        """``port``'s next frame within ``timeout`` s: its own queue's, else read from the bus
        (for every port) while no other port is reading it, else waited for."""
        end = time.monotonic() + timeout
        for _ in range(1_000_000):
            msg = port.pop()
            if msg is not None:
                return msg
            if self.error is not None:
                raise can.CanOperationError(f"{port.channel_info}: {self.error}")
            left = end - time.monotonic()
            if self.poll(max(min(left, 0.05), 0.0)) is not None:
                msg = port.pop()
                if msg is not None or left <= 0.0:
                    return msg
            else:  # another port is reading: it hands this one its frames
                if left <= 0.0:
                    return None
                with port._ready:
                    port._ready.wait(min(left, 0.002))
        return None

    def poll(self, timeout: float) -> bool | None:
        """Read what the bus has for every port, waiting up to ``timeout`` s for the first
        frame, and hand each frame to its port: whether a frame came, None (nothing read)
        while another thread reads the bus (a port's :meth:`receive`; a module computer's
        one loop, :class:`agents.can.computer.CanComputer`)."""
        if not self._reading.acquire(blocking=False):
            return None
        try:
            return self._read(timeout)
        finally:
            self._reading.release()

    def _read(self, timeout: float) -> bool:
        try:
            msg = self.bus.recv(timeout)
            came = msg is not None
            for _ in range(256):
                if msg is None:
                    break
                self.dispatch(msg)
                msg = self.bus.recv(0.0)
            return came
        except can.CanError as exc:
            self.fail(exc)
            return False

    def dispatch(self, msg: can.Message) -> None:
        """One received frame to the port that claims it, else to every port that takes
        strays."""
        self._count(msg)
        self.bus_off = bus_off_after(msg, self.bus_off)
        for ports in (self.claimed, self.others):
            for port in ports:
                if port.claim is not None and port.claim(msg):
                    port.put(msg)
                    return
        for port in self.others:
            port.put(msg)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send (one sender at a time: not every interface's send is thread-safe)."""
        with self._send_lock:
            self.bus.send(msg, timeout)
        self._count(msg)

    def fail(self, exc: Exception) -> None:
        """Receiving failed: every port's next ``recv`` raises it."""
        self.error = str(exc)
        for port in self.claimed + self.others:
            with port._ready:
                port._ready.notify_all()

    def leave(self, port: Port) -> None:
        """A port is closed; the last one shuts the bus down."""
        for ports in (self.claimed, self.others):
            if port in ports:
                ports.remove(port)
        if not self.claimed and not self.others:
            with _OPEN_LOCK:
                _OPEN.pop(self.key, None)
            self.bus.shutdown()

    def off(self) -> bool:
        """Whether this end of the bus is off (an error frame said so, or the interface's
        state is ERROR)."""
        try:
            state = self.bus.state
        except NotImplementedError:
            state = can.BusState.ACTIVE
        return self.bus_off or state is can.BusState.ERROR

    def stats(self) -> dict[str, float]:
        """The bus's counts: bits and frames carried, its load (a fraction of the bitrate)."""
        return {"can_bus_bits": float(self.bits), "can_bus_frames": float(self.frames),
                "can_bus_load": self.load}


def open_bus(interface: str, channel: str, bitrate: int, **kwargs: Any) -> can.BusABC:
    """A python-can bus (``bitrate`` for the interfaces that take one: not ``virtual`` nor
    ``co3mandr-udp``)."""
    options: dict[str, Any] = {"interface": interface, "channel": channel, **kwargs}
    if interface not in ("virtual", "co3mandr-udp"):
        options["bitrate"] = bitrate
    return can.Bus(**options)


def open_shared(interface: str, channel: str, bitrate: int, **kwargs: Any) -> SharedBus:
    """The process's bus on ``interface`` / ``channel``, opened on first use (``bitrate`` and
    ``kwargs`` then go to python-can; a second user on the channel must ask for the same
    bitrate)."""
    key = (interface, channel)
    with _OPEN_LOCK:
        shared = _OPEN.get(key)
        if shared is not None:
            if shared.bitrate != bitrate:
                raise ValueError(f"CAN channel {channel} ({interface}) is open at "
                                 f"{shared.bitrate} bit/s, asked for {bitrate}")
            return shared
        shared = SharedBus(open_bus(interface, channel, bitrate, **kwargs), key, bitrate)
        _OPEN[key] = shared
        return shared
