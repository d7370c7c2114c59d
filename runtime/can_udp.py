"""A CAN bus carried over UDP on 127.0.0.1, as a python-can interface (``co3mandr-udp``).

The simulated drives of ``co3mandr sim --drives`` sit on such a bus; an agent's CAN driver
talks to them through python-can exactly as it would through ``socketcan`` or ``pcan``:
``can.Bus(interface="co3mandr-udp", channel="udp/127.0.0.1:PORT")``. The drives' end listens
(``channel="listen:udp/127.0.0.1:PORT"``) and sends every frame to each peer that has sent it
one, as a shared bus carries every frame to every node. One datagram per frame: the
arbitration id with its flags (bit 31 extended, 30 remote, 29 error frame), the length, and
eight data bytes.

Bus-off is signalled as SocketCAN does, by an error frame whose id carries the error class:
:data:`CAN_ERR_BUSOFF` puts every node's end of the bus in bus-off (``state`` is
``BusState.ERROR`` and :meth:`UdpCanBus.send` raises ``CanOperationError``, as a controller
that has gone bus-off refuses to transmit), :data:`CAN_ERR_RESTARTED` brings it back.
"""

from __future__ import annotations

import contextlib
import select
import socket
import struct
import time
from typing import Any

import can

from runtime.session import endpoint, parse_endpoint

_FRAME = struct.Struct("<IB8s")
EXTENDED, REMOTE, ERROR = 1 << 31, 1 << 30, 1 << 29
LISTEN = "listen:"
CAN_ERR_PROT = 0x08  # error classes in an error frame's id (linux/can/error.h)
CAN_ERR_BUSOFF = 0x40
CAN_ERR_RESTARTED = 0x100


def error_frame(error_class: int) -> can.Message:
    """A CAN error frame of ``error_class`` (e.g. :data:`CAN_ERR_BUSOFF`), as SocketCAN
    reports one."""
    return can.Message(arbitration_id=error_class, is_error_frame=True, is_extended_id=False,
                       dlc=8, data=bytes(8))


def pack_frame(msg: can.Message) -> bytes:
    """One datagram of a CAN frame."""
    flags = (EXTENDED if msg.is_extended_id else 0) | (REMOTE if msg.is_remote_frame else 0) | \
        (ERROR if msg.is_error_frame else 0)
    data = bytes(msg.data)[:8]
    return _FRAME.pack((msg.arbitration_id & 0x1FFFFFFF) | flags, len(data), data)


def unpack_frame(data: bytes, timestamp: float = 0.0) -> can.Message:
    """The CAN frame of a datagram; ValueError if it is not one."""
    if len(data) != _FRAME.size:
        raise ValueError(f"a CAN datagram has {_FRAME.size} bytes, got {len(data)}")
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
        self._peers: set[tuple[str, int]] = set()
        if self.listening:
            self._sock.bind((host, port))
        else:
            self._sock.bind((host, 0))
            self._peers.add((host, port))
        self.endpoint = endpoint(self._sock.getsockname()[1], host, "udp")
        self.channel_info = f"co3mandr-udp {self.endpoint}"
        self.garbage = 0  # datagrams that were not CAN frames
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
        if self.bus_off and not self.listening:
            raise can.CanOperationError(f"{self.channel_info}: the controller is bus-off")
        data = pack_frame(msg)
        for peer in list(self._peers):
            with contextlib.suppress(OSError):
                self._sock.sendto(data, peer)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        end = None if timeout is None else time.monotonic() + timeout
        for _ in range(100000):
            try:
                data, sender = self._sock.recvfrom(64)
            except (BlockingIOError, InterruptedError):
                wait = None if end is None else max(end - time.monotonic(), 0.0)
                if wait == 0.0 or not select.select([self._sock], [], [], wait)[0]:
                    return None, False
                continue
            except OSError:  # an ICMP error from a peer that went away
                continue
            if self.listening:
                self._peers.add(sender)
            try:
                msg = unpack_frame(data, time.time())
            except ValueError:
                self.garbage += 1
                continue
            if msg.is_error_frame and not self.listening:
                if msg.arbitration_id & CAN_ERR_BUSOFF:
                    self.bus_off = True
                elif msg.arbitration_id & CAN_ERR_RESTARTED:
                    self.bus_off = False
            return msg, False
        return None, False

    def shutdown(self) -> None:
        """Close the socket."""
        super().shutdown()
        self._sock.close()
