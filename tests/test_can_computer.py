"""A CAN module computer's modules in one tension loop (issue 33): ``CanComputer`` over
python-can's ``virtual`` bus to the sim's emulated drives and sensor nodes, stepped in the
test once the drives are armed."""

from __future__ import annotations

import itertools
import statistics
import time
from collections.abc import Iterator

import can
import pytest

from agents.can.computer import CanComputer
from agents.can.hardware import CanHardware
from agents.hardware import Command
from agents.service import READ_TIMEOUT, shared_hardware
from schemas.rig import Rig
from sim.drives import MitDrive
from sim.service import EmulatedBus, emulated_drive, emulated_node
from sim.world import World
from tests.test_can import running

MODULES = ("left-up", "left-low", "right-up")
_channels = itertools.count()


@pytest.fixture
def computer(paper_rig: Rig) -> Iterator[tuple[CanComputer, EmulatedBus, World]]:
    """Three modules' MIT drives and sensor nodes on one virtual bus, in one CanComputer,
    armed (the emulated bus served on a thread until then)."""
    channel = f"computer-{next(_channels)}"
    device_bus = can.Bus(interface="virtual", channel=channel)
    world = World(paper_rig, seed=1)
    world.fix_payload(world.position)
    emulated = EmulatedBus({m: emulated_drive(paper_rig, m, "mit") for m in MODULES},
                           device_bus, {m: emulated_node(paper_rig, m) for m in MODULES})
    options = {"interface": "virtual", "channel": channel}
    modules = {m: CanHardware(paper_rig, paper_rig.module(m), None,  # type: ignore[arg-type]
                              options, "mit") for m in MODULES}
    shared = CanComputer(modules, paper_rig.rates.tension)
    try:
        with running(lambda: emulated.step(world, time.monotonic())):
            shared.open()
            for m in MODULES:
                shared.port(m).arm()
            for _ in range(400):  # each drive arms on a thread of its own: 4 s at most
                shared.cycle({}, 0.01)
                if shared.health().armed:
                    break
        assert shared.health().armed, shared.health()
        yield shared, emulated, world
    finally:
        shared.close()
        device_bus.shutdown()


def step(computer: CanComputer, emulated: EmulatedBus, world: World,
         commands: dict[str, Command]) -> tuple[dict[str, object], float]:
    """One period: the emulated bus's step (the sensor nodes' Samples), then the computer's
    cycle with ``commands``; its frames and how long it took (s)."""
    emulated.step(world, time.monotonic())
    started = time.monotonic()
    frames = computer.cycle(commands, READ_TIMEOUT)
    return dict(frames), time.monotonic() - started


def test_one_pass_reads_every_module_and_sends_every_command(
        computer: tuple[CanComputer, EmulatedBus, World]) -> None:
    shared, emulated, world = computer
    before = {m: emulated.devices[m].stats.commands for m in MODULES}
    pushed = Command(current=0.5, brake=False)
    for _ in range(50):
        frames, _ = step(shared, emulated, world, dict.fromkeys(MODULES, pushed))
        assert set(frames) == set(MODULES), frames
    emulated.step(world, time.monotonic())  # the last pass's commands reach the drives
    for m in MODULES:
        drive = emulated.devices[m]
        assert isinstance(drive, MitDrive)
        assert drive.stats.commands - before[m] >= 49, (m, drive.stats)
        assert drive.command.torque != 0.0  # the 0.5 A, as torque: it reached the drive
        assert shared.port(m).counts()["sensor_samples"] >= 50


def test_a_silent_sensor_node_costs_the_others_nothing(
        computer: tuple[CanComputer, EmulatedBus, World]) -> None:
    """A module whose sensor node sends nothing (a cut bus, a dead node) has no frame, and
    the others' pass waits for it only ``straggle`` (half a period), not the read timeout."""
    shared, emulated, world = computer
    del emulated.nodes["left-low"]
    for _ in range(1000):  # what its node sent before it fell silent, read first
        if "left-low" not in step(shared, emulated, world, {})[0]:
            break
    took = []
    for _ in range(50):
        frames, elapsed = step(shared, emulated, world, {})
        assert set(frames) == {"left-up", "right-up"}, frames
        took.append(elapsed)
    assert statistics.median(took) < READ_TIMEOUT / 4, took  # 5 ms: ten times the straggle


def test_a_module_computer_of_can_drives_has_one_loop(paper_rig: Rig) -> None:
    """``shared_hardware`` makes a CanComputer for two or more modules on one CAN drive
    backend (each with its own CanHardware, lockstep on the sim's clock), none for one, nor
    for drives whose sensors are not on a CAN bus."""
    made = shared_hardware(paper_rig, list(MODULES[:2]), "mit-can-emulated", None,  # type: ignore[arg-type]
                           {"channel": "udp/127.0.0.1:1", "link": "udp/127.0.0.1:2"}, "sim")
    assert isinstance(made, CanComputer) and made.module_ids == MODULES[:2]
    assert all(h.protocol == "mit" and h.lockstep for h in made.modules.values())
    assert shared_hardware(paper_rig, ["left-up"], "mit-can-emulated", None,  # type: ignore[arg-type]
                           {}, "wall") is None
    beside = {"channel": "udp/127.0.0.1:1", "link": "udp/127.0.0.1:2", "sensors": "sim"}
    assert shared_hardware(paper_rig, list(MODULES[:2]), "mit-can", None,  # type: ignore[arg-type]
                           beside, "wall") is None  # the sim's frames beside real drives
    with pytest.raises(KeyError, match="not on this CAN computer"):
        made.port("right-low")
    with pytest.raises(RuntimeError, match="read by its module computer's loop"):
        made.port("left-up").read(0.0)
