"""The four-module rig with every agent driving its motor over CAN, to the drives the sim
emulates (``launch --hardware mit-can-emulated | odrive-can-emulated``): it lifts and holds;
bus faults injected into one module's bus (``co3mandr/<rig>/sim/fault``, ``can-*`` and
``drive-fault``) are ignored where they should be, or end in FAULT with the reason in the
module's state, while the other three hold the payload; and a SIGKILLed agent's drive times
out and holds its drum: the payload moves less than 3 cm and the other three hold it.

One rig per protocol serves every test of this file, in order, on the sim's clock (the emulated
sensor nodes stamp their Samples with the world's time and the drives answer its lockstep:
right however slow the machine; the wall-clock emulated rig is `bench loop`'s); and
python-can's own logger, a listen-only node, hears every node of an emulated bus."""

from __future__ import annotations

import collections
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from co3mandr.bench.loop import _ask
from schemas import keys
from schemas.link import FaultKind, SimFault
from schemas.messages import ModuleMode
from tests.support.rigs import PAPER_RIG
from tests.support.running import RunningRig, start_rig, stop_rig

pytestmark = pytest.mark.integration

ALL = ("left-up", "left-low", "right-up", "right-low")
VICTIM = "right-low"
OTHERS = ("left-up", "left-low", "right-up")
NOISE = {  # a fault the driver ignores, and the stats count that shows it arrived
    FaultKind.CAN_LATE: "can_replies",
    FaultKind.CAN_FOREIGN: "can_others",
    FaultKind.CAN_GARBAGE: "can_garbage",
    FaultKind.CAN_ERROR_FRAMES: "can_error_frames",
}
FAULTS = {  # a fault that ends in FAULT: (protocol -> the reason the module's state gives)
    FaultKind.CAN_SILENT: {"mit": "drive: no reply from node 4",
                           "odrive": "drive: no reply from node 4"},
    FaultKind.CAN_BUS_OFF: {"mit": "bus: ", "odrive": "bus: "},  # its channel is bus-off
    FaultKind.DRIVE_FAULT: {"mit": "drive: no reply from node 4",  # MIT has no fault codes
                            "odrive": "drive: ODrive 4 error DRV_FAULT"},
}


def rig_at_500_hz(folder: Path) -> Path:
    """The paper rig with its world and tension loops at 500 Hz: half the steps of the rig's
    time at 1 kHz, so half the wall time on the sim's clock. These tests judge the bus, its
    faults and their handling, which do not need the paper's 1 kHz."""
    text = PAPER_RIG.read_text()
    for key in ("tension", "sim"):
        text, n = re.subn(rf'^{key} = "1 kHz"', f'{key} = "500 Hz"', text, flags=re.M)
        assert n == 1, f"the paper rig's {key} rate"
    path = folder / "paper-planar4-500hz.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module", params=["mit-can-emulated", "odrive-can-emulated"])
def can_rig(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
            ) -> Iterator[RunningRig]:
    folder = tmp_path_factory.mktemp(request.param)
    rig = start_rig(folder, ALL, rig_file=rig_at_500_hz(folder), hardware=request.param,
                    clock="sim")
    yield rig
    stop_rig(rig)


def protocol(rig: RunningRig) -> str:
    return rig.procs.protocol or ""


def inject(rig: RunningRig, kind: FaultKind, on: bool) -> None:
    rig.bus.publisher(keys.sim_fault(rig.rig.name)).put(SimFault(module=VICTIM, fault=kind,
                                                                 on=on))


def counts(rig: RunningRig) -> dict[str, float]:
    return _ask(rig.bus, keys.module_stats(rig.rig.name, VICTIM))


def at_rest(rig: RunningRig, members: tuple[str, ...]) -> bool:
    pose = rig.observer.pose()
    return rig.settled(members, 0.01) and pose is not None and \
        float(np.linalg.norm(pose.velocity)) < 0.005


async def holding(rig: RunningRig, members: tuple[str, ...] = ALL) -> None:
    """The rig ACTIVE with ``members`` and the payload at rest at its target."""
    assert await rig.until(lambda: at_rest(rig, members), 20.0), rig.where()


async def test_a_can_driven_rig_holds(can_rig: RunningRig) -> None:
    await holding(can_rig)
    for module_id in ALL:
        state = can_rig.observer.latest_state(module_id)
        assert state is not None and state.mode in (ModuleMode.ACTIVE, ModuleMode.HOLD), \
            can_rig.where()  # (HOLD: a setpoint 6 ms late, as a loaded machine has them)
    assert counts(can_rig)["can_replies"] > 100


@pytest.mark.parametrize("kind", list(NOISE))
async def test_bus_noise_is_ignored(can_rig: RunningRig, kind: FaultKind) -> None:
    await holding(can_rig)
    origin, before = can_rig.position(), counts(can_rig)
    t0 = time.monotonic()
    inject(can_rig, kind, True)
    try:
        await can_rig.elapse(1.5)
        after = counts(can_rig)
    finally:
        inject(can_rig, kind, False)
    key = NOISE[kind]
    assert after[key] - before[key] > 200, (kind, before, after)  # it did reach the driver
    states = can_rig.observer.since(can_rig.observer.states, t0, VICTIM)
    assert states and all(not s.message.faults and s.message.mode is not ModuleMode.FAULT  # type: ignore[attr-defined]
                          for s in states), states[-1]
    assert set(can_rig.members()) == set(ALL), can_rig.where()
    assert can_rig.worst_excursion(t0, origin) < 0.01, can_rig.where()


@pytest.mark.parametrize("kind", list(FAULTS))
async def test_a_bus_fault_is_a_named_fault_and_the_rest_holds(can_rig: RunningRig,
                                                               kind: FaultKind) -> None:
    await holding(can_rig)
    origin = can_rig.position()
    t0 = time.monotonic()
    inject(can_rig, kind, True)
    try:
        assert await can_rig.until(lambda: set(can_rig.members()) == set(OTHERS), 5.0), \
            can_rig.where()
        state = can_rig.observer.latest_state(VICTIM)
        assert state is not None and state.mode is ModuleMode.FAULT, state
        reason = FAULTS[kind][protocol(can_rig)]
        assert any(f.startswith(reason) for f in state.faults), (reason, state.faults)
        await can_rig.elapse(1.0)
        assert can_rig.worst_excursion(t0, origin) < 0.03, can_rig.where()
        assert set(can_rig.members()) == set(OTHERS), can_rig.where()  # the three hold it
    finally:  # the fault cleared (the cable plugged back, the drive's error cleared)
        inject(can_rig, kind, False)
        can_rig.procs.stop(f"agent-{VICTIM}")  # and the module restarted, as its operator would
        can_rig.procs.start_agent(VICTIM)
    await holding(can_rig)


async def test_a_killed_agents_drive_holds_its_drum(can_rig: RunningRig) -> None:
    await holding(can_rig)
    origin = can_rig.position()
    t_kill = time.monotonic()
    can_rig.procs.signal("agent-left-low", signal.SIGKILL)
    three = ("left-up", "right-up", "right-low")
    assert await can_rig.until(lambda: set(can_rig.members()) == set(three), 10.0), \
        can_rig.where()
    await can_rig.elapse(2.0)
    assert can_rig.worst_excursion(t_kill, origin) < 0.03, can_rig.where()
    assert await can_rig.until(lambda: set(can_rig.members()) == set(three), 10.0), \
        can_rig.where()  # the three hold it still
    log = (can_rig.logs / "sim.log").read_text()
    assert "module left-low: its drive's watchdog expired (no command for 50 ms)" in log
    assert np.linalg.norm(can_rig.position() - origin) < 0.03


async def test_python_cans_own_logger_hears_every_node_of_an_emulated_bus(
        can_rig: RunningRig, tmp_path: Path) -> None:
    """The emulated bus is a bus: python-can's ``can.logger``, a listen-only node that sends
    nothing, logs the victim's drive commands (the agent's), its drive's replies and its sensor
    node's frames, as it would on a real one."""
    log = tmp_path / "bus.log"
    channel = can_rig.procs.buses[VICTIM]
    logger = subprocess.Popen([sys.executable, "-m", "can.logger", "-i", "co3mandr-udp",
                               "-c", channel, "-f", str(log)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE)
    try:
        await can_rig.elapse(3.0)  # a window of the rig's time to log, not a synchronisation
    finally:
        logger.send_signal(signal.SIGINT)
        try:
            _, err = logger.communicate(timeout=10.0)
        except subprocess.TimeoutExpired:  # never left running: ended, then reported
            logger.kill()
            _, err = logger.communicate()
    # the canutils log format: "(time) channel ID#DATA R"
    ids = collections.Counter(int(line.split()[2].split("#")[0], 16)
                              for line in log.read_text().splitlines() if line.startswith("("))
    node, sensor = 4, 32 + ALL.index(VICTIM)  # right-low: the rig's fourth module
    kind = protocol(can_rig)
    drive_ids = ({node}, {0}) if kind == "mit" else \
        ({node << 5 | 0x0E}, {node << 5 | 0x14})  # the torque command; Iq
    commands, replies = drive_ids
    samples = ids[sensor << 5 | 0x01]  # the sensor node's Sample, one a world step
    assert samples > 250, (ids, err)  # 3 s at 500 Hz less the logger's start
    # every node heard: a command and the drive's replies each step, the IMU every tenth
    assert sum(ids[i] for i in commands) == pytest.approx(samples, rel=0.1), ids
    assert sum(ids[i] for i in replies) >= 0.9 * samples * len(replies), ids
    assert ids[sensor << 5 | 0x03] == pytest.approx(samples / 10, rel=0.2), ids
    if kind == "odrive":  # its encoder estimates at 100 Hz (the drum is the sensor node's)
        assert ids[node << 5 | 0x09] == pytest.approx(samples / 5, rel=0.2), ids
