"""The module's CAN bus, pure and in process: the sensor node's frames against its DBC, the bus
budget, the emulated bus as a bus (every node hears every frame, a listen-only node included),
one shared bus per channel, and the can-sensor backend's Seq and faults."""

from __future__ import annotations

import itertools
import math
import struct
import time
from collections.abc import Callable

import can
import pytest

from agents.can.bus import open_shared
from agents.can.sensors import CanSensors
from runtime.can_udp import UdpCanBus
from schemas.can import sensor_node
from schemas.can.budget import LOAD_MAX, frame_bits, module_traffic, rig_buses
from schemas.can.sensor_node import Message
from schemas.errors import RigError
from schemas.rig import Rig
from schemas.rigfile import rig_from_dict
from tests.support.rigs import PAPER_RIG

_channels = itertools.count()


# ---------------------------------------------------------------- the sensor node's frames


@pytest.mark.parametrize(("tension", "yaw", "roll", "pitch"), [
    (0.0, 0.0, 0.0, 0.0), (123.44, 1.0, -0.5, 3.0), (-10485.74, -math.pi + 1e-3, math.pi, -1.5),
    (10485.74, 2.5, -2.5, 1.5707), (0.02, 1e-3, -1e-3, 0.0),
])
def test_a_sample_reads_as_its_dbc_says(tension: float, yaw: float, roll: float,
                                       pitch: float) -> None:
    """Our packing of a Sample, read by the DBC (cantools), range ends included; and our
    decoder reads what the DBC encodes."""
    db = sensor_node.database()
    data = sensor_node.pack_sample(9, tension, yaw, roll, pitch)
    by_dbc = db.get_message_by_name("Sample").decode(data)
    assert by_dbc["Seq"] == 9
    assert by_dbc["Tension"] == pytest.approx(tension, abs=0.01)
    for name, angle in (("Yaw", yaw), ("Roll", roll), ("Pitch", pitch)):
        assert by_dbc[name] == sensor_node.angle_to_counts(angle)
    encoded = db.get_message_by_name("Sample").encode(by_dbc)
    node, s = sensor_node.decode(sensor_node.frame_id(40, Message.SAMPLE), encoded)
    assert node == 40 and isinstance(s, sensor_node.Sample)
    step = 2 * math.pi / 4096
    assert s.tension == pytest.approx(tension, abs=0.01)
    for got, angle in ((s.yaw, yaw), (s.roll, roll), (s.pitch, pitch)):
        assert math.remainder(got - angle, 2 * math.pi) == pytest.approx(0.0, abs=step / 2)


def test_no_reading_is_its_own_value() -> None:
    data = sensor_node.pack_sample(1, math.nan, 0.0, 0.0, 0.0)
    assert sensor_node.database().decode_message("Sample", data)["Tension"] == \
        pytest.approx(sensor_node.TENSION_NONE * 0.02)
    _, s = sensor_node.decode(sensor_node.frame_id(32, Message.SAMPLE), data)
    assert isinstance(s, sensor_node.Sample) and math.isnan(s.tension)
    _, low = sensor_node.decode(32 << 5 | 1, sensor_node.pack_sample(1, -1e9, 0, 0, 0))
    assert isinstance(low, sensor_node.Sample) and low.tension == pytest.approx(-10485.74)


def test_drum_imu_status_read_as_their_dbc_says() -> None:
    db = sensor_node.database()
    drum = db.get_message_by_name("Drum").decode(sensor_node.pack_drum(3, -2**31, 8388.607))
    assert drum == {"Seq": 3, "Count": -2**31, "Speed": pytest.approx(8388.607)}
    imu = db.get_message_by_name("Imu").decode(sensor_node.pack_imu(4, (0.0, -9.81, 65.534)))
    assert imu == {"Seq": 4, "Accel_X": 0.0, "Accel_Y": pytest.approx(-9.81, abs=0.001),
                   "Accel_Z": pytest.approx(65.534)}
    status = sensor_node.Status(0x22, (1, 3), 1000, 65535)
    data = sensor_node.pack_status(status)
    assert db.get_message_by_name("Status").decode(data) == {
        "Faults": 0x22, "Firmware_Major": 1, "Firmware_Minor": 3, "Rate": 1000, "Lost": 65535}
    _, back = sensor_node.decode(sensor_node.frame_id(33, Message.STATUS), data)
    assert back == status and back.fault_names() == ["yaw encoder", "IMU"]
    for message in db.messages:  # our ids are the DBC's
        assert int(Message[message.name.upper()]) == message.frame_id


def test_sensor_node_frames_refuse_what_they_are_not() -> None:
    with pytest.raises(ValueError, match="8 bytes"):
        sensor_node.decode(32 << 5 | 1, b"\x00")
    with pytest.raises(ValueError, match="not one of co3mandr's"):
        sensor_node.decode(32 << 5 | 9, bytes(8))
    with pytest.raises(ValueError, match="0-63"):
        sensor_node.frame_id(64, Message.SAMPLE)


# ---------------------------------------------------------------- the bus budget


def test_frame_bits_worst_case() -> None:
    # Davis et al. 2007: 135 bits for 8 bytes with an 11-bit id, 160 with a 29-bit one
    assert frame_bits(8) == 135 and frame_bits(8, extended=True) == 160
    assert frame_bits(0) == 34 + 13 + 8 and frame_bits(6) == 115


def test_module_traffic_at_1_khz() -> None:
    mit = module_traffic("m", "mit", {}, 1000.0, reply_bytes=8)
    # command, reply, Sample and Drum each millisecond; the IMU at 100 Hz, Status at 10 Hz
    assert mit.bits_per_second == pytest.approx(135 * (4000 + 110))
    no_drum = module_traffic("m", "mit", {"drum": "drive"}, 1000.0, reply_bytes=6)
    assert no_drum.bits_per_second == pytest.approx(135 * (2000 + 110) + 115 * 1000)
    odrive = module_traffic("m", "odrive", {"sensors": "sim"}, 1000.0)
    # the encoder estimates at 100 Hz: the drum is the sensor node's (1 kHz with drum = "drive")
    assert odrive.bits_per_second == pytest.approx(135 * (2000 + 100 + 10))


def test_the_rig_file_refuses_a_bus_over_its_budget() -> None:
    import tomllib

    data = tomllib.loads(PAPER_RIG.read_text())
    for m in data["modules"]:
        m["hardware"] = {"backend": "mit-can", "channel": "can0", "model": "ak80-9"}
        m["computer"] = "left" if m["id"].startswith("left") else "right"
    with pytest.raises(RigError, match=r"can0 \(socketcan\) of left.*left-up, left-low take "
                                       r"111% .*over the 80%"):
        rig_from_dict(data)
    for i, m in enumerate(data["modules"]):  # a bus each: 55 % each
        m["hardware"]["channel"] = f"can{i}"
    rig = rig_from_dict(data)
    loads = {b.name: b.load for b in rig_buses(rig)}
    assert len(loads) == 4 and all(0.5 < x < LOAD_MAX for x in loads.values()), loads


# ---------------------------------------------------------------- the emulated bus


def test_the_emulated_bus_carries_every_frame_to_every_node() -> None:
    hub = UdpCanBus("listen:udp/127.0.0.1:0")
    a = UdpCanBus(hub.endpoint)
    b = UdpCanBus(hub.endpoint)
    quiet = UdpCanBus(hub.endpoint)  # listen-only: it only says hello
    try:
        for _ in range(50):  # the hub learns its nodes from their hellos
            hub.recv(0.01)
            if len(hub._peers) == 3:
                break
        a.send(can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False))
        seen_hub = hub.recv(1.0)
        assert seen_hub is not None and seen_hub.arbitration_id == 0x123
        for node in (b, quiet):  # relayed by the hub
            msg = node.recv(1.0)
            assert msg is not None and msg.arbitration_id == 0x123
            assert bytes(msg.data) == b"\x01\x02"
        assert a.recv(0.05) is None  # a node does not hear itself
        hub.send(can.Message(arbitration_id=0x7, data=b"", is_extended_id=False))
        for node in (a, b, quiet):
            msg = node.recv(1.0)
            assert msg is not None and msg.arbitration_id == 0x7
        assert hub.frames_relayed == 1 and hub.garbage == 0
    finally:
        for bus in (hub, a, b, quiet):
            bus.shutdown()


def test_a_periods_frames_go_together_and_arrive_one_by_one() -> None:
    """The hub's step sends its frames in one datagram (here eight: 104 bytes); each node reads
    every one of them, in order (a 64-byte read once lost such datagrams whole)."""
    hub = UdpCanBus("listen:udp/127.0.0.1:0")
    node = UdpCanBus(hub.endpoint)
    try:
        for _ in range(50):
            hub.recv(0.01)
            if hub._peers:
                break
        frames = [can.Message(arbitration_id=k, data=bytes([k] * 8), is_extended_id=False)
                  for k in range(8)]
        hub.send_all(frames)
        got = [node.recv(1.0) for _ in frames]
        assert [(m.arbitration_id, bytes(m.data)) for m in got if m is not None] == \
            [(k, bytes([k] * 8)) for k in range(8)]
        assert node.recv(0.05) is None and node.garbage == 0
    finally:
        hub.shutdown()
        node.shutdown()


def test_modules_of_one_process_share_one_bus_per_channel() -> None:
    channel = f"shared-{next(_channels)}"
    drive_end = can.Bus(interface="virtual", channel=channel)
    one = open_shared("virtual", channel, 1_000_000)
    try:
        assert open_shared("virtual", channel, 1_000_000) is one
        with pytest.raises(ValueError, match="open at 1000000 bit/s, asked for 500000"):
            open_shared("virtual", channel, 500_000)
        node = one.port(lambda m: m.arbitration_id >> 5 == 40)
        drives = [one.port(), one.port()]
        drive_end.send(can.Message(arbitration_id=40 << 5 | 1, data=bytes(8),
                                   is_extended_id=False))
        drive_end.send(can.Message(arbitration_id=0, data=bytes(6), is_extended_id=False))
        got = node.recv(1.0)
        assert got is not None and got.arbitration_id == 40 << 5 | 1  # its node's alone
        for port in drives:  # every other frame to each drive
            msg = port.recv(1.0)
            assert msg is not None and msg.arbitration_id == 0
        assert node.recv(0.05) is None and drives[0].recv(0.0) is None
        drives[0].send(can.Message(arbitration_id=5, data=bytes(8), is_extended_id=False))
        sent = drive_end.recv(1.0)
        assert sent is not None and sent.arbitration_id == 5
        assert one.stats()["can_bus_frames"] == 3.0
        assert one.stats()["can_bus_bits"] == 135 + 115 + 135
    finally:
        for port in [*one.claimed, *one.others]:
            port.close()
        drive_end.shutdown()
    again = open_shared("virtual", channel, 500_000)  # closed with its last port: anew
    assert again is not one
    again.port().close()


def test_each_drive_reads_its_own_replies_and_every_stray_frame() -> None:
    """Drive ports that claim their own replies (issue 33, as CanHardware's do) get those
    alone; a sensor node's frames go to its port alone, even where a drive's claim would take
    them too (the sensor claims come first); what nobody claims (a stranger's reply, an error
    frame) goes to every drive's port, as every node on a bus sees it."""
    channel = f"claims-{next(_channels)}"
    device_end = can.Bus(interface="virtual", channel=channel)
    bus = open_shared("virtual", channel, 1_000_000)
    def reply_of(n: int, size: int | None = None) -> Callable[[can.Message], bool]:
        return lambda m: (not m.is_error_frame and m.arbitration_id == 0 and len(m.data) > 0
                          and m.data[0] == n and size in (None, len(m.data)))

    drives = [bus.port(reply_of(n), strays=True) for n in (1, 2)]
    node = bus.port(reply_of(2, 8))
    try:
        for first, size in ((1, 6), (2, 6), (2, 8), (9, 6)):  # 2 with 8 bytes: the node's
            device_end.send(can.Message(arbitration_id=0, data=bytes([first] * size),
                                        is_extended_id=False))
        device_end.send(can.Message(is_error_frame=True))
        seen: list[list[tuple[int, int]]] = [[], [], []]
        for _ in range(20):
            for port, got in zip([*drives, node], seen, strict=True):
                msg = port.recv(0.05)
                if msg is not None:
                    got.append((-1, 0) if msg.is_error_frame else (msg.data[0], len(msg.data)))
        assert seen[0] == [(1, 6), (9, 6), (-1, 0)]
        assert seen[1] == [(2, 6), (9, 6), (-1, 0)]
        assert seen[2] == [(2, 8)]
    finally:
        for port in [*drives, node]:
            port.close()
        device_end.shutdown()


def test_can_sensor_counts_gaps_reads_the_drum_and_names_faults(paper_rig: Rig) -> None:
    channel = f"sensors-{next(_channels)}"
    node_end = can.Bus(interface="virtual", channel=channel)
    spec = paper_rig.modules[0]
    sensors = CanSensors(paper_rig, spec, None, {  # type: ignore[arg-type]
        "interface": "virtual", "channel": channel, "drum_counts": 4096})
    sensors.open()

    def put(message: Message, data: bytes) -> None:
        node_end.send(can.Message(arbitration_id=sensor_node.frame_id(32, message), data=data,
                                  is_extended_id=False))

    try:
        assert sensors.node_id == 32  # the rig's first module
        put(Message.DRUM, sensor_node.pack_drum(1, 2048, -1.5))
        put(Message.SAMPLE, sensor_node.pack_sample(1, 50.0, 0.1, 0.0, -0.2))
        frame = sensors.read(1.0)
        assert frame is not None and frame.load_cell == pytest.approx(50.0)
        assert frame.drum_angle == pytest.approx(math.pi) and frame.drum_speed == -1.5
        assert frame.fault == ""
        put(Message.STATUS, sensor_node.pack_status(sensor_node.Status(0x01, (1, 0), 1000, 0)))
        put(Message.SAMPLE, sensor_node.pack_sample(4, math.nan, 0.1, 0.0, -0.2))  # 2 lost
        frame = sensors.read(1.0)
        assert frame is not None and math.isnan(frame.load_cell)
        assert frame.fault == "sensor: the sensor node reports load cell"
        assert math.isnan(frame.drum_angle)  # no Drum of this Seq
        c = sensors.counts()
        assert (c["sensor_samples"], c["sensor_gaps"], c["sensor_drum_missed"]) == (2, 2, 1)
        assert frame.t == pytest.approx(time.monotonic(), abs=0.5)  # no Time: when read
        put(Message.TIME, sensor_node.pack_time(5, 12.345))  # the sim clock's, of its Seq
        put(Message.SAMPLE, sensor_node.pack_sample(5, 50.0, 0.1, 0.0, -0.2))
        frame = sensors.read(1.0)
        assert frame is not None and frame.t == pytest.approx(12.345)
        put(Message.SAMPLE, sensor_node.pack_sample(6, 50.0, 0.1, 0.0, -0.2))  # no Time of 6
        frame = sensors.read(1.0)
        assert frame is not None and frame.t == pytest.approx(time.monotonic(), abs=0.5)
        t0 = time.monotonic()
        assert sensors.read(0.05) is None and time.monotonic() - t0 >= 0.04
    finally:
        sensors.close()
        node_end.shutdown()


def _serial_frame(msg: can.Message) -> bytes:
    """A frame in python-can's serial framing (can/interfaces/serial/serial_can.py): 0xAA,
    the time in ms, the length, the id (little endian), the data, 0xBB."""
    return bytes([0xAA]) + struct.pack("<I", 0) + bytes([len(msg.data)]) + \
        struct.pack("<I", msg.arbitration_id) + bytes(msg.data) + bytes([0xBB])


def test_a_sensor_node_on_a_serial_port(paper_rig: Rig) -> None:
    """A board without a CAN controller sends the same frames over a USB CDC port in
    python-can's serial framing: the can-sensor backend reads them through python-can's
    ``serial`` interface (here a pseudo-terminal)."""
    import os
    import tty

    board, port = os.openpty()
    tty.setraw(port)
    sensors = CanSensors(paper_rig, paper_rig.modules[1], None, {  # type: ignore[arg-type]
        "interface": "serial", "channel": os.ttyname(port)})
    sensors.open()
    try:
        for seq in (1, 2):
            os.write(board, _serial_frame(can.Message(
                arbitration_id=sensor_node.frame_id(33, Message.DRUM),
                data=sensor_node.pack_drum(seq, 16384, 0.5))))
            os.write(board, _serial_frame(can.Message(
                arbitration_id=sensor_node.frame_id(33, Message.SAMPLE),
                data=sensor_node.pack_sample(seq, 75.5, -0.3, 0.0, 0.4))))
        frames = [sensors.read(2.0), sensors.read(2.0)]
        assert all(f is not None for f in frames)
        f = frames[-1]
        assert f is not None and f.load_cell == pytest.approx(75.5)
        assert f.drum_angle == pytest.approx(2 * math.pi) and f.drum_speed == 0.5
        assert sensors.counts()["sensor_gaps"] == 0
    finally:
        sensors.close()
        os.close(board)
        os.close(port)


def test_a_time_reads_as_its_dbc_says_and_stamps_the_sample_of_its_seq() -> None:
    """The optional Time (the emulated node's on the sim's clock): its packing by the DBC,
    to the microsecond; the node sends it just before the Sample of the same Seq only when
    timed, and the backend stamps that Sample with it."""
    db = sensor_node.database()
    data = sensor_node.pack_time(200, 1234.567891)
    assert db.get_message_by_name("Time").decode(data) == {"Seq": 200, "Micros": 1234567891}
    _, back = sensor_node.decode(sensor_node.frame_id(32, Message.TIME), data)
    assert back == sensor_node.Time(200, pytest.approx(1234.567891, abs=1e-9))
    from sim.drives import SensorNode

    plain, timed = SensorNode(32, 16384), SensorNode(32, 16384, timed=True)
    reading = (100.0, 0.1, 0.2, 3.0, 0.5, (0.0, 0.0, 9.81))
    assert not any(m.arbitration_id & 0x1F == Message.TIME for m in plain.frames(*reading, 2.5))
    frames = timed.frames(*reading, 2.5)
    kinds = [m.arbitration_id & 0x1F for m in frames]
    assert kinds[-2:] == [Message.TIME, Message.SAMPLE]
    _, t = sensor_node.decode(frames[-2].arbitration_id, bytes(frames[-2].data))
    assert t == sensor_node.Time(timed.seq, 2.5)
