"""A CAN bus carried over UDP on 127.0.0.1, as a python-can interface (``co3mandr-udp``).

The simulated drives and sensor nodes of ``co3mandr sim --drive`` sit on such a bus; an
agent's CAN driver talks to them through python-can exactly as it would through ``socketcan``
or ``pcan``: ``can.Bus(interface="co3mandr-udp", channel="udp/127.0.0.1:PORT")``. The drives'
end is the bus's hub (``channel="listen:udp/127.0.0.1:PORT"``): as a bus carries every frame to
every node, it relays each frame a node sends to every other node, and sends its own to all.
A node joins by a datagram of :data:`JOIN` when it opens and every :data:`KEEPALIVE` s after
(a listen-only node, such as python-can's ``can.logger``, sends nothing else); the hub forgets
a node it has not heard from for :data:`FORGET` s. A frame is 13 bytes: the arbitration id with
its flags (bit 31 extended, 30 remote, 29 error frame), the length, and eight data bytes; a
datagram carries one frame, or a period's frames together (:meth:`UdpCanBus.send_all`, the
emulated drives' and sensor nodes' each step), read out one by one.

Bus-off is signalled as SocketCAN does, by an error frame whose id carries the error class:
:data:`CAN_ERR_BUSOFF` puts every node's end of the bus in bus-off (``state`` is
``BusState.ERROR`` and :meth:`UdpCanBus.send` raises ``CanOperationError``, as a controller
that has gone bus-off refuses to transmit), :data:`CAN_ERR_RESTARTED` brings it back.
"""

from __future__ import annotations

import contextlib
import math
import select
import socket
import struct
import time
from collections import deque
from typing import Any

import can

from runtime.session import endpoint, parse_endpoint

_FRAME = struct.Struct("<IB8s")
EXTENDED, REMOTE, ERROR = 1 << 31, 1 << 30, 1 << 29
LISTEN = "listen:"
CAN_ERR_PROT = 0x08  # error classes in an error frame's id (linux/can/error.h)
CAN_ERR_BUSOFF = 0x40
CAN_ERR_RESTARTED = 0x100
JOIN = b"co3mandr-udp join"  # a node's hello to the hub (not a CAN frame)
KEEPALIVE = 1.0  # s between a node's hellos
FORGET = 5.0  # s of silence after which the hub forgets a node
RECEIVE_BUFFER = 4 << 20  # bytes asked for each end's socket buffer (the kernel may cap it)
MAX_DATAGRAM = 65536  # a period's frames together can be many


def error_frame(error_class: int) -> can.Message:
    """A CAN error frame of ``error_class`` (e.g. :data:`CAN_ERR_BUSOFF`), as SocketCAN
    reports one."""
    return can.Message(arbitration_id=error_class, is_error_frame=True, is_extended_id=False,
                       dlc=8, data=bytes(8))


def bus_off_after(msg: can.Message, off: bool) -> bool:
    """Whether a controller is bus-off after frame ``msg`` (it was ``off`` before): SocketCAN's
    bus-off error frame puts it off, the restarted one brings it back."""
    if msg.is_error_frame:
        if msg.arbitration_id & CAN_ERR_BUSOFF:
            return True
        if msg.arbitration_id & CAN_ERR_RESTARTED:
            return False
    return off


def pack_frame(msg: can.Message) -> bytes:
    """One datagram of a CAN frame."""
    flags = (EXTENDED if msg.is_extended_id else 0) | (REMOTE if msg.is_remote_frame else 0) | \
        (ERROR if msg.is_error_frame else 0)
    data = bytes(msg.data)[:8]
    return _FRAME.pack((msg.arbitration_id & 0x1FFFFFFF) | flags, len(data), data)


def unpack_frames(data: bytes, timestamp: float = 0.0) -> list[can.Message]:
    """The CAN frames of a datagram; ValueError if it is not whole frames."""
    if not data or len(data) % _FRAME.size:
        raise ValueError(f"a CAN datagram has a multiple of {_FRAME.size} bytes, got "
                         f"{len(data)}")
    return [unpack_frame(data[i:i + _FRAME.size], timestamp)
            for i in range(0, len(data), _FRAME.size)]


def unpack_frame(data: bytes, timestamp: float = 0.0) -> can.Message:
    """The CAN frame of one frame's bytes; ValueError if it is not one."""
    if len(data) != _FRAME.size:
        raise ValueError(f"a CAN frame has {_FRAME.size} bytes, got {len(data)}")
    word, length, payload = _FRAME.unpack(data)
    if length > 8:
        raise ValueError(f"a CAN frame has at most 8 data bytes, got a length of {length}")
    return can.Message(timestamp=timestamp, arbitration_id=word & 0x1FFFFFFF,
                       is_extended_id=bool(word & EXTENDED),
                       is_remote_frame=bool(word & REMOTE), is_error_frame=bool(word & ERROR),
                       dlc=length, data=payload[:length])


class UdpCanBus(can.BusABC):
    """One end of a CAN bus over UDP. ``channel``: ``udp/HOST:PORT`` to join the bus whose
    listening end is there, or ``listen:udp/HOST:PORT`` to be that end (port 0: a free one;
    :attr:`endpoint` says which)."""

    def __init__(self, channel: str, **kwargs: Any) -> None:
        self.listening = channel.startswith(LISTEN)
        host, port = parse_endpoint(channel[len(LISTEN):] if self.listening else channel)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        with contextlib.suppress(OSError):  # a CAN adapter's buffer, not a socket's 200 frames
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)
        self._peers: dict[tuple[str, int], float] = {}  # peer -> when it was heard (monotonic)
        self._hello = -math.inf
        if self.listening:
            self._sock.bind((host, port))
        else:
            self._sock.bind((host, 0))
            self._peers[(host, port)] = math.inf  # the hub
            self._keep_alive(time.monotonic())
        self.endpoint = endpoint(self._sock.getsockname()[1], host, "udp")
        self.channel_info = f"co3mandr-udp {self.endpoint}"
        self.garbage = 0  # datagrams that were not CAN frames
        self.frames_relayed = 0  # the hub's: datagrams of a node passed on to the others
        self._pending: deque[can.Message] = deque()  # the rest of a datagram's frames
        self.bus_off = False
        super().__init__(channel=channel, **kwargs)

    @property
    def state(self) -> can.BusState:
        """``ERROR`` while the bus is off, else ``ACTIVE``."""
        return can.BusState.ERROR if self.bus_off else can.BusState.ACTIVE

    @state.setter
    def state(self, new_state: can.BusState) -> None:
        raise NotImplementedError("a co3mandr-udp bus's state is the bus's, not settable")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Put a frame on the bus (a peer that is gone loses it, as a bus without it would);
        ``CanOperationError`` while the bus is off."""
        self.send_all([msg])

    def send_all(self, msgs: list[can.Message]) -> None:
        """Put a period's frames on the bus together, in one datagram (in order);
        ``CanOperationError`` while the bus is off."""
        if not msgs:
            return
        if self.bus_off and not self.listening:
            raise can.CanOperationError(f"{self.channel_info}: the controller is bus-off")
        self._send_to_all(b"".join(pack_frame(m) for m in msgs))
        if not self.listening:
            self._keep_alive(time.monotonic())

    def _send_to_all(self, data: bytes, but: tuple[str, int] | None = None) -> None:
        for peer in list(self._peers):
            if peer != but:
                with contextlib.suppress(OSError):
                    self._sock.sendto(data, peer)

    def _keep_alive(self, now: float) -> None:
        """A node's hello to the hub, when one is due."""
        if now - self._hello >= KEEPALIVE:
            self._hello = now
            self._send_to_all(JOIN)

    def _heard(self, sender: tuple[str, int], now: float) -> None:
        """The hub heard ``sender``: keep it; forget those silent for ``FORGET`` s."""
        new = sender not in self._peers
        self._peers[sender] = now
        if new:
            self._forget(now)

    def _forget(self, now: float) -> None:
        for peer, heard in list(self._peers.items()):
            if now - heard > FORGET:
                del self._peers[peer]

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._pending:
            return self._pending.popleft(), False
        end = None if timeout is None else time.monotonic() + timeout
        for _ in range(100000):
            if not self.listening:
                self._keep_alive(time.monotonic())
            try:
                data, sender = self._sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                left = math.inf if end is None else max(end - time.monotonic(), 0.0)
                if left == 0.0:
                    return None, False
                wait = left if self.listening else min(left, KEEPALIVE)  # a node says hello
                select.select([self._sock], [], [], None if wait == math.inf else wait)
                continue
            except OSError:  # an ICMP error from a peer that went away
                continue
            if self.listening:
                now = time.monotonic()
                self._heard(sender, now)
                if data == JOIN:
                    continue
                self._send_to_all(data, but=sender)  # the bus: every node hears every frame
                self.frames_relayed += 1
            elif data == JOIN:
                continue
            try:
                msgs = unpack_frames(data, time.time())
            except ValueError:
                self.garbage += 1
                continue
            if not self.listening:
                for msg in msgs:
                    self.bus_off = bus_off_after(msg, self.bus_off)
            self._pending.extend(msgs[1:])
            return msgs[0], False
        return None, False

    def shutdown(self) -> None:
        """Close the socket."""
        super().shutdown()
        self._sock.close()
