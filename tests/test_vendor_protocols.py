"""The drive protocols against the vendors' own files (``tests/vendor``, with their
repositories and commits): frames that the firmware and the host libraries make, read by our
decoders, and our frames read by theirs, range ends included.

- MIT: Ben Katz's motorcontrol firmware (its ``pack_reply``, ``unpack_cmd`` and their
  ``float_to_uint`` / ``uint_to_float``, compiled here with gcc), and the CubeMars AK host
  library TMotorCANControl (``MIT_controller``, ``parse_MIT_message``).
- ODrive 0.5: ODrive's own ``tools/odrive-cansimple.dbc`` (cantools).
- ODrive 0.6: ODrive's generated message table (``can_simple_messages.hpp``, compiled here with
  g++).
"""

from __future__ import annotations

import importlib.util
import math
import re
import shutil
import struct
import subprocess
from pathlib import Path
from types import ModuleType, SimpleNamespace
from typing import Any

import can
import cantools
import pytest

from agents.can.drivers import MitDriver, OdriveDriver
from schemas.can import mit, odrive
from schemas.can.odrive import Command
from schemas.rigfile import load_rig
from tests.support.rigs import PAPER_RIG

VENDOR = Path(__file__).with_name("vendor")
DRIVE = load_rig(PAPER_RIG).modules[0].drive
# motorcontrol's ranges as its flash holds them for the mini cheetah actuator (user_config.h
# reads them from flash; can.h's commented defaults): I_MAX*KT*GR = 40 * 0.05 * 9 = 18 N m
FIRMWARE_CONFIG = {"P_MIN": -12.5, "P_MAX": 12.5, "V_MIN": -65.0, "V_MAX": 65.0,
                   "KP_MAX": 500.0, "KD_MAX": 5.0, "I_MAX": 40.0, "KT": 0.05, "GR": 9.0}
MINI = mit.DRIVE_MODELS["mini-cheetah"].ranges


def _function(source: str, name: str) -> str:
    """The text of C function ``name`` in ``source`` (its signature to its closing brace),
    without its ``//`` comments (one of them holds an unmatched brace)."""
    source = re.sub(r"//[^\n]*", "", source)
    match = re.search(rf"^[\w ]+\b{name}\([^)]*\)\s*\{{", source, re.M)
    assert match, f"no function {name} in the vendor's file"
    depth, i = 0, match.end() - 1
    while True:
        depth += {"{": 1, "}": -1}.get(source[i], 0)
        i += 1
        if depth == 0:
            return source[match.start():i]


def _compiler(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        pytest.fail(f"{name} is needed to compile the vendor's code (tests/vendor)")
    return path


@pytest.fixture(scope="module")
def motorcontrol(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """motorcontrol's pack_reply and unpack_cmd, compiled into a filter: ``reply p v t vb``
    prints the 7 reply bytes in hex, ``cmd HEX`` the 5 decoded command fields."""
    can_c = (VENDOR / "motorcontrol" / "can.c").read_text()
    math_c = (VENDOR / "motorcontrol" / "math_ops.c").read_text()
    can_h = (VENDOR / "motorcontrol" / "can.h").read_text()
    defines = "\n".join(line for line in can_h.splitlines()
                        if re.match(r"#define (VB_MIN|VB_MAX|SENSE_BUFFER|KP_MIN|KD_MIN)\b",
                                    line))
    config = "\n".join(f"#define {k} {v}f" for k, v in FIRMWARE_CONFIG.items())
    program = f"""
#include <stdint.h>
#include <stdio.h>
#include <string.h>
typedef struct {{ uint8_t data[8]; }} CANTxMessage;
typedef struct {{ uint8_t data[8]; }} CANRxMessage;
{defines}
{config}
{_function(math_c, "float_to_uint")}
{_function(math_c, "uint_to_float")}
{_function(can_c, "pack_reply")}
{_function(can_c, "unpack_cmd")}
int main(void) {{
    char kind[8];
    while (scanf("%7s", kind) == 1) {{
        if (!strcmp(kind, "reply")) {{
            float p, v, t, vb; CANTxMessage m = {{{{0}}}};
            if (scanf("%f %f %f %f", &p, &v, &t, &vb) != 4) return 1;
            pack_reply(&m, 5, p, v, t, vb);
            for (int i = 0; i < 7; i++) printf("%02x", m.data[i]);
            printf("\\n");
        }} else {{
            CANRxMessage m; float c[5]; unsigned b;
            for (int i = 0; i < 8; i++) {{ if (scanf("%2x", &b) != 1) return 1; m.data[i] = b; }}
            unpack_cmd(m, c);
            printf("%.9g %.9g %.9g %.9g %.9g\\n", c[0], c[1], c[2], c[3], c[4]);
        }}
        fflush(stdout);
    }}
    return 0;
}}
"""
    folder = tmp_path_factory.mktemp("motorcontrol")
    (folder / "harness.c").write_text(program)
    subprocess.run([_compiler("gcc"), "-O1", "-o", str(folder / "harness"),
                    str(folder / "harness.c")], check=True, capture_output=True, timeout=60)
    return folder / "harness"


def _run(binary: Path, lines: list[str]) -> list[str]:
    out = subprocess.run([str(binary)], input="\n".join(lines) + "\n", text=True,
                         capture_output=True, check=True, timeout=30)
    return out.stdout.split("\n")[:-1]


LSB = {name: 2.0 * getattr(MINI, name) / ((1 << bits) - 1)
       for name, bits in (("p_max", 16), ("v_max", 12), ("t_max", 12))}


def test_motorcontrol_replies_are_read_to_their_last_bit(motorcontrol: Path) -> None:
    """The firmware's 7-byte replies (bus voltage in byte 6), range ends included: our
    decoder reads each field to within one step of the firmware's bits (it truncates)."""
    cases = [(0.0, 0.0, 0.0, 24.0), (12.5, 65.0, 18.0, 40.0), (-12.5, -65.0, -18.0, 0.0),
             (1.234, -7.5, 3.3, 12.6), (-0.001, 0.02, -17.99, 39.9)]
    lines = _run(motorcontrol, [f"reply {p} {v} {t} {vb}" for p, v, t, vb in cases])
    for (p, v, t, vb), line in zip(cases, lines, strict=True):
        data = bytes.fromhex(line)
        assert len(data) == 7
        reply = mit.unpack_reply(data, MINI)
        assert reply.node_id == 5
        assert reply.position == pytest.approx(p, abs=LSB["p_max"])
        assert reply.velocity == pytest.approx(v, abs=LSB["v_max"])
        assert reply.torque == pytest.approx(t, abs=LSB["t_max"])
        assert reply.bus_voltage == pytest.approx(vb, abs=40.0 / 255)
        assert reply.temperature is None and reply.error is None


def test_motorcontrol_reads_our_commands(motorcontrol: Path) -> None:
    """Our 8-byte commands, decoded by the firmware's unpack_cmd, give what we meant (to one
    step of each field) and exactly what our own decoder says the bits are."""
    commands = [mit.MitCommand(), mit.MitCommand(torque=18.0), mit.MitCommand(torque=-18.0),
                mit.MitCommand(position=12.5, velocity=-65.0, kp=500.0, kd=5.0, torque=1.0),
                mit.MitCommand(position=-3.2, kp=50.0, kd=1.0),
                mit.MitCommand(torque=0.4321)]
    frames = [mit.pack_command(c, MINI)[0] for c in commands]
    lines = _run(motorcontrol, [f"cmd {f.hex()}" for f in frames])
    for c, frame, line in zip(commands, frames, lines, strict=True):
        p, v, kp, kd, t = (float(x) for x in line.split())
        ours = mit.unpack_command(frame, MINI)
        for theirs, mine, meant, step in ((p, ours.position, c.position, LSB["p_max"]),
                                          (v, ours.velocity, c.velocity, LSB["v_max"]),
                                          (kp, ours.kp, c.kp, 500.0 / 4095),
                                          (kd, ours.kd, c.kd, 5.0 / 4095),
                                          (t, ours.torque, c.torque, LSB["t_max"])):
            assert theirs == pytest.approx(mine, abs=1e-4)  # float32 against our double
            assert theirs == pytest.approx(meant, abs=step / 2 + 1e-4)


def _tmotor() -> ModuleType:
    spec = importlib.util.spec_from_file_location(
        "vendor_mit_can", VENDOR / "tmotorcancontrol" / "mit_can.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("model", ["AK80-9", "AK10-9", "AK60-6", "AK70-10", "AK80-6",
                                   "AK80-64"])
def test_ak_models_have_the_host_librarys_ranges(model: str) -> None:
    """Each AK model's ranges are TMotorCANControl's, and its replies have 8 bytes."""
    params = _tmotor().MIT_Params[model]
    ours = mit.DRIVE_MODELS[model.lower()]
    assert (ours.ranges.p_max, ours.ranges.v_max, ours.ranges.kp_max, ours.ranges.kd_max,
            ours.ranges.t_max) == (params["P_max"], params["V_max"], params["Kp_max"],
                                   params["Kd_max"], params["T_max"])
    assert ours.reply_bytes == 8 and "TMotorCANControl" in ours.source


def test_ak_replies_and_commands_against_the_host_library() -> None:
    """An AK drive's 8-byte reply (temperature, error code) as our emulated drive makes it,
    read by TMotorCANControl's parse_MIT_message and by ours alike; the library's commands
    read by our decoder as the library meant them."""
    vendor = _tmotor()
    r = mit.DRIVE_MODELS["ak80-9"].ranges
    for p, v, t, temp, err in ((0.5, -2.0, 3.0, 41, 0), (12.5, 50.0, 18.0, 90, 1),
                               (-12.5, -50.0, -18.0, 0, 6)):
        data, _ = mit.pack_reply(mit.MitReply(1, p, v, t, temperature=temp, error=err), r, 8)
        theirs = vendor.CAN_Manager.parse_MIT_message(SimpleNamespace(debug=False), data,
                                                      "AK80-9")
        ours = mit.unpack_reply(data, r)
        assert (theirs.temperature, theirs.error) == (temp, err) == \
            (ours.temperature, ours.error)
        assert theirs.position == pytest.approx(ours.position)
        assert theirs.velocity == pytest.approx(ours.velocity)
        assert theirs.current == pytest.approx(ours.torque)  # the library's "current" is N m
        assert ours.position == pytest.approx(p, abs=25 / 65535)
    sent: list[bytes] = []
    host = SimpleNamespace(send_MIT_message=lambda _id, data: sent.append(bytes(data)))
    for p, v, kp, kd, i in ((0.0, 0.0, 0.0, 0.0, 0.0), (1.0, -3.0, 20.0, 0.5, 4.0),
                            (-12.5, -50.0, 0.0, 0.0, -18.0)):
        vendor.CAN_Manager.MIT_controller(host, 1, "AK80-9", p, v, kp, kd, i)
        c = mit.unpack_command(sent[-1], r)
        # the library truncates and keeps two steps off the top of each range
        assert c.position == pytest.approx(p, abs=2 * 25 / 65535)
        assert c.velocity == pytest.approx(v, abs=2 * 100 / 4095)
        assert c.kp == pytest.approx(kp, abs=2 * 500 / 4095)
        assert c.kd == pytest.approx(kd, abs=2 * 5 / 4095)
        assert c.torque == pytest.approx(i, abs=2 * 36 / 4095)


def test_an_ak_drives_error_code_faults_the_module_by_name() -> None:
    """The MIT driver takes an 8-byte reply with an error code as a fault that names it."""
    bus = can.Bus(interface="virtual", channel="vendor-ak", receive_own_messages=False)
    drive_end = can.Bus(interface="virtual", channel="vendor-ak")
    try:
        r = mit.DRIVE_MODELS["ak80-9"].ranges
        driver = MitDriver(bus, 1, DRIVE, r)
        data, _ = mit.pack_reply(mit.MitReply(1, 0.1, 0.0, 0.0, temperature=70, error=2), r, 8)
        drive_end.send(can.Message(arbitration_id=0, data=data, is_extended_id=False))
        for _ in range(100):
            driver.receive(0.0)
            if driver.state.counts.replies:
                break
        assert driver.state.temperature == 70.0
        assert driver.state.fault == "drive: MIT drive 1 reports over current (code 2)"
    finally:
        bus.shutdown()
        drive_end.shutdown()


# ---------------------------------------------------------------- ODrive firmware 0.5


def _vendor_05() -> Any:
    return cantools.database.load_file(str(VENDOR / "odrive" / "odrive-cansimple.dbc"))


def _float_bits(x: float) -> int:
    return int(struct.unpack("<I", struct.pack("<f", x))[0])


def _value(message: Any, name: str, raw: float) -> float:
    """A decoded signal of ODrive's 0.5 DBC as the firmware means it: the file declares some
    of its float signals as such (SIG_VALTYPE_) and leaves others 32-bit integers, whose bits
    are the float."""
    if message.get_signal_by_name(name).is_float or message.get_signal_by_name(name).length \
            != 32 or name not in FLOAT_SIGNALS:
        return raw
    return float(struct.unpack("<f", struct.pack("<I", int(raw)))[0])


FLOAT_SIGNALS = {"Input_Torque", "Input_Pos", "Pos_Estimate", "Vel_Estimate", "Iq_Setpoint",
                 "Iq_Measured", "Bus_Voltage", "Bus_Current"}


@pytest.mark.parametrize(("command", "signals"), [
    (Command.SET_INPUT_TORQUE, {"Input_Torque": -1.75}),
    (Command.SET_AXIS_STATE, {"Axis_Requested_State": 8}),
    (Command.SET_CONTROLLER_MODE, {"Control_Mode": 1, "Input_Mode": 1}),
    (Command.SET_INPUT_POS, {"Input_Pos": 12.25, "Vel_FF": -32.768, "Torque_FF": 32.767}),
    (Command.CLEAR_ERRORS, {}),
])
def test_our_05_frames_read_by_odrives_own_dbc(command: Command, signals: dict[str, float]
                                               ) -> None:
    """Each frame the driver sends to a 0.5 axis, decoded by ODrive's DBC for the same node:
    the same length and the same values (Clear_Errors has no data)."""
    node = 3
    arbitration_id, data = odrive.encode(node, command, "0.5", **signals)
    message = _vendor_05().get_message_by_frame_id(arbitration_id)
    assert message.name.startswith(f"Axis{node}_")
    assert len(data) == message.length
    decoded = message.decode(data, decode_choices=False) if message.length else {}
    for name, value in signals.items():
        got = _value(message, name, decoded[name])
        assert got == pytest.approx(value, rel=1e-6)


def test_a_05_heartbeat_with_an_encoder_error_is_an_encoder_error() -> None:
    """A heartbeat that ODrive's DBC makes with the encoder-error flag set (and trajectory
    done) is read as the encoder error it is, by the decoder and by the driver."""
    db = _vendor_05()
    message = db.get_message_by_name("Axis2_Heartbeat")
    data = message.encode({"Axis_Error": 0, "Axis_State": 8, "Motor_Error_Flag": 0,
                           "Encoder_Error_Flag": 1, "Controller_Error_Flag": 0,
                           "Trajectory_Done_Flag": 1})
    node, command, v = odrive.decode(message.frame_id, data, "0.5")
    assert (node, command) == (2, Command.HEARTBEAT)
    assert v["Encoder_Error_Flag"] == 1 and v["Trajectory_Done_Flag"] == 1
    assert v["Motor_Error_Flag"] == 0 and v["Controller_Error_Flag"] == 0
    bus = can.Bus(interface="virtual", channel="vendor-05", receive_own_messages=False)
    drive_end = can.Bus(interface="virtual", channel="vendor-05")
    try:
        driver = OdriveDriver(bus, 2, DRIVE, "0.5", watchdog_timeout=0.05)
        drive_end.send(can.Message(arbitration_id=message.frame_id, data=data,
                                   is_extended_id=False))
        for _ in range(100):
            driver.receive(0.0)
            if driver.state.counts.replies:
                break
        assert driver.state.fault == "drive: ODrive 2 error encoder error"
    finally:
        bus.shutdown()
        drive_end.shutdown()


def test_05_replies_made_by_odrives_dbc_are_read() -> None:
    """Encoder estimates, Iq and bus voltage as ODrive's DBC lays them out (floats as their
    bits), read by our 0.5 decoder."""
    db = _vendor_05()
    for name, values in (("Axis1_Get_Encoder_Estimates", {"Pos_Estimate": -3.5,
                                                           "Vel_Estimate": 0.125}),
                         ("Axis1_Get_Iq", {"Iq_Setpoint": 2.0, "Iq_Measured": -1.5}),
                         ("Axis1_Get_Bus_Voltage_Current", {"Bus_Voltage": 24.5,
                                                            "Bus_Current": 0.75})):
        message = db.get_message_by_name(name)
        data = message.encode({k: v if message.get_signal_by_name(k).is_float else
                               _float_bits(v) for k, v in values.items()})
        _, _, v = odrive.decode(message.frame_id, data, "0.5")
        assert v == pytest.approx(values)


# ---------------------------------------------------------------- ODrive firmware 0.6


@pytest.fixture(scope="module")
def odrive06(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """ODrive's generated 0.6 messages, compiled into a filter: ``enc NAME v...`` prints the
    frame's hex, ``dec NAME HEX`` the fields, for the messages below."""
    fields = {"Get_Version": ["Protocol_Version", "Hw_Version_Major", "Hw_Version_Minor",
                              "Hw_Version_Variant", "Fw_Version_Major", "Fw_Version_Minor",
                              "Fw_Version_Revision", "Fw_Version_Unreleased"],
              "Heartbeat": ["Axis_Error", "Axis_State", "Procedure_Result",
                            "Trajectory_Done_Flag"],
              "Get_Encoder_Estimates": ["Pos_Estimate", "Vel_Estimate"],
              "Get_Iq": ["Iq_Setpoint", "Iq_Measured"],
              "Get_Bus_Voltage_Current": ["Bus_Voltage", "Bus_Current"],
              "Get_Error": ["Active_Errors", "Disarm_Reason"],
              "Set_Input_Torque": ["Input_Torque"], "Set_Axis_State": ["Axis_Requested_State"],
              "Set_Controller_Mode": ["Control_Mode", "Input_Mode"],
              "Set_Input_Pos": ["Input_Pos", "Vel_FF", "Torque_FF"],
              "Clear_Errors": ["Identify"]}
    branches = []
    for name, names in fields.items():
        reads = " ".join(f"double {f}; if (scanf(\"%lf\", &{f}) != 1) return 1; m.{f} = {f};"
                         for f in names)
        prints = " ".join(f'printf("%.9g ", (double)m.{f});' for f in names)
        branches.append(f"""
        if (!strcmp(name, "{name}")) {{
            {name}_msg_t m;
            if (!strcmp(kind, "enc")) {{
                {reads}
                uint8_t buf[64] = {{0}}; m.encode_buf(buf);
                printf("%d ", (int){name}_msg_t::msg_length);
                for (int i = 0; i < {name}_msg_t::msg_length; i++) printf("%02x", buf[i]);
            }} else {{
                uint8_t buf[64] = {{0}}; unsigned b;
                for (int i = 0; i < {name}_msg_t::msg_length; i++) {{
                    if (scanf("%2x", &b) != 1) return 1; buf[i] = b; }}
                m.decode_buf(buf);
                {prints}
            }}
            printf("\\n"); fflush(stdout); continue;
        }}""")
    program = f"""
#include <stdio.h>
#include <string.h>
#include "can_helpers.hpp"
#include "can_simple_messages.hpp"
int main() {{
    char kind[8], name[64];
    while (scanf("%7s %63s", kind, name) == 2) {{
        {"".join(branches)}
        return 2;
    }}
    return 0;
}}
"""
    folder = tmp_path_factory.mktemp("odrive06")
    (folder / "harness.cpp").write_text(program)
    subprocess.run([_compiler("g++"), "-std=c++17", "-O1", "-I", str(VENDOR / "ros_odrive"),
                    "-o", str(folder / "harness"), str(folder / "harness.cpp")],
                   check=True, capture_output=True, timeout=120)
    return folder / "harness"


@pytest.mark.parametrize(("command", "signals"), [
    (Command.SET_INPUT_TORQUE, {"Input_Torque": 0.8125}),
    (Command.SET_AXIS_STATE, {"Axis_Requested_State": 1}),
    (Command.SET_CONTROLLER_MODE, {"Control_Mode": 3, "Input_Mode": 1}),
    (Command.SET_INPUT_POS, {"Input_Pos": -7.5, "Vel_FF": 32.767, "Torque_FF": -32.768}),
    (Command.CLEAR_ERRORS, {"Identify": 0}),
])
def test_our_06_frames_read_by_odrives_generated_table(odrive06: Path, command: Command,
                                                       signals: dict[str, float]) -> None:
    """Each frame the driver sends to a 0.6 axis, decoded by ODrive's generated C++: its
    length is the message's (Clear_Errors: one byte) and every field is what we sent."""
    _, data = odrive.encode(1, command, "0.6", **signals)
    name = odrive.MESSAGES["0.6"][command]
    expected = re.search(rf"struct {name}_msg_t.*?msg_length = (\d+)",
                         (VENDOR / "ros_odrive" / "can_simple_messages.hpp").read_text(),
                         re.S)
    assert expected and len(data) == int(expected.group(1))
    [line] = _run(odrive06, [f"dec {name} {data.hex()}"])
    got = [float(x) for x in line.split()]
    assert got == pytest.approx(list(signals.values()), rel=1e-6, abs=1e-9)


@pytest.mark.parametrize(("name", "values"), [
    ("Heartbeat", [0x01000020, 8, 3, 1]),
    ("Heartbeat", [0, 1, 0, 0]),
    ("Get_Encoder_Estimates", [-12.375, 250.5]),
    ("Get_Iq", [3.25, -60.0]),
    ("Get_Bus_Voltage_Current", [48.5, -2.25]),
    ("Get_Error", [0xFFFFFFFF, 0x40000000]),
    ("Get_Version", [2, 3, 6, 56, 0, 6, 10, 0]),
])
def test_06_frames_of_odrives_generated_table_are_read(odrive06: Path, name: str,
                                                        values: list[float]) -> None:
    """What a 0.6 axis sends, encoded by ODrive's generated C++, read by our decoder."""
    [line] = _run(odrive06, [f"enc {name} " + " ".join(repr(float(v)) for v in values)])
    length, hexdata = line.split()
    command = next(c for c, n in odrive.MESSAGES["0.6"].items() if n == name)
    _, got, v = odrive.decode(odrive.frame_id(4, command), bytes.fromhex(hexdata), "0.6")
    assert got is command and int(length) == len(bytes.fromhex(hexdata))
    message = odrive.database("0.6").get_message_by_name(name)
    assert [v[s.name] for s in message.signals] == pytest.approx(values)
    if name == "Heartbeat":
        assert math.isclose(v["Trajectory_Done_Flag"], values[3])
