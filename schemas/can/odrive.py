"""ODrive CANSimple (firmware 0.5 and 0.6), pure: frame ids, the messages co3mandr uses, and
the drives' error codes with their names.

A frame's arbitration id is ``node_id << 5 | command``. The messages' layouts live in a CAN
database per firmware (``odrive_cansimple_0.5.dbc``, ``odrive_cansimple_0.6.dbc``, read with
cantools) rather than in hand packing; floats are IEEE 754 single precision, little endian.
The firmwares differ where co3mandr meets them: 0.5's heartbeat has a motor-, an encoder- and a
controller-error flag in bytes 5-7 (trajectory done in bit 63), 0.6's the procedure result in
byte 5 and trajectory done in bit 48; Clear_Errors has no data on 0.5 and one byte (Identify) on
0.6; only 0.6 has SDO (ids 4 and 5 are 0.5's Get_Encoder_Error and Get_Sensorless_Error).
"""

from __future__ import annotations

import struct
from enum import IntEnum
from functools import cache
from pathlib import Path
from typing import Any

NODE_BITS = 5
MAX_NODE = 0x3F


class Command(IntEnum):
    """CANSimple command ids (the low five bits of the arbitration id)."""

    GET_VERSION = 0x00
    HEARTBEAT = 0x01
    ESTOP = 0x02
    GET_ERROR = 0x03
    RX_SDO = 0x04
    TX_SDO = 0x05
    SET_AXIS_STATE = 0x07
    GET_ENCODER_ESTIMATES = 0x09
    SET_CONTROLLER_MODE = 0x0B
    SET_INPUT_POS = 0x0C
    SET_INPUT_TORQUE = 0x0E
    GET_IQ = 0x14
    GET_BUS_VOLTAGE_CURRENT = 0x17
    CLEAR_ERRORS = 0x18


class AxisState(IntEnum):
    """The axis states the driver asks for or sees."""

    UNDEFINED = 0
    IDLE = 1
    CLOSED_LOOP_CONTROL = 8


class ControlMode(IntEnum):
    """Controller modes."""

    VOLTAGE = 0
    TORQUE = 1
    VELOCITY = 2
    POSITION = 3


PASSTHROUGH = 1  # input mode

MESSAGES = {  # each command's message in the databases (absent: the firmware has none)
    "0.5": {Command.HEARTBEAT: "Heartbeat", Command.ESTOP: "Estop",
            Command.SET_AXIS_STATE: "Set_Axis_State",
            Command.GET_ENCODER_ESTIMATES: "Get_Encoder_Estimates",
            Command.SET_CONTROLLER_MODE: "Set_Controller_Mode",
            Command.SET_INPUT_POS: "Set_Input_Pos", Command.SET_INPUT_TORQUE: "Set_Input_Torque",
            Command.GET_IQ: "Get_Iq", Command.GET_BUS_VOLTAGE_CURRENT: "Get_Bus_Voltage_Current",
            Command.CLEAR_ERRORS: "Clear_Errors"},
}
MESSAGES["0.6"] = {**MESSAGES["0.5"], Command.GET_VERSION: "Get_Version",
                   Command.GET_ERROR: "Get_Error", Command.RX_SDO: "RxSdo",
                   Command.TX_SDO: "TxSdo"}
HEARTBEAT_FLAGS = {  # firmware 0.5's heartbeat: the error flags of the axis's parts
    "Motor_Error_Flag": "motor error", "Encoder_Error_Flag": "encoder error",
    "Controller_Error_Flag": "controller error"}

# firmware 0.6: ODrive.Error flags (heartbeat's axis error and Get_Error's active errors)
ERRORS_06 = {
    0x00000001: "INITIALIZING", 0x00000002: "SYSTEM_LEVEL", 0x00000004: "TIMING_ERROR",
    0x00000008: "MISSING_ESTIMATE", 0x00000010: "BAD_CONFIG", 0x00000020: "DRV_FAULT",
    0x00000040: "MISSING_INPUT", 0x00000100: "DC_BUS_OVER_VOLTAGE",
    0x00000200: "DC_BUS_UNDER_VOLTAGE", 0x00000400: "DC_BUS_OVER_CURRENT",
    0x00000800: "DC_BUS_OVER_REGEN_CURRENT", 0x00001000: "CURRENT_LIMIT_VIOLATION",
    0x00002000: "MOTOR_OVER_TEMP", 0x00004000: "INVERTER_OVER_TEMP",
    0x00008000: "VELOCITY_LIMIT_VIOLATION", 0x00010000: "POSITION_LIMIT_VIOLATION",
    0x01000000: "WATCHDOG_TIMER_EXPIRED", 0x02000000: "ESTOP_REQUESTED",
    0x04000000: "SPINOUT_DETECTED", 0x08000000: "BRAKE_RESISTOR_DISARMED",
    0x10000000: "THERMISTOR_DISCONNECTED", 0x40000000: "CALIBRATION_ERROR",
}
# firmware 0.5: Axis.Error flags (the heartbeat's axis error)
ERRORS_05 = {
    0x00000001: "INVALID_STATE", 0x00000040: "MOTOR_FAILED",
    0x00000080: "SENSORLESS_ESTIMATOR_FAILED", 0x00000100: "ENCODER_FAILED",
    0x00000200: "CONTROLLER_FAILED", 0x00000800: "WATCHDOG_TIMER_EXPIRED",
    0x00001000: "MIN_ENDSTOP_PRESSED", 0x00002000: "MAX_ENDSTOP_PRESSED",
    0x00004000: "ESTOP_REQUESTED", 0x00020000: "HOMING_WITHOUT_ENDSTOP",
    0x00040000: "OVER_TEMP", 0x00080000: "UNKNOWN_POSITION",
}
WATCHDOG_EXPIRED = {"0.5": 0x00000800, "0.6": 0x01000000}
ESTOP_REQUESTED = {"0.5": 0x00004000, "0.6": 0x02000000}
DRIVE_FAULT = {"0.5": 0x00000040, "0.6": 0x00000020}  # MOTOR_FAILED, DRV_FAULT
FIRMWARES = ("0.5", "0.6")


def error_names(code: int, firmware: str = "0.6") -> list[str]:
    """The names of the error flags set in ``code`` (unknown bits as hex)."""
    table = ERRORS_06 if firmware == "0.6" else ERRORS_05
    out = [name for bit, name in table.items() if code & bit]
    unknown = code & ~sum(table)
    if unknown:
        out.append(f"0x{unknown:08x}")
    return out


@cache
def database(firmware: str = "0.6") -> Any:
    """The CANSimple messages of ``firmware`` (a cantools database)."""
    import cantools

    if firmware not in FIRMWARES:
        raise ValueError(f"ODrive firmware must be one of {', '.join(FIRMWARES)}, "
                         f"got {firmware!r}")
    return cantools.database.load_file(
        str(Path(__file__).with_name(f"odrive_cansimple_{firmware}.dbc")))


def frame_id(node_id: int, command: int) -> int:
    """The arbitration id of ``command`` for ``node_id`` (0-63)."""
    if not 0 <= node_id <= MAX_NODE:
        raise ValueError(f"an ODrive node id is 0-63, got {node_id}")
    return (node_id << NODE_BITS) | command


def split_id(arbitration_id: int) -> tuple[int, int]:
    """``(node_id, command)`` of an arbitration id."""
    return arbitration_id >> NODE_BITS, arbitration_id & ((1 << NODE_BITS) - 1)


def _message(command: Command, firmware: str) -> Any:
    name = MESSAGES[firmware].get(command) if firmware in MESSAGES else None
    if name is None:
        raise ValueError(f"ODrive firmware {firmware} has no {command.name} message")
    return database(firmware).get_message_by_name(name)


FLOATS = {  # the messages of every period: IEEE floats from bit 0, the same on 0.5 and 0.6,
    # packed here by hand (cantools took tens of microseconds each; tests check it agrees)
    Command.SET_INPUT_TORQUE: ("Input_Torque",),
    Command.GET_ENCODER_ESTIMATES: ("Pos_Estimate", "Vel_Estimate"),
    Command.GET_IQ: ("Iq_Setpoint", "Iq_Measured"),
}
_FLOAT_FORMATS = {1: struct.Struct("<f4x"), 2: struct.Struct("<ff")}


def encode(node_id: int, command: Command, firmware: str = "0.6", **signals: float
           ) -> tuple[int, bytes]:
    """``(arbitration id, data)`` of one message of ``firmware``."""
    names = FLOATS.get(command)
    if names is not None and len(signals) == len(names) and firmware in MESSAGES:
        try:
            data = _FLOAT_FORMATS[len(names)].pack(*(signals[n] for n in names))
        except (KeyError, OverflowError, struct.error) as exc:
            raise ValueError(f"{command.name}: {exc}") from None
        return frame_id(node_id, command), data
    message = _message(command, firmware)
    data = message.encode(signals, scaling=True, padding=False, strict=True) if \
        message.signals else bytes(message.length)
    return frame_id(node_id, command), bytes(data)


def decode(arbitration_id: int, data: bytes, firmware: str = "0.6"
           ) -> tuple[int, Command, dict[str, float]]:
    """``(node_id, command, signals)`` of a frame of ``firmware``; ValueError for a command
    co3mandr does not read on that firmware or a frame too short for its message."""
    node, raw = split_id(arbitration_id)
    names = FLOATS.get(raw)  # type: ignore[call-overload]
    if names is not None and firmware in MESSAGES and len(data) >= 4 * len(names):
        values = struct.unpack_from("<" + "f" * len(names), data)
        return node, Command(raw), {n: float(v) for n, v in zip(names, values, strict=True)}
    try:
        command = Command(raw)
        message = _message(command, firmware)
    except ValueError:
        raise ValueError(f"CANSimple command 0x{raw:02x} is not one co3mandr reads on "
                         f"firmware {firmware}") from None
    needed = max((s.start + s.length + 7) // 8 for s in message.signals) if \
        message.signals else 0
    if len(data) < needed:
        raise ValueError(f"{message.name} needs {needed} bytes, got {len(data)}")
    signals = message.decode(bytes(data).ljust(message.length, b"\0"), decode_choices=False)
    return node, command, {k: float(v) for k, v in signals.items()}
