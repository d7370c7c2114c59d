"""Emulated CAN drives: the simulated world's motors as an MIT-protocol drive or an ODrive
axis answering on a CAN bus, pure (frames in, frames and a motor command out).

The world still owns the physics: each period a drive turns the CAN commands it received into
a motor current (or a locked drum) for the world, and the world's motor state into its CAN
replies. Each has its protocol's state machine, limits, watchdog and fault codes. A drive that
is not driving (disarmed, timed out, in a fault, or holding a position) engages the module's
drum brake: a payload on the cable is never left coasting.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

import can

from schemas.can import mit, odrive, sensor_node
from schemas.can.odrive import AxisState, Command, ControlMode
from schemas.rig import Drive

TURN = 2.0 * math.pi
SDO_ENDPOINTS = {  # the endpoint ids this emulated firmware gives its settings (a real
    # firmware's come from its flat_endpoints.json; the rig file gives them to the driver)
    "axis0.config.enable_watchdog": 1, "axis0.config.watchdog_timeout": 2,
    "axis0.config.can.encoder_msg_rate_ms": 3, "axis0.config.can.iq_msg_rate_ms": 4,
    "axis0.config.can.heartbeat_msg_rate_ms": 5,
}
RATES = {"axis0.config.can.encoder_msg_rate_ms": "encoder_rate",
         "axis0.config.can.iq_msg_rate_ms": "iq_rate",
         "axis0.config.can.heartbeat_msg_rate_ms": "heartbeat_rate"}


@dataclass(frozen=True, slots=True)
class Motor:
    """The world's motor state for one module, at the motor shaft (belt ratio applied)."""

    angle: float  # rad
    velocity: float  # rad/s
    current: float  # A, measured


BENCH = ("slack-cable", "tied-cable", "hanging-mass")
PLANTS = ("reversed-motor", "load-cell-sign", "watchdog-off", "drive-error", *BENCH)
"""Faults a bring-up tool should find, planted in an emulated module (``co3mandr sim
--plant``): a motor wired the other way round, a load cell of the wrong sign, a drive whose
watchdog is off, a drive in error (an ODrive's DRV_FAULT, an AK drive's over-current code); and
the bench's states of :data:`BENCH` (the world's, not the drive's): its cable unhooked (slack,
the drum free), tied to a fixed point (the payload held where it is), or the rig's payload
hanging from it alone (the other cables unhooked: a load-cell calibration's mass)."""


def reversed_motor(motor: Motor) -> Motor:
    """What a drive whose motor is wired the other way round sees of the world's motor."""
    return Motor(-motor.angle, -motor.velocity, -motor.current)


@dataclass(frozen=True, slots=True)
class Output:
    """What the drive makes the world's motor do this period."""

    current: float
    brake: bool


def motor_of(drive: Drive, drum_angle: float, drum_speed: float, current: float) -> Motor:
    """The motor shaft's state from the drum's (the belt between them)."""
    return Motor(drum_angle * drive.belt_ratio, drum_speed * drive.belt_ratio, current)


@dataclass
class DriveStats:
    """What a drive counted."""

    commands: int = 0
    garbage: int = 0  # frames for this node it could not read
    others: int = 0  # frames for other nodes (ignored)
    timeouts: int = 0


class MitDrive:
    """An MIT-protocol drive (mini cheetah, CubeMars AK): motor mode on ENTER, off on EXIT,
    the zero on ZERO; it replies to each frame addressed to it. Its command timeout
    (``timeout`` s) holds the drum when commands stop; a command with kp > 0 holds a position
    (the drive's own fast position loop, modelled as the drum held). The protocol has no fault
    codes: a drive that has ``faulted`` leaves motor mode, holds its drum and answers
    nothing until the fault is cleared."""

    def __init__(self, node_id: int, ranges: mit.MitRanges, drive: Drive,
                 timeout: float = 0.05, reply_bytes: int = 6, master_id: int = 0) -> None:
        self.node_id = node_id
        self.ranges = ranges
        self.reply_bytes = reply_bytes  # 6; 7 (motorcontrol: bus voltage); 8 (AK: temperature,
        self.master_id = master_id  # error code); the replies' arbitration id
        self.error = 0  # an AK drive's error code (8-byte replies), 0: none
        self.reversed = False  # its motor wired the other way round (a planted fault)
        self.bus_voltage = 24.0
        self.temperature = 35.0
        self.drive = drive
        self.timeout = timeout
        self.enabled = False
        self.offset = 0.0
        self.command = mit.MitCommand()
        self.last_command = -math.inf
        self.timed_out = False
        self.faulted = False
        self.stats = DriveStats()
        self._motor = Motor(0.0, 0.0, 0.0)

    def handle(self, msg: can.Message, now: float) -> list[can.Message]:
        """One frame from the bus; the replies to put on it."""
        if msg.is_error_frame or msg.is_remote_frame:
            return []
        if self.faulted:  # answers nothing (``output`` keeps it out of motor mode)
            return []
        if msg.arbitration_id != self.node_id:
            self.stats.others += 1
            return []
        data = bytes(msg.data)
        if data == mit.ENTER:
            self.enabled, self.timed_out = True, False
            self.command = mit.MitCommand()
            self.last_command = now
        elif data == mit.EXIT:
            self.enabled = False
        elif data == mit.ZERO:
            self.offset = self._motor.angle
        elif len(data) == 8:
            self.command = mit.unpack_command(data, self.ranges)
            self.last_command = now
            self.timed_out = False
            self.stats.commands += 1
        else:
            self.stats.garbage += 1
            return []
        return [self.reply()]

    def reply(self) -> can.Message:
        """The drive's reply frame: its position (wrapped into its range), velocity and
        torque."""
        r = self.ranges
        span = 2.0 * r.p_max
        position = (self._motor.angle - self.offset + r.p_max) % span - r.p_max
        torque = self._motor.current * self.drive.torque_constant
        data, _ = mit.pack_reply(mit.MitReply(self.node_id, position, self._motor.velocity,
                                              torque, self.bus_voltage, self.temperature,
                                              self.error), r, self.reply_bytes)
        return can.Message(arbitration_id=self.master_id, data=data, is_extended_id=False)

    def output(self, motor: Motor, now: float) -> Output:
        """The motor command for this period, from the newest CAN command."""
        self._motor = reversed_motor(motor) if self.reversed else motor
        sign = -1.0 if self.reversed else 1.0
        if self.faulted:
            self.enabled = False
        if self.enabled and now - self.last_command > self.timeout:
            if not self.timed_out:
                self.stats.timeouts += 1
            self.timed_out = True
        if not self.enabled or self.timed_out or self.command.kp > 0.0:
            return Output(0.0, True)
        return Output(sign * self.command.torque / self.drive.torque_constant, False)


@dataclass
class OdriveConfig:
    """The axis's configuration (what odrivetool would set): firmware, watchdog, the cyclic
    message rates (s; 0 = off; the host may set them over SDO on firmware 0.6), and the
    endpoint ids of these settings."""

    firmware: str = "0.6"
    enable_watchdog: bool = True
    watchdog_timeout: float = 0.05
    heartbeat_rate: float = 0.1
    encoder_rate: float = 0.01  # the firmware's default; the driver asks for 1 ms
    iq_rate: float = 0.0
    endpoints: dict[str, int] = field(default_factory=lambda: dict(SDO_ENDPOINTS))


class OdriveAxis:
    """An ODrive axis on CANSimple: IDLE until asked for CLOSED_LOOP_CONTROL (refused while it
    has an error), torque or position control, the watchdog fed by every frame addressed to it,
    Estop and Clear_Errors, RTR requests and cyclic heartbeat, encoder estimates and Iq; the
    two watchdog settings readable over SDO. Disarmed, the drum's brake is engaged."""

    def __init__(self, node_id: int, drive: Drive, config: OdriveConfig | None = None) -> None:
        self.node_id = node_id
        self.drive = drive
        self.config = config or OdriveConfig()
        self.state = AxisState.IDLE
        self.control_mode = ControlMode.TORQUE
        self.errors = 0
        self.torque = 0.0
        self.last_frame = -math.inf
        self.stats = DriveStats()
        self._motor = Motor(0.0, 0.0, 0.0)
        self._next: dict[Command, float] = {}
        self.bus_voltage = 24.0
        self.reversed = False  # its motor wired the other way round (a planted fault)

    def inject(self, error: int) -> None:
        """A fault of the drive itself (e.g. DRV_FAULT): it disarms with that error."""
        self.errors |= error
        self.state = AxisState.IDLE

    def _frame(self, command: Command, **signals: float) -> can.Message:
        arbitration_id, data = odrive.encode(self.node_id, command, self.config.firmware,
                                             **signals)
        return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)

    def _answer(self, command: Command) -> can.Message | None:
        m = self._motor
        if command is Command.HEARTBEAT:
            if self.config.firmware == "0.5":
                motor_failed = bool(self.errors & odrive.DRIVE_FAULT["0.5"])
                return self._frame(command, Axis_Error=self.errors, Axis_State=int(self.state),
                                   Motor_Error_Flag=int(motor_failed),
                                   Encoder_Error_Flag=0, Controller_Error_Flag=0,
                                   Trajectory_Done_Flag=0)
            return self._frame(command, Axis_Error=self.errors, Axis_State=int(self.state),
                               Procedure_Result=0, Trajectory_Done_Flag=0)
        if command is Command.GET_ENCODER_ESTIMATES:
            return self._frame(command, Pos_Estimate=m.angle / TURN, Vel_Estimate=m.velocity / TURN)
        if command is Command.GET_IQ:
            return self._frame(command, Iq_Setpoint=self.torque / self.drive.torque_constant,
                               Iq_Measured=m.current)
        if command is Command.GET_ERROR:
            return self._frame(command, Active_Errors=self.errors, Disarm_Reason=self.errors)
        if command is Command.GET_VERSION and self.config.firmware == "0.6":
            return self._frame(command, Protocol_Version=2, Hw_Version_Major=3,
                               Hw_Version_Minor=6, Hw_Version_Variant=56, Fw_Version_Major=0,
                               Fw_Version_Minor=6, Fw_Version_Revision=10,
                               Fw_Version_Unreleased=0)
        if command is Command.GET_BUS_VOLTAGE_CURRENT:
            return self._frame(command, Bus_Voltage=self.bus_voltage,
                               Bus_Current=m.current * 0.5)
        return None

    def handle(self, msg: can.Message, now: float) -> list[can.Message]:
        """One frame from the bus; the replies to put on it."""
        if msg.is_error_frame:
            return []
        node, raw = odrive.split_id(msg.arbitration_id)
        if node != self.node_id:
            self.stats.others += 1
            return []
        self.last_frame = now  # every frame to the axis feeds its watchdog
        if msg.is_remote_frame:
            try:
                answer = self._answer(Command(raw))
            except ValueError:
                answer = None
            return [answer] if answer is not None else []
        try:
            _, command, s = odrive.decode(msg.arbitration_id, bytes(msg.data),
                                          self.config.firmware)
        except ValueError:
            self.stats.garbage += 1
            return []
        self.stats.commands += 1
        if command is Command.SET_AXIS_STATE:
            wanted = int(s["Axis_Requested_State"])
            if wanted == AxisState.CLOSED_LOOP_CONTROL and not self.errors:
                self.state = AxisState.CLOSED_LOOP_CONTROL
            elif wanted == AxisState.IDLE:
                self.state = AxisState.IDLE
        elif command is Command.SET_CONTROLLER_MODE:
            self.control_mode = ControlMode(int(s["Control_Mode"]))
        elif command is Command.SET_INPUT_TORQUE:
            self.torque = s["Input_Torque"]
        elif command is Command.ESTOP:
            self.inject(odrive.ESTOP_REQUESTED[self.config.firmware])
        elif command is Command.CLEAR_ERRORS:
            self.errors = 0
        elif command is Command.RX_SDO and self.config.firmware == "0.6":  # 0.5 has no SDO
            return self._sdo(int(s["Endpoint_Id"]), int(s["Opcode"]), int(s["Value"]))
        return []

    def _sdo(self, endpoint_id: int, opcode: int = 0, value: int = 0) -> list[can.Message]:
        """An SDO read (opcode 0, answered) or write (1: the cyclic rates, in ms)."""
        names = {v: k for k, v in self.config.endpoints.items()}
        name = names.get(endpoint_id)
        if name is None:
            return []
        if opcode == 1:
            if name in RATES:
                setattr(self.config, RATES[name], value / 1000.0)
            return []
        if name.endswith("enable_watchdog"):
            value = int(self.config.enable_watchdog)
        elif name.endswith("watchdog_timeout"):
            value = struct.unpack("<I", struct.pack("<f", self.config.watchdog_timeout))[0]
        else:
            value = round(getattr(self.config, RATES[name]) * 1000.0)
        return [self._frame(Command.TX_SDO, Reserved0=0, Endpoint_Id=endpoint_id, Reserved1=0,
                            Value=value)]

    def output(self, motor: Motor, now: float) -> Output:
        """The motor command for this period (the watchdog checked first)."""
        self._motor = reversed_motor(motor) if self.reversed else motor
        c = self.config
        if self.state is AxisState.CLOSED_LOOP_CONTROL and c.enable_watchdog and \
                now - self.last_frame > c.watchdog_timeout:
            self.stats.timeouts += 1
            self.inject(odrive.WATCHDOG_EXPIRED[c.firmware])
        if self.state is not AxisState.CLOSED_LOOP_CONTROL or \
                self.control_mode is not ControlMode.TORQUE:
            return Output(0.0, True)
        sign = -1.0 if self.reversed else 1.0
        return Output(sign * self.torque / self.drive.torque_constant, False)

    def cyclic(self, now: float) -> list[can.Message]:
        """The cyclic messages due at ``now``."""
        out = []
        for command, rate in ((Command.HEARTBEAT, self.config.heartbeat_rate),
                              (Command.GET_ENCODER_ESTIMATES, self.config.encoder_rate),
                              (Command.GET_IQ, self.config.iq_rate)):
            if rate > 0.0 and now >= self._next.get(command, -math.inf):
                self._next[command] = now + rate - 1e-6
                answer = self._answer(command)
                if answer is not None:
                    out.append(answer)
        return out


class SensorNode:
    """A module's sensor node (:mod:`schemas.can.sensor_node`) on its CAN bus: each world step
    a Sample of the load cell and the direction encoders (pulley roll: 0, the model's pulley
    does not roll), before it a Drum where the node reads the drum (``drum``), the IMU every
    ``imu_every`` steps and its Status every ``status_every``. A reading the world drops (NaN)
    goes out as "no reading" with the load cell's fault bit set; ``tension_sign`` -1 is a load
    cell wired the wrong way round (a planted fault for ``hw check``); ``timed``: a Time before
    each Sample, the world's time (on the sim's clock, which the module's loop then steps on)."""

    def __init__(self, node_id: int, drum_counts: int, drum: bool = True, rate: int = 1000,
                 imu_every: int = 10, status_every: int = 100, tension_sign: float = 1.0,
                 timed: bool = False) -> None:
        self.node_id = node_id
        self.drum_counts = drum_counts
        self.drum = drum
        self.rate = rate
        self.imu_every = imu_every
        self.status_every = status_every
        self.tension_sign = tension_sign
        self.timed = timed
        self.firmware = (1, 0)
        self.seq = 0
        self.faults = 0

    def _message(self, message: sensor_node.Message, data: bytes) -> can.Message:
        return can.Message(arbitration_id=sensor_node.frame_id(self.node_id, message),
                           data=data, is_extended_id=False)

    def frames(self, load_cell: float, yaw: float, pitch: float, drum_angle: float,
               drum_speed: float, accel: tuple[float, float, float], t: float = 0.0
               ) -> list[can.Message]:
        """This step's frames, in the order they go on the bus (the Sample last; ``t``: the
        world's time, for the Time)."""
        self.seq = (self.seq + 1) & 0xFF
        self.faults = self.faults & ~0x01 | (0x01 if load_cell != load_cell else 0)
        out = []
        if self.drum:
            count = round(drum_angle / (2.0 * math.pi) * self.drum_counts)
            out.append(self._message(sensor_node.Message.DRUM,
                                     sensor_node.pack_drum(self.seq, count, drum_speed)))
        if self.seq % self.imu_every == 0:
            out.append(self._message(sensor_node.Message.IMU,
                                     sensor_node.pack_imu(self.seq, accel)))
        if self.seq % self.status_every == 0:
            out.append(self._message(sensor_node.Message.STATUS, sensor_node.pack_status(
                sensor_node.Status(self.faults, self.firmware, self.rate, 0))))
        if self.timed:
            out.append(self._message(sensor_node.Message.TIME,
                                     sensor_node.pack_time(self.seq, t)))
        out.append(self._message(sensor_node.Message.SAMPLE, sensor_node.pack_sample(
            self.seq, self.tension_sign * load_cell, yaw, 0.0, pitch)))
        return out
