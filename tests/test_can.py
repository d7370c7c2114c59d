"""The CAN protocols, their emulated drives and the drivers, over python-can buses.

Byte layouts are checked against frames worked out by hand from each protocol's
documentation; the drivers run against the emulators on python-can's ``virtual`` bus, with the
emulator stepped in the test (no threads, no clocks: ``now`` is given)."""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import struct
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import pytest

from agents.can.drivers import DriveError, MitDriver, OdriveDriver
from agents.can.hardware import CanHardware
from agents.core import AgentCore, Frame
from agents.hardware import HARDWARE, Basic
from runtime.can_udp import (
    CAN_ERR_BUSOFF,
    CAN_ERR_RESTARTED,
    UdpCanBus,
    error_frame,
    pack_frame,
    unpack_frame,
)
from schemas.can import mit, odrive
from schemas.link import FaultKind, SimFault
from schemas.messages import ModuleMode
from schemas.rig import Rig
from sim.drives import MitDrive, Motor, OdriveAxis, OdriveConfig, Output
from sim.service import EmulatedBus, SimProcess, emulated_drive
from sim.world import World

AK80 = mit.DRIVE_MODELS["ak80-9"].ranges
_channels = itertools.count()


@pytest.fixture
def buses() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    channel = f"test-{next(_channels)}"
    host = can.Bus(interface="virtual", channel=channel)
    device = can.Bus(interface="virtual", channel=channel)
    yield host, device
    host.shutdown()
    device.shutdown()


MOTOR = Motor(1.0, 0.5, 2.0)  # the world's motor: 1 rad, 0.5 rad/s, 2 A


def serve(device_bus: can.BusABC, device: MitDrive | OdriveAxis, now: float,
          motor: Motor = MOTOR) -> Output:
    """One period of the emulated drive: take its frames, answer, cyclic messages, output."""
    for _ in range(64):
        msg = device_bus.recv(0.0)
        if msg is None:
            break
        for reply in device.handle(msg, now):
            device_bus.send(reply)
    out = device.output(motor, now)
    if isinstance(device, OdriveAxis):
        for frame in device.cyclic(now):
            device_bus.send(frame)
    return out


# --------------------------------------------------------------------------- MIT bytes


def test_mit_zero_command_by_hand() -> None:
    # mid-range of each field: 32767.5 -> 32768 (0x8000), 2047.5 -> 2048 (0x800); kp = kd = 0
    data, clamped = mit.pack_command(mit.MitCommand(), AK80)
    assert data == bytes.fromhex("8000800000000800") and clamped == 0


def test_mit_range_ends_by_hand() -> None:
    top = mit.MitCommand(position=12.5, velocity=50.0, kp=500.0, kd=5.0, torque=18.0)
    assert mit.pack_command(top, AK80) == (bytes.fromhex("ffffffffffffffff"), 0)
    bottom = mit.MitCommand(position=-12.5, velocity=-50.0, kp=0.0, kd=0.0, torque=-18.0)
    assert mit.pack_command(bottom, AK80) == (bytes(8), 0)


def test_mit_values_outside_the_ranges_are_clamped_and_counted() -> None:
    wild = mit.MitCommand(position=40.0, velocity=-99.0, kp=-1.0, kd=9.0, torque=float("nan"))
    data, clamped = mit.pack_command(wild, AK80)
    assert clamped == 5
    back = mit.unpack_command(data, AK80)
    assert back.position == 12.5 and back.velocity == -50.0 and back.kp == 0.0
    assert back.kd == 5.0 and abs(back.torque) < 0.01  # NaN: no torque


def test_mit_reply_by_hand_and_round_trip() -> None:
    reply = mit.unpack_reply(bytes([3, 0xFF, 0xFF, 0x00, 0x0F, 0xFF]), AK80)
    assert reply.node_id == 3 and reply.position == 12.5
    assert reply.velocity == -50.0 and reply.torque == 18.0
    data, _ = mit.pack_reply(mit.MitReply(7, 1.25, -3.0, 2.5), AK80)
    back = mit.unpack_reply(data, AK80)
    assert back.node_id == 7
    assert back.position == pytest.approx(1.25, abs=25 / 65535)
    assert back.velocity == pytest.approx(-3.0, abs=100 / 4095)
    assert back.torque == pytest.approx(2.5, abs=36 / 4095)
    with pytest.raises(ValueError, match="6, 7 or 8 bytes"):
        mit.unpack_reply(b"\x01\x02", AK80)


# --------------------------------------------------------------------------- ODrive bytes


def test_odrive_frames_by_hand() -> None:
    # node 3, Set_Input_Torque (0x0E): id 3 << 5 | 0x0E = 0x6E; 1.5 f32 = 0x3FC00000, LE
    assert odrive.encode(3, odrive.Command.SET_INPUT_TORQUE, Input_Torque=1.5) == \
        (0x6E, bytes.fromhex("0000c03f00000000"))
    # Set_Axis_State CLOSED_LOOP_CONTROL (8) to node 1: id 0x27
    assert odrive.encode(1, odrive.Command.SET_AXIS_STATE, Axis_Requested_State=8) == \
        (0x27, bytes.fromhex("0800000000000000"))
    node, command, v = odrive.decode(0x61, bytes.fromhex("0000000108000000"))
    assert (node, command) == (3, odrive.Command.HEARTBEAT)
    assert v["Axis_Error"] == 0x01000000 and v["Axis_State"] == 8
    with pytest.raises(ValueError, match="not one co3mandr reads"):
        odrive.decode(0x7F, bytes(8))
    with pytest.raises(ValueError, match="needs 8 bytes"):
        odrive.decode(0x69, bytes(3))  # Get_Encoder_Estimates cut short
    with pytest.raises(ValueError, match="0-63"):
        odrive.frame_id(64, odrive.Command.HEARTBEAT)


def test_odrive_error_names() -> None:
    assert odrive.error_names(0x01000020) == ["DRV_FAULT", "WATCHDOG_TIMER_EXPIRED"]
    assert odrive.error_names(0x800, "0.5") == ["WATCHDOG_TIMER_EXPIRED"]
    assert odrive.error_names(0x80000000 | 0x20) == ["DRV_FAULT", "0x80000000"]


# --------------------------------------------------------------------------- the UDP bus


def test_udp_can_frames_round_trip_and_garbage_is_counted() -> None:
    msg = can.Message(arbitration_id=0x1ABCDE, is_extended_id=True, data=b"\x01\x02\x03")
    back = unpack_frame(pack_frame(msg))
    assert back.arbitration_id == 0x1ABCDE and back.is_extended_id and back.data == b"\x01\x02\x03"
    with pytest.raises(ValueError, match="13 bytes"):
        unpack_frame(b"short")
    hub = UdpCanBus("listen:udp/127.0.0.1:0")
    node = UdpCanBus(hub.endpoint)
    try:
        node.send(can.Message(arbitration_id=0x6E, data=bytes(8), is_extended_id=False))
        got = hub.recv(2.0)
        assert got is not None and got.arbitration_id == 0x6E
        hub.send(can.Message(arbitration_id=0x61, data=b"\x09", is_extended_id=False))
        answer = node.recv(2.0)
        assert answer is not None and answer.data == b"\x09"
        node._sock.sendto(b"not a frame", ("127.0.0.1", int(hub.endpoint.rsplit(":", 1)[1])))
        assert hub.recv(0.2) is None and hub.garbage == 1
    finally:
        node.shutdown()
        hub.shutdown()


def test_udp_bus_off_refuses_to_send_until_restarted() -> None:
    hub = UdpCanBus("listen:udp/127.0.0.1:0")
    node = UdpCanBus(hub.endpoint)
    try:
        node.send(can.Message(arbitration_id=0x6E, data=bytes(8), is_extended_id=False))
        assert hub.recv(2.0) is not None  # the hub knows the node now
        hub.send(error_frame(CAN_ERR_BUSOFF))
        got = node.recv(2.0)
        assert got is not None and got.is_error_frame and node.state is can.BusState.ERROR
        with pytest.raises(can.CanOperationError, match="bus-off"):
            node.send(can.Message(arbitration_id=0x6E, data=bytes(8), is_extended_id=False))
        hub.send(error_frame(CAN_ERR_RESTARTED))
        assert node.recv(2.0) is not None and node.state is can.BusState.ACTIVE
        node.send(can.Message(arbitration_id=0x6E, data=bytes(8), is_extended_id=False))
    finally:
        node.shutdown()
        hub.shutdown()


# --------------------------------------------------------------------------- MIT driver


def test_mit_driver_drives_the_emulated_motor(buses: tuple[can.BusABC, can.BusABC],
                                              paper_rig: Rig) -> None:
    host, device_bus = buses
    drive = paper_rig.modules[0].drive
    device = MitDrive(3, AK80, drive, timeout=0.05)
    driver = MitDriver(host, 3, drive, AK80)
    driver._send(3, mit.ENTER)
    serve(device_bus, device, 0.0)
    assert device.enabled
    for k in range(10):
        driver.command(4.0, False, k * 0.001)
        out = serve(device_bus, device, k * 0.001)
        driver.receive(k * 0.001)
    assert out.current == pytest.approx(4.0, abs=0.02) and not out.brake
    assert driver.state.current == pytest.approx(2.0, abs=0.02)  # the motor's own current
    assert driver.state.velocity == pytest.approx(0.5, abs=0.03)
    assert not driver.state.fault
    # a locked drum: a position hold, which the drive holds
    driver.command(0.0, True, 0.011)
    assert serve(device_bus, device, 0.011).brake
    # commands stop: the drive's timeout holds the drum within its 50 ms
    assert serve(device_bus, device, 0.07).brake
    assert device.timed_out and device.stats.timeouts == 1


def test_mit_driver_start_without_a_drive_says_so(buses: tuple[can.BusABC, can.BusABC],
                                                  paper_rig: Rig) -> None:
    host, _ = buses
    driver = MitDriver(host, 3, paper_rig.modules[0].drive, AK80)
    with pytest.raises(DriveError, match="does not answer motor-mode entry"):
        driver.start(0.0)


# --------------------------------------------------------------------------- ODrive driver


def odrive_pair(buses: tuple[can.BusABC, can.BusABC], rig: Rig, config: OdriveConfig
                ) -> tuple[OdriveDriver, OdriveAxis]:
    drive = rig.modules[0].drive
    axis = OdriveAxis(5, drive, config)
    return OdriveDriver(buses[0], 5, drive), axis


def emulated_pair(buses: tuple[can.BusABC, can.BusABC], rig: Rig, protocol: str
                  ) -> tuple[MitDriver | OdriveDriver, EmulatedBus, World]:
    """The driver of the first module to its emulated drive on the sim's bus, in a world
    holding the payload up (armed: the driver's start, with the bus stepped meanwhile)."""
    world = World(rig, seed=1)
    world.fix_payload(world.position)
    module_id = rig.module_ids[0]
    emulated = EmulatedBus({module_id: emulated_drive(rig, module_id, protocol)}, buses[1])
    drive = rig.modules[0].drive
    driver: MitDriver | OdriveDriver = (MitDriver(buses[0], 1, drive, AK80) if protocol == "mit"
                                        else OdriveDriver(buses[0], 1, drive))
    with running(lambda: emulated.step(world, time.monotonic())):
        driver.start(time.monotonic())
    return driver, emulated, world


def periods(driver: MitDriver | OdriveDriver, emulated: EmulatedBus, world: World, n: int
            ) -> list[int]:
    """``n`` 1 ms periods of command, the bus's step and receive; the replies of each."""
    t0 = time.monotonic()
    replies = []
    for k in range(n):
        now = t0 + k * 0.001
        driver.command(1.0, False, now)
        emulated.step(world, now)
        before = driver.state.counts.replies
        driver.receive(now)
        replies.append(driver.state.counts.replies - before)
    return replies


class _NoBuses:
    """Just enough of a SimProcess for its inject: a world, no emulated buses."""

    _inject_world = SimProcess._inject_world

    def __init__(self, rig: Rig) -> None:
        self.world = World(rig, seed=1)
        self.buses: list[EmulatedBus] = []
        self.rig = rig
        self.invalid: list[tuple[str, str]] = []
        self.bridge = self

    def count_invalid(self, key: str, why: str) -> None:
        self.invalid.append((key, why))


@contextlib.contextmanager
def running(period: Callable[[], object]) -> Iterator[None]:
    """``period()`` every 0.5 ms on a thread of its own meanwhile (a device for what waits
    on the bus)."""
    stop = threading.Event()

    def run() -> None:
        for _ in range(100000):
            if stop.is_set():
                return
            period()
            time.sleep(0.0005)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(timeout=5)


def served(device_bus: can.BusABC, axis: OdriveAxis) -> contextlib.AbstractContextManager[None]:
    """The axis served on a thread of its own meanwhile (for what waits on the bus)."""
    return running(lambda: serve(device_bus, axis, time.monotonic()))


def start_with(driver: OdriveDriver, axis: OdriveAxis, device_bus: can.BusABC) -> None:
    """Run the driver's start with the axis served meanwhile (the driver waits on the bus)."""
    with served(device_bus, axis):
        driver.start(time.monotonic())


@pytest.mark.parametrize(("config", "problem"), [
    (OdriveConfig(enable_watchdog=False), "watchdog is off"),
    (OdriveConfig(watchdog_timeout=0.1), "watchdog timeout is 100 ms"),
])
def test_odrive_start_refuses_an_unsafe_watchdog(buses: tuple[can.BusABC, can.BusABC],
                                                 paper_rig: Rig, config: OdriveConfig,
                                                 problem: str) -> None:
    driver, axis = odrive_pair(buses, paper_rig, config)
    with pytest.raises(DriveError, match=problem):
        start_with(driver, axis, buses[1])
    assert axis.state is odrive.AxisState.IDLE  # never armed


def test_odrive_start_refuses_a_drive_in_error(buses: tuple[can.BusABC, can.BusABC],
                                               paper_rig: Rig) -> None:
    driver, axis = odrive_pair(buses, paper_rig, OdriveConfig())
    axis.inject(0x20)
    with pytest.raises(DriveError, match="error state: DRV_FAULT"):
        start_with(driver, axis, buses[1])


def test_odrive_drives_and_its_watchdog_holds(buses: tuple[can.BusABC, can.BusABC],
                                              paper_rig: Rig) -> None:
    driver, axis = odrive_pair(buses, paper_rig, OdriveConfig())
    start_with(driver, axis, buses[1])
    assert axis.state is odrive.AxisState.CLOSED_LOOP_CONTROL
    t0 = axis.last_frame
    for k in range(20):
        driver.command(3.0, False, t0 + k * 0.001)
        out = serve(buses[1], axis, t0 + k * 0.001)
        driver.receive(t0 + k * 0.001)
    assert out.current == pytest.approx(3.0) and not out.brake
    assert driver.state.current == pytest.approx(2.0)
    assert not driver.state.fault
    out = serve(buses[1], axis, t0 + 0.02 + 0.051)  # the agent died
    assert out.brake
    assert axis.errors == odrive.WATCHDOG_EXPIRED["0.6"]
    axis._next.clear()  # the heartbeat now
    serve(buses[1], axis, t0 + 0.08)
    driver.receive(t0 + 0.08)
    assert "WATCHDOG_TIMER_EXPIRED" in driver.state.fault


# --------------------------------------------------------------------------- bus faults


def armed_mit(buses: tuple[can.BusABC, can.BusABC], rig: Rig) -> tuple[MitDriver, MitDrive]:
    host, device_bus = buses
    drive = rig.modules[0].drive
    device = MitDrive(3, AK80, drive)
    driver = MitDriver(host, 3, drive, AK80, silent_after=20)
    driver._send(3, mit.ENTER)
    serve(device_bus, device, 0.0)
    driver.receive(0.0)
    return driver, device


def test_no_reply_is_a_fault(buses: tuple[can.BusABC, can.BusABC], paper_rig: Rig) -> None:
    driver, _ = armed_mit(buses, paper_rig)
    for k in range(25):  # the drive is gone: nobody serves the bus
        driver.command(1.0, False, k * 0.002)
        driver.receive(k * 0.002)
    assert "no reply from node 3 to 21 commands (40 ms)" in driver.state.fault


def test_late_replies_are_not_a_fault(buses: tuple[can.BusABC, can.BusABC],
                                      paper_rig: Rig) -> None:
    driver, device = armed_mit(buses, paper_rig)
    for k in range(100):  # the drive answers every fifth period, five at once
        driver.command(1.0, False, k * 0.001)
        if k % 5 == 4:
            serve(buses[1], device, k * 0.001)
        driver.receive(k * 0.001)
    assert not driver.state.fault and driver.state.counts.replies >= 95


def test_replies_of_another_node_garbage_and_error_frames_are_ignored(
        buses: tuple[can.BusABC, can.BusABC], paper_rig: Rig) -> None:
    driver, device = armed_mit(buses, paper_rig)
    other, _ = mit.pack_reply(mit.MitReply(9, 5.0, 5.0, 5.0), AK80)
    for k in range(10):
        driver.command(1.0, False, k * 0.001)
        serve(buses[1], device, k * 0.001)
        buses[1].send(can.Message(arbitration_id=0, data=other, is_extended_id=False))
        buses[1].send(can.Message(arbitration_id=0, data=b"\x03\x01", is_extended_id=False))
        buses[1].send(can.Message(arbitration_id=0, is_error_frame=True, is_extended_id=False))
        driver.receive(k * 0.001)
    counts = driver.state.counts
    assert counts.others == 10 and counts.garbage == 10 and counts.error_frames == 10
    assert driver.state.position != pytest.approx(5.0, abs=0.1)  # node 9's reply not taken
    assert not driver.state.fault


def test_bus_off_is_a_fault(paper_rig: Rig) -> None:
    class BusOff(can.BusABC):
        def __init__(self) -> None:
            super().__init__(channel="bus-off")

        def send(self, msg: can.Message, timeout: float | None = None) -> None:
            raise can.CanOperationError("Transmit buffer full: bus-off")

        def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
            return None, False

    bus = BusOff()
    driver = MitDriver(bus, 3, paper_rig.modules[0].drive, AK80)
    driver.command(1.0, False, 0.0)
    assert driver.state.fault.startswith("bus: cannot send to node 3") and \
        "bus-off" in driver.state.fault
    bus.shutdown()


@pytest.mark.parametrize("protocol", ["mit", "odrive"])
@pytest.mark.parametrize(("kind", "count"), [
    (FaultKind.CAN_FOREIGN, "others"), (FaultKind.CAN_GARBAGE, "garbage"),
    (FaultKind.CAN_ERROR_FRAMES, "error_frames"), (FaultKind.CAN_LATE, "replies")])
def test_the_emulated_bus_noise_reaches_the_driver_and_is_ignored(
        buses: tuple[can.BusABC, can.BusABC], paper_rig: Rig, protocol: str, kind: FaultKind,
        count: str) -> None:
    driver, emulated, world = emulated_pair(buses, paper_rig, protocol)
    emulated.inject("left-up", kind, True)
    replies = periods(driver, emulated, world, 60)
    assert getattr(driver.state.counts, count) >= 50, driver.state.counts
    assert not driver.state.fault
    if kind is FaultKind.CAN_LATE:  # the first replies came 5 ms late, then every period
        assert sum(replies[:4]) == 0 and sum(replies[10:]) >= 45


@pytest.mark.parametrize(("protocol", "kind", "reason"), [
    ("mit", FaultKind.CAN_SILENT, "drive: no reply from node 1"),
    ("odrive", FaultKind.CAN_SILENT, "drive: no reply from node 1"),
    ("mit", FaultKind.DRIVE_FAULT, "drive: no reply from node 1"),
    ("odrive", FaultKind.DRIVE_FAULT, "drive: ODrive 1 error DRV_FAULT"),
])
def test_a_silent_or_faulted_emulated_drive_is_a_fault_and_holds_its_drum(
        buses: tuple[can.BusABC, can.BusABC], paper_rig: Rig, protocol: str, kind: FaultKind,
        reason: str) -> None:
    driver, emulated, world = emulated_pair(buses, paper_rig, protocol)
    emulated.inject("left-up", kind, True)
    periods(driver, emulated, world, 150)
    assert driver.state.fault.startswith(reason), driver.state.fault
    assert world.brake[0]  # the drive holds the drum (watchdog, or its fault)


def test_an_injected_bus_fault_needs_an_emulated_drive(paper_rig: Rig) -> None:
    sim = _NoBuses(paper_rig)
    SimProcess.inject(sim, SimFault(module="left-up",  # type: ignore[arg-type]
                                    fault=FaultKind.CAN_SILENT))
    assert sim.invalid == [("co3mandr/paper-planar4/sim/fault",
                            "module 'left-up' has no emulated CAN drive (a can-silent fault "
                            "needs one)")]


def test_odrive_start_clears_a_watchdog_expiry_alone(buses: tuple[can.BusABC, can.BusABC],
                                                     paper_rig: Rig) -> None:
    driver, axis = odrive_pair(buses, paper_rig, OdriveConfig())
    axis.inject(odrive.WATCHDOG_EXPIRED["0.6"])  # what the last agent left, dying
    start_with(driver, axis, buses[1])
    assert axis.state is odrive.AxisState.CLOSED_LOOP_CONTROL and not axis.errors


def test_a_drive_fault_code_is_a_named_fault(buses: tuple[can.BusABC, can.BusABC],
                                             paper_rig: Rig) -> None:
    driver, axis = odrive_pair(buses, paper_rig, OdriveConfig())
    start_with(driver, axis, buses[1])
    t0 = axis.last_frame
    axis.inject(0x20)  # DRV_FAULT
    axis._next.clear()
    driver.command(1.0, False, t0)
    assert serve(buses[1], axis, t0).brake
    driver.receive(t0)
    assert driver.state.fault == "drive: ODrive 5 error DRV_FAULT"


def test_sdo_watchdog_value_is_a_float(buses: tuple[can.BusABC, can.BusABC],
                                       paper_rig: Rig) -> None:
    _, axis = odrive_pair(buses, paper_rig, OdriveConfig(watchdog_timeout=0.04))
    answer = axis._sdo(2)[0]
    _, _, v = odrive.decode(answer.arbitration_id, bytes(answer.data))
    assert struct.unpack("<f", struct.pack("<I", int(v["Value"])))[0] == pytest.approx(0.04)


def test_odrive_start_sets_the_cyclic_rates_and_reads_the_bus_voltage(
        buses: tuple[can.BusABC, can.BusABC], paper_rig: Rig) -> None:
    driver, axis = odrive_pair(buses, paper_rig, OdriveConfig())
    assert axis.config.encoder_rate == 0.01 and axis.config.iq_rate == 0.0  # as shipped
    start_with(driver, axis, buses[1])
    assert axis.config.encoder_rate == 0.001 and axis.config.iq_rate == 0.001
    assert driver.state.bus_voltage == pytest.approx(24.0)


def test_odrive_firmware_05_needs_the_watchdog_it_was_given(
        buses: tuple[can.BusABC, can.BusABC], paper_rig: Rig) -> None:
    drive = paper_rig.modules[0].drive
    axis = OdriveAxis(5, drive, OdriveConfig(firmware="0.5", encoder_rate=0.001,
                                             iq_rate=0.001))
    with pytest.raises(DriveError, match=r"firmware 0\.5.*watchdog_timeout"):
        start_with(OdriveDriver(buses[0], 5, drive, firmware="0.5"), axis, buses[1])
    driver = OdriveDriver(buses[0], 5, drive, firmware="0.5", watchdog_timeout=0.05)
    start_with(driver, axis, buses[1])
    assert axis.state is odrive.AxisState.CLOSED_LOOP_CONTROL
    with pytest.raises(ValueError, match="firmware must be one of"):
        OdriveDriver(buses[0], 5, drive, firmware="0.4")


class Sensors(Basic):
    """The module's sensors, for a CAN backend under test: a frame per read."""

    name = "test-sensors"

    def __init__(self, *_: object) -> None:
        self.t = 0.0

    def open(self) -> None:
        return None

    def read(self, timeout: float) -> Frame:
        self.t += 0.001
        return Frame(100.0, 0.0, 0.5, 10.0, 0.0, 0.0, self.t)

    def write(self, command: object) -> None:
        return None

    def close(self) -> None:
        return None


def test_the_agent_refuses_a_drive_whose_watchdog_is_off_and_says_why(paper_rig: Rig) -> None:
    HARDWARE.register("test-sensors", Sensors)
    channel = f"refuse-{next(_channels)}"
    device_bus = can.Bus(interface="virtual", channel=channel)
    spec = paper_rig.modules[0]
    axis = OdriveAxis(1, spec.drive, OdriveConfig(enable_watchdog=False))
    hardware = CanHardware(paper_rig, spec, None, {  # type: ignore[arg-type]
        "interface": "virtual", "channel": channel, "sensors": "test-sensors", "node_id": 1},
        "odrive")
    try:
        with served(device_bus, axis):
            hardware.open()
            assert hardware.read(0.01) is None  # not armed until it is told to be
            hardware.arm()  # it arms on a thread of its own: no frame until it has tried
            for _ in range(300):  # its sensors answer at once: 3 s in all
                frame = hardware.read(0.01)
                if frame is not None:
                    break
                time.sleep(0.01)
        assert frame is not None and "its watchdog is off" in frame.fault
        health = hardware.health()
        assert not health.armed and "its watchdog is off" in health.problem
        core = AgentCore(paper_rig, spec)
        core.on_coordinator(1, True)
        core.update(frame, 0.0)
        assert core.mode is ModuleMode.FAULT
        assert any("watchdog is off" in f for f in core.faults)
        assert axis.state is odrive.AxisState.IDLE  # it never drove
    finally:
        hardware.close()
        device_bus.shutdown()


def test_mit_ranges_from_the_rig_files_options() -> None:
    assert mit.ranges_of({}) == AK80
    assert mit.ranges_of({"model": "ak10-9"}).t_max == 65.0
    assert mit.ranges_of({"model": "ak80-9", "t_max": 12}).t_max == 12.0
    with pytest.raises(ValueError, match="unknown MIT drive model 'ak99'"):
        mit.ranges_of({"model": "ak99"})
    with pytest.raises(ValueError, match="v_max must be a number > 0"):
        mit.ranges_of({"v_max": -1})


def test_odrive_endpoint_ids_from_the_firmwares_file(tmp_path: Path, paper_rig: Rig) -> None:
    """A real 0.6 drive numbers its SDO endpoints in its flat_endpoints.json: the driver takes
    them from there (or a table), and says which it lacks."""
    from agents.can.drivers import ENDPOINTS, load_endpoints

    ids = {name: 200 + k for k, name in enumerate(ENDPOINTS)}
    path = tmp_path / "flat_endpoints.json"
    path.write_text(json.dumps({"version": "0.6.10", "endpoints": {
        name: {"id": i, "type": "bool", "access": "rw"} for name, i in ids.items()}}))
    assert load_endpoints(path=str(path)) == ids
    assert load_endpoints({**ids, "other": 3}) == ids
    assert load_endpoints() == ENDPOINTS
    with pytest.raises(ValueError, match=r"lack axis0\.config\.watchdog_timeout"):
        load_endpoints({"axis0.config.enable_watchdog": 1})
    with pytest.raises(ValueError, match="cannot read ODrive endpoints"):
        load_endpoints(path=str(tmp_path / "missing.json"))
    hardware = CanHardware(paper_rig, paper_rig.modules[0], None,  # type: ignore[arg-type]
                           {"interface": "virtual", "channel": "endpoints",
                            "endpoints_file": str(path), "sensors": "sim"}, "odrive")
    assert hardware.endpoints == ids


@pytest.mark.parametrize("firmware", ["0.5", "0.6"])
def test_the_odrive_messages_of_every_period_are_packed_as_the_database_says(
        firmware: str) -> None:
    """The torque command, encoder estimates and Iq, packed by hand each period: the same
    bytes as the CAN database's, and read back the same."""
    db = odrive.database(firmware)
    for command, names in odrive.FLOATS.items():
        message = db.get_message_by_name(odrive.MESSAGES[firmware][command])
        for values in ((0.0,) * len(names), (1.5, -2.25)[:len(names)],
                       (-3.4e38, 3.4e38)[:len(names)], (1e-7, -123.456)[:len(names)]):
            signals = dict(zip(names, values, strict=True))
            arbitration_id, data = odrive.encode(5, command, firmware, **signals)
            assert arbitration_id == 5 << 5 | command
            assert data == bytes(message.encode(signals, padding=False))
            _, back_command, back = odrive.decode(arbitration_id, data, firmware)
            assert back_command is command
            assert back == pytest.approx(message.decode(data))
    with pytest.raises(ValueError, match="SET_INPUT_TORQUE: float too large"):
        odrive.encode(1, odrive.Command.SET_INPUT_TORQUE, firmware, Input_Torque=1e40)
    with pytest.raises(ValueError, match="needs 8 bytes"):
        odrive.decode(odrive.frame_id(1, odrive.Command.GET_IQ), bytes(3), firmware)


def test_a_load_cell_fault_over_the_wire_reaches_the_world(paper_rig: Rig) -> None:
    """Issue 34's load-cell faults as the sim process takes them (``SimFault``): stuck, the
    reading stays what it was while the tension changes; drifting at ``rate``, it runs off
    by ``rate`` per second; cleared (``on`` False), it reads the tension again."""
    sim = _NoBuses(paper_rig)
    world = sim.world
    SimProcess.inject(sim, SimFault(module="left-up",  # type: ignore[arg-type]
                                    fault=FaultKind.STICK_LOAD_CELL))
    stuck = world.read("left-up").load_cell
    world.step(0.01)
    world.tensions[0] += 50.0
    world._sampled_t = math.nan  # sampled anew
    assert world.read("left-up").load_cell == stuck
    SimProcess.inject(sim, SimFault(module="left-up",  # type: ignore[arg-type]
                                    fault=FaultKind.DRIFT_LOAD_CELL, rate=100.0))
    world._sampled_t = math.nan
    before = world.read("left-up").load_cell - 0.0
    world.t += 0.5
    world._sampled_t = math.nan
    assert world.read("left-up").load_cell == pytest.approx(before + 50.0, abs=3.0)
    SimProcess.inject(sim, SimFault(module="left-up",  # type: ignore[arg-type]
                                    fault=FaultKind.DRIFT_LOAD_CELL, on=False))
    world._sampled_t = math.nan
    assert world.read("left-up").load_cell == pytest.approx(
        paper_rig.sim.load_cell_scale * world.tensions[0] + paper_rig.sim.load_cell_bias,
        abs=3.0)
    assert sim.invalid == []
