"""CAN drivers of a module's drive, over any python-can bus: the MIT motor protocol and ODrive
CANSimple. They run on the module's tension-loop thread: ``start`` arms the drive (or raises
:class:`DriveError` saying why it will not), ``command`` sends one period's torque (or a
position hold for a locked drum), ``receive`` drains the bus and keeps the drive's newest state
and any fault.

Bus faults: ``silent_after`` commands in a row and as many milliseconds without a reply, and
a bus that refuses frames (bus-off), are faults (in commands as well as time: a stalled
process sends none, so a stall is not taken for a dead drive); frames from other node ids,
frames this protocol cannot read and CAN error frames are counted and ignored; a drive's own
fault code is a fault, named.
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import can

from schemas.can import mit, odrive
from schemas.can.odrive import PASSTHROUGH, AxisState, Command, ControlMode
from schemas.rig import Drive

TURN = 2.0 * math.pi
ENDPOINTS = {  # the SDO endpoint ids of the settings the driver reads and writes, as the
    # emulated 0.6 firmware numbers them; a real drive's come from its firmware's
    # flat_endpoints.json (hardware option endpoints_file) or a table (option endpoints)
    "axis0.config.enable_watchdog": 1, "axis0.config.watchdog_timeout": 2,
    "axis0.config.can.encoder_msg_rate_ms": 3, "axis0.config.can.iq_msg_rate_ms": 4,
}


def load_endpoints(table: Mapping[str, Any] | None = None, path: str | None = None
                   ) -> dict[str, int]:
    """The SDO endpoint ids the ODrive driver needs: from ``table`` (name -> id), or from an
    ODrive firmware's ``flat_endpoints.json`` at ``path`` (``{"endpoints": {name: {"id": N,
    ...}}}``), else :data:`ENDPOINTS`; ValueError naming a missing one."""
    if table is None and path is None:
        return dict(ENDPOINTS)
    if path is not None:
        import json

        try:
            raw = json.loads(Path(path).read_text())["endpoints"]
            table = {name: entry["id"] for name, entry in raw.items()}
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"cannot read ODrive endpoints from {path}: {exc}") from None
    assert table is not None
    missing = [name for name in ENDPOINTS if not isinstance(table.get(name), int)]
    if missing:
        raise ValueError(f"the ODrive endpoint ids lack {', '.join(missing)}")
    return {name: int(table[name]) for name in ENDPOINTS}
SILENT_AFTER = 50  # commands, and as many ms, without a reply: a dead drive (its own
# watchdog holds the drum meanwhile; the coordinator's lost_after is 100 ms)
HOLD_KP = 50.0  # N m/rad of the MIT drive's position hold (a locked drum)
HOLD_KD = 1.0  # N m s/rad


class DriveError(RuntimeError):
    """The drive cannot be armed (watchdog off, in an error state, silent...)."""


@dataclass
class BusStats:
    """What a driver counted on its bus."""

    sent: int = 0
    replies: int = 0
    others: int = 0  # frames of other node ids
    garbage: int = 0  # frames of this node it could not read
    error_frames: int = 0
    clamped: int = 0  # command fields outside the drive's ranges


@dataclass
class DriveState:
    """The drive's newest state: motor current (A), shaft velocity (rad/s) and position
    (rad), when it was heard from last (monotonic s) and its fault ("" if none); where the
    drive reports them, its bus voltage (V) and temperature (degrees C), else NaN."""

    current: float = 0.0
    velocity: float = 0.0
    position: float = 0.0
    heard: float = -math.inf
    fault: str = ""
    counts: BusStats = field(default_factory=BusStats)
    bus_voltage: float = math.nan
    temperature: float = math.nan


class Driver(Protocol):
    """One drive on a CAN bus."""

    state: DriveState

    def start(self, now: float) -> None:
        """Arm the drive; DriveError saying why not."""

    def command(self, current: float, brake: bool, now: float) -> None:
        """This period's motor current, or a locked drum."""

    def receive(self, now: float) -> None:
        """Drain the bus; update the state (and the fault)."""

    def stop(self) -> None:
        """Disarm the drive (its brake holds the drum)."""


class _Base:
    def __init__(self, bus: can.BusABC, node_id: int, drive: Drive, silent_after: int
                 ) -> None:
        self.bus = bus
        self.node_id = node_id
        self.drive = drive
        self.silent_after = silent_after
        self.reply_timeout = 0.02  # s to wait for an answer while arming
        self.state = DriveState()
        self._started = -math.inf
        self._unanswered = 0  # commands sent since the last reply

    def _send(self, arbitration_id: int, data: bytes, remote: bool = False) -> None:
        try:
            self.bus.send(can.Message(arbitration_id=arbitration_id, data=data,
                                      is_extended_id=False, is_remote_frame=remote))
            self.state.counts.sent += 1
        except can.CanError as exc:  # bus-off, or a controller that refuses the frame
            self._fail(f"bus: cannot send to node {self.node_id} ({exc})")

    def _fail(self, reason: str) -> None:
        if not self.state.fault:
            self.state.fault = reason

    def _frames(self) -> list[can.Message]:
        out = []
        for _ in range(256):
            try:
                msg = self.bus.recv(0.0)
            except can.CanError as exc:
                self._fail(f"bus: cannot receive ({exc})")
                break
            if msg is None:
                break
            if msg.is_error_frame:
                self.state.counts.error_frames += 1
                continue
            out.append(msg)
        return out

    def _heard(self, now: float) -> None:
        self.state.heard = now
        self._unanswered = 0

    def _check_silence(self, now: float) -> None:
        """A dead drive: ``silent_after`` commands and as many milliseconds without a reply
        (a stalled process sends no commands; a burst of commands after a stall comes faster
        than a drive's cyclic replies)."""
        quiet = now - max(self.state.heard, self._started)
        if self._unanswered > self.silent_after and quiet > self.silent_after / 1000.0:
            self._fail(f"drive: no reply from node {self.node_id} to {self._unanswered} "
                       f"commands ({quiet * 1000:.0f} ms)")


class MitDriver(_Base):
    """A drive speaking the MIT motor protocol: motor mode on start, kp = kd = 0 with the
    feed-forward torque for tension control, a position hold (kp, kd) for a locked drum.
    Its replies (6, 7 or 8 bytes: :mod:`schemas.can.mit`) come on the host's id
    ``master_id`` (motorcontrol's CAN_MASTER, 0 unless the drive was set otherwise); an AK
    drive's error code is a fault, named."""

    def __init__(self, bus: can.BusABC, node_id: int, drive: Drive, ranges: mit.MitRanges,
                 silent_after: int = SILENT_AFTER, master_id: int = 0) -> None:
        super().__init__(bus, node_id, drive, silent_after)
        self.ranges = ranges
        self.master_id = master_id

    def start(self, now: float) -> None:
        """Enter motor mode and wait (bounded) for the drive's reply."""
        self._started = now
        for _ in range(3):
            self._send(self.node_id, mit.ENTER)
            end = time.monotonic() + self.reply_timeout * 5
            for _ in range(1000):
                self.receive(time.monotonic())
                if self.state.heard >= now or time.monotonic() > end:
                    break
                time.sleep(0.001)
            if self.state.heard >= now:
                return
        raise DriveError(f"MIT drive {self.node_id} does not answer motor-mode entry")

    def command(self, current: float, brake: bool, now: float) -> None:
        """Torque for this period (the torque constant turns the loop's current into it), or
        a position hold where the shaft is."""
        if brake:
            c = mit.MitCommand(position=self._wrapped(), kp=HOLD_KP, kd=HOLD_KD)
        else:
            c = mit.MitCommand(torque=current * self.drive.torque_constant)
        data, clamped = mit.pack_command(c, self.ranges)
        self.state.counts.clamped += clamped
        self._send(self.node_id, data)
        self._unanswered += 1

    def _wrapped(self) -> float:
        r = self.ranges.p_max
        return (self.state.position + r) % (2.0 * r) - r

    def receive(self, now: float) -> None:
        """Replies of this node (the first data byte is its id)."""
        s = self.state
        for msg in self._frames():
            data = bytes(msg.data)
            if msg.arbitration_id != self.master_id:
                s.counts.others += 1  # a command to a drive, or another protocol's frame
                continue
            if len(data) not in mit.REPLY_LENGTHS:
                s.counts.garbage += 1
                continue
            if data[0] != self.node_id:
                s.counts.others += 1  # another drive's reply on a shared bus
                continue
            reply = mit.unpack_reply(data, self.ranges)
            s.position, s.velocity = reply.position, reply.velocity
            s.current = reply.torque / self.drive.torque_constant
            if reply.bus_voltage is not None:
                s.bus_voltage = reply.bus_voltage
            if reply.temperature is not None:
                s.temperature = reply.temperature
            if reply.error:
                self._fail(f"drive: MIT drive {self.node_id} reports "
                           f"{mit.error_name(reply.error)} (code {reply.error})")
            self._heard(now)
            s.counts.replies += 1
        self._check_silence(now)

    def stop(self) -> None:
        """Exit motor mode."""
        self._send(self.node_id, mit.EXIT)


class OdriveDriver(_Base):
    """An ODrive axis over CANSimple: checks its watchdog (over SDO) and its errors, sets
    torque control and closed loop; every torque command feeds the watchdog; its heartbeat's
    error code is a fault, named."""

    def __init__(self, bus: can.BusABC, node_id: int, drive: Drive, firmware: str = "0.6",
                 watchdog_max: float = 0.05, endpoints: dict[str, int] | None = None,
                 silent_after: int = SILENT_AFTER, heartbeat_after: int = 500,
                 watchdog_timeout: float | None = None, rate_ms: int = 1,
                 encoder_rate_ms: int = 1) -> None:
        super().__init__(bus, node_id, drive, silent_after)
        if firmware not in odrive.FIRMWARES:
            raise ValueError(f"ODrive firmware must be one of {', '.join(odrive.FIRMWARES)}, "
                             f"got {firmware!r}")
        self.firmware = firmware
        self.watchdog_max = watchdog_max
        self.endpoints = endpoints or dict(ENDPOINTS)
        self.watchdog_timeout = watchdog_timeout  # firmware 0.5: as configured, unreadable
        self.rate_ms = rate_ms  # Iq's cyclic period asked for (the loop's current)
        self.encoder_rate_ms = encoder_rate_ms  # the encoder estimates' (a drum read from
        # the drive needs them every period; else the locked drum's hold position only)
        self.heartbeat_after = heartbeat_after  # commands without a heartbeat: a fault
        self._since_heartbeat = 0
        self.axis_state = AxisState.UNDEFINED
        self.errors = 0
        self.flags: list[str] = []  # firmware 0.5: the heartbeat's error flags set
        self._heartbeat = -math.inf
        self._sdo: dict[int, int] = {}
        self._holding = False

    def _put(self, command: Command, **signals: float) -> None:
        self._send(*odrive.encode(self.node_id, command, self.firmware, **signals))

    def _wait(self, done: Callable[[], object], seconds: float,
              feed: Callable[[], None] | None = None) -> bool:
        """Receive until ``done()`` (bounded by ``seconds``); ``feed`` every 5 ms meanwhile."""
        end = time.monotonic() + seconds
        for k in range(10000):
            if feed is not None and k % 5 == 0:
                feed()
            self.receive(time.monotonic(), check=False)
            if done():
                return True
            if time.monotonic() > end:
                return False
            time.sleep(0.001)
        return False

    def _feed(self) -> None:
        """Keep the watchdog fed and ask for the heartbeat (arming, before the loop runs)."""
        self._put(Command.SET_INPUT_TORQUE, Input_Torque=0.0)
        self._send(odrive.frame_id(self.node_id, Command.HEARTBEAT), b"", remote=True)

    def _read_sdo(self, name: str) -> int:
        endpoint = self.endpoints[name]
        self._sdo.pop(endpoint, None)
        self._put(Command.RX_SDO, Opcode=0, Endpoint_Id=endpoint, Reserved=0, Value=0)
        if not self._wait(lambda: endpoint in self._sdo, 0.2):
            raise DriveError(f"ODrive {self.node_id} does not answer the SDO read of {name}")
        return self._sdo[endpoint]

    def start(self, now: float) -> None:
        """Refuse a drive whose watchdog is off or longer than ``watchdog_max``, or that is in
        an error state; else torque control, passthrough, closed loop."""
        self._started = now
        self._send(odrive.frame_id(self.node_id, Command.HEARTBEAT), b"", remote=True)
        if not self._wait(lambda: self._heartbeat >= now, 0.3):
            raise DriveError(f"ODrive {self.node_id}: no heartbeat")
        if self.errors == odrive.WATCHDOG_EXPIRED[self.firmware]:
            self._clear_watchdog_expiry()
        if self.errors or self.flags:
            raise DriveError(f"ODrive {self.node_id} is in an error state: "
                             + ", ".join(odrive.error_names(self.errors, self.firmware)
                                         + self.flags))
        if self.firmware == "0.5":  # no SDO: what the rig file says odrivetool set
            if self.watchdog_timeout is None:
                raise DriveError(f"ODrive {self.node_id} (firmware 0.5) cannot report its "
                                 "watchdog over CAN: give its axis0.config.watchdog_timeout "
                                 "as the hardware option watchdog_timeout")
            timeout = self.watchdog_timeout
        else:
            if not self._read_sdo("axis0.config.enable_watchdog"):
                raise DriveError(f"ODrive {self.node_id}: its watchdog is off "
                                 "(axis0.config.enable_watchdog); a dead agent would leave it "
                                 "driving")
            raw = self._read_sdo("axis0.config.watchdog_timeout")
            timeout = struct.unpack("<f", struct.pack("<I", raw))[0]
        if not 0.0 < timeout <= self.watchdog_max * (1.0 + 1e-6):  # float32 of 0.05 > 0.05
            raise DriveError(f"ODrive {self.node_id}: its watchdog timeout is {timeout * 1000:.0f}"
                             f" ms, more than the {self.watchdog_max * 1000:.0f} ms allowed")
        if self.firmware == "0.6":  # the loop needs the motor's current every period
            for name, rate in (("axis0.config.can.encoder_msg_rate_ms", self.encoder_rate_ms),
                               ("axis0.config.can.iq_msg_rate_ms", self.rate_ms)):
                self._put(Command.RX_SDO, Opcode=1, Endpoint_Id=self.endpoints[name],
                          Reserved=0, Value=rate)
        self._send(odrive.frame_id(self.node_id, Command.GET_BUS_VOLTAGE_CURRENT), b"",
                   remote=True)
        self._put(Command.SET_CONTROLLER_MODE, Control_Mode=int(ControlMode.TORQUE),
                  Input_Mode=PASSTHROUGH)
        self._put(Command.SET_INPUT_TORQUE, Input_Torque=0.0)
        self._put(Command.SET_AXIS_STATE, Axis_Requested_State=int(AxisState.CLOSED_LOOP_CONTROL))
        if not self._wait(lambda: self.axis_state is AxisState.CLOSED_LOOP_CONTROL or
                          self.errors, 0.5, self._feed):
            raise DriveError(f"ODrive {self.node_id} does not enter closed-loop control")
        if self.errors:
            raise DriveError(f"ODrive {self.node_id}: "
                             + ", ".join(odrive.error_names(self.errors, self.firmware)))

    def _clear_watchdog_expiry(self) -> None:
        """A watchdog expiry alone is what an agent that died leaves on its drive (which then
        held the drum): clear it, and see the heartbeat say so. Any other error stays for
        the operator to read and clear."""
        asked = time.monotonic()
        if self.firmware == "0.5":
            self._put(Command.CLEAR_ERRORS)
        else:
            self._put(Command.CLEAR_ERRORS, Identify=0)
        self._send(odrive.frame_id(self.node_id, Command.HEARTBEAT), b"", remote=True)
        self._wait(lambda: self._heartbeat > asked and not self.errors, 0.3)

    def command(self, current: float, brake: bool, now: float) -> None:
        """Torque for this period, or a position hold (position control at its estimate)."""
        self._unanswered += 1
        self._since_heartbeat += 1
        if brake:
            if not self._holding:
                self._put(Command.SET_CONTROLLER_MODE, Control_Mode=int(ControlMode.POSITION),
                          Input_Mode=PASSTHROUGH)
                self._holding = True
            self._put(Command.SET_INPUT_POS, Input_Pos=self.state.position / TURN, Vel_FF=0.0,
                      Torque_FF=0.0)
            return
        if self._holding:
            self._put(Command.SET_CONTROLLER_MODE, Control_Mode=int(ControlMode.TORQUE),
                      Input_Mode=PASSTHROUGH)
            self._holding = False
        self._put(Command.SET_INPUT_TORQUE, Input_Torque=current * self.drive.torque_constant)

    def receive(self, now: float, check: bool = True) -> None:
        """Heartbeats, encoder estimates, Iq and SDO answers of this node."""
        s = self.state
        for msg in self._frames():
            node, _ = odrive.split_id(msg.arbitration_id)
            if node != self.node_id:
                s.counts.others += 1
                continue
            if msg.is_remote_frame:
                continue
            try:
                _, command, v = odrive.decode(msg.arbitration_id, bytes(msg.data),
                                              self.firmware)
            except ValueError:
                s.counts.garbage += 1
                continue
            s.counts.replies += 1
            if command is Command.HEARTBEAT:
                self._heartbeat = now
                self._since_heartbeat = 0
                self.errors = int(v["Axis_Error"])
                self.flags = [name for signal, name in odrive.HEARTBEAT_FLAGS.items()
                              if v.get(signal)]
                try:
                    self.axis_state = AxisState(int(v["Axis_State"]))
                except ValueError:
                    self.axis_state = AxisState.UNDEFINED
            elif command is Command.GET_ENCODER_ESTIMATES:
                s.position, s.velocity = v["Pos_Estimate"] * TURN, v["Vel_Estimate"] * TURN
                self._heard(now)
            elif command is Command.GET_IQ:
                s.current = v["Iq_Measured"]
                self._heard(now)
            elif command is Command.TX_SDO:
                self._sdo[int(v["Endpoint_Id"])] = int(v["Value"])
            elif command is Command.GET_BUS_VOLTAGE_CURRENT:
                s.bus_voltage = v["Bus_Voltage"]
        if not check:
            return
        if self.errors or self.flags:
            self._fail(f"drive: ODrive {self.node_id} error "
                       + ", ".join(odrive.error_names(self.errors, self.firmware) + self.flags))
        elif self.axis_state is not AxisState.CLOSED_LOOP_CONTROL and \
                self._heartbeat > self._started:
            self._fail(f"drive: ODrive {self.node_id} left closed-loop control "
                       f"({self.axis_state.name})")
        if self._since_heartbeat > self.heartbeat_after:
            self._fail(f"drive: no heartbeat from ODrive {self.node_id} over "
                       f"{self._since_heartbeat} commands")
        self._check_silence(now)

    def stop(self) -> None:
        """Idle the axis (its brake holds the drum)."""
        self._put(Command.SET_AXIS_STATE, Axis_Requested_State=int(AxisState.IDLE))
