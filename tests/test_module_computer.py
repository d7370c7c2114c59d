"""Several modules in one agent process (a stack on one module computer): each has its own
loop, state and token; one whose loop dies drops out and the other goes on. And the launched
rig grouped by stack, each stack's two drives on one emulated CAN bus, holds its payload."""

from __future__ import annotations

import asyncio
import dataclasses
import time
from collections.abc import Iterator, Mapping
from typing import Any

import pytest

from agents.core import Frame
from agents.hardware import Basic, Command
from agents.service import Agent, ModuleComputer, batched_computer
from co3mandr.rig.launch import free_port, module_groups
from runtime.bridge import open_bridge
from runtime.session import endpoint
from schemas import keys
from schemas.messages import ModuleState, ModuleStates, TensionSetpoint, TensionSetpoints
from schemas.rig import Rig
from tests.support.commands import until
from tests.support.running import RunningRig, start_rig, stop_rig


class Steady(Basic):
    """Hardware whose frames come every millisecond; ``broken`` makes its reads raise."""

    name = "steady"

    def __init__(self) -> None:
        self.t = 0.0
        self.broken = False

    def open(self) -> None:
        return None

    def read(self, timeout: float) -> Frame | None:
        if self.broken:
            raise OSError("the drive's USB adapter was unplugged")
        time.sleep(0.001)
        self.t += 0.001
        return Frame(30.0, 0.0, 0.5, 10.0, 0.0, 0.0, self.t)

    def write(self, command: object) -> None:
        return None

    def close(self) -> None:
        return None


def test_groups_by_module_and_by_stack(paper_rig: Rig) -> None:
    ids = paper_rig.module_ids
    assert module_groups(paper_rig, ids) == {m: [m] for m in ids}
    assert module_groups(paper_rig, ids, "stack") == {
        "left-up+left-low": ["left-up", "left-low"], "right-up+right-low": ["right-up",
                                                                            "right-low"]}
    with pytest.raises(ValueError, match="module or stack"):
        module_groups(paper_rig, ids, "rack")


async def test_one_module_dying_leaves_the_other_running(paper_rig: Rig) -> None:
    hub = endpoint(free_port())
    watcher = open_bridge([hub], [])
    bridge = open_bridge([endpoint(free_port())], [hub])
    try:
        tokens = watcher.tokens(keys.alive_module(paper_rig.name))
        await asyncio.sleep(0.5)  # the two sessions meet
        hardware = [Steady(), Steady()]
        agents = [Agent(paper_rig, m, bridge, "sim", hardware=hw)
                  for m, hw in zip(("left-up", "left-low"), hardware, strict=True)]
        assert not any(hw.health().armed for hw in hardware)  # armed once started
        computer = ModuleComputer(agents, bridge)
        async with computer:
            runner = asyncio.create_task(computer.run())
            assert await until(lambda: all(a.steps > 50 for a in agents), timeout=10.0)
            assert all(hw.health().armed for hw in hardware)
            hardware[1].broken = True
            await asyncio.sleep(0.5)
            steps = agents[0].steps
            await asyncio.sleep(0.5)
            assert agents[0].steps > steps + 100  # left-up goes on
            assert not runner.done()  # and so does the process
            gone = [key for key, alive in tokens.drain() if not alive]
            assert any(key.endswith("/left-low") for key in gone)  # left-low left the rig
            computer.stop()
            await asyncio.wait_for(runner, timeout=10.0)
    finally:
        watcher.close()


class SharedSteady(Basic):
    """A module computer's shared bus whose frames, one for each module, come every
    millisecond; it counts its cycles and the commands each module was sent."""

    def __init__(self, module_ids: tuple[str, ...]) -> None:
        self.module_ids = module_ids
        self.t = 0.0
        self.cycles = 0
        self.written: dict[str, int] = dict.fromkeys(module_ids, 0)

    def open(self) -> None:
        return None

    def cycle(self, commands: Mapping[str, Command], timeout: float) -> dict[str, Frame]:
        self.cycles += 1
        for module_id in commands:
            self.written[module_id] += 1
        time.sleep(0.001)
        self.t += 0.001
        return {m: Frame(30.0, 0.0, 0.5, 10.0, 0.0, 0.0, self.t) for m in self.module_ids}

    def port(self, module_id: str) -> Any:
        return Steady()

    def close(self) -> None:
        return None


async def test_one_loop_steps_a_computers_modules_and_batches_their_wire(paper_rig: Rig
                                                                         ) -> None:
    rig = dataclasses.replace(paper_rig, modules=tuple(
        dataclasses.replace(m, computer="left" if m.id.startswith("left") else "")
        for m in paper_rig.modules))
    ids = ("left-up", "left-low")
    hub = endpoint(free_port())
    watcher = open_bridge([hub], [])
    bridge = open_bridge([endpoint(free_port())], [hub])
    try:
        batches = watcher.inbox(keys.computer_states(rig.name), ModuleStates, 256)
        singles = watcher.inbox(keys.module_state(rig.name), ModuleState, 256)
        tokens = watcher.tokens(keys.alive_module(rig.name))
        await asyncio.sleep(0.5)  # the two sessions meet
        bus = SharedSteady(ids)
        assert batched_computer(rig, list(ids), bus) == "left"
        agents = [Agent(rig, m, bridge, "sim", hardware=bus.port(m), batched=True) for m in ids]
        computer = ModuleComputer(agents, bridge, bus)
        assert computer.computer == "left"
        async with computer:
            runner = asyncio.create_task(computer.run())
            assert await until(lambda: all(a.steps > 50 for a in agents), timeout=10.0)
            seen = batches.drain()
            assert seen and all(b.computer == "left" for b in seen)
            assert {s.id for b in seen for s in b.states} == set(ids)  # both, in its batches
            assert singles.drain() == []  # and none on the modules' own keys
            assert abs(bus.cycles - agents[0].steps) <= 2  # one cycle a pass for both
            assert abs(bus.written["left-low"] - agents[1].steps) <= 2  # each one's command
            # a batch of setpoints reaches each of its modules (no live coordinator: each
            # refuses its own for that), and not a module of another computer
            watcher.publisher(keys.computer_setpoints(rig.name, "left")).put(TensionSetpoints(
                computer="left", setpoints=tuple(
                    TensionSetpoint(id=m, seq=1, epoch=1, tension=50.0)
                    for m in (*ids, "right-up"))))
            assert await until(lambda: all(a.core.rejected == 1 for a in agents), 10.0)
            assert all(a.core.reject_reason == "no live coordinator" for a in agents)
            # one module's pass fails: it leaves the rig, the other goes on in the same loop
            agents[1].core.update = None  # type: ignore[assignment,method-assign]
            await asyncio.sleep(0.5)
            steps = agents[0].steps
            await asyncio.sleep(0.5)
            assert agents[0].steps > steps + 100 and not runner.done()
            gone = [key for key, alive in tokens.drain() if not alive]
            assert any(key.endswith("/left-low") for key in gone)
            watcher.publisher(keys.computer_setpoints(rig.name, "left")).put(TensionSetpoints(
                computer="left", setpoints=tuple(
                    TensionSetpoint(id=m, seq=2, epoch=1, tension=50.0) for m in ids)))
            assert await until(lambda: agents[0].core.rejected == 2, 10.0)
            assert agents[1].core.rejected == 1  # the failed module is handed none
            sent = bus.written["left-low"]
            await asyncio.sleep(0.2)
            assert bus.written["left-low"] == sent  # and sends no more commands
            computer.stop()
            await asyncio.wait_for(runner, timeout=10.0)
    finally:
        watcher.close()


@pytest.fixture
def stacked(tmp_path_factory: pytest.TempPathFactory, paper_rig: Rig) -> Iterator[RunningRig]:
    from tests.test_integration_can import rig_at_500_hz  # all of it on CAN: see there

    ids = paper_rig.module_ids
    folder = tmp_path_factory.mktemp("stacked")
    rig = start_rig(folder, ids, rig_file=rig_at_500_hz(folder), hardware="mit-can-emulated",
                    group_by="stack", clock="sim")
    yield rig
    stop_rig(rig)


@pytest.mark.integration
async def test_a_rig_of_two_stacks_on_shared_buses_holds(stacked: RunningRig) -> None:
    ids = stacked.rig.module_ids
    assert set(stacked.procs.children) >= {"agent-left-up+left-low", "agent-right-up+right-low"}
    assert await stacked.until(lambda: stacked.settled(ids, 0.02), 40.0), stacked.where()
    log = (stacked.logs / "agent-left-up+left-low.log").read_text()
    assert "modules left-up, left-low: one tension loop (CanComputer)" in log  # issue 33
