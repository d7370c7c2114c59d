"""The mode machines as tables: a test per edge of the agent's table, generated from it (the
core is put in the edge's mode and given the event by its real inputs), a test per edge of the
coordinator's, the diagrams in docs/design.md drawn from the tables, no other code assigning a
mode; the commanding-coordinator rule, replays, the fault reset."""

from __future__ import annotations

import ast
import dataclasses
import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from agents.core import EPOCH_AHEAD, TAKEOVER_RACE, AgentCore, Frame
from agents.modes import AGENT, Event
from co3mandr import docs
from coordinator.core import CoordinatorCore
from coordinator.modes import COORDINATOR
from coordinator.modes import Event as CEvent
from schemas.machine import Edge
from schemas.messages import CoordinatorMode, ModuleMode, SetpointMode, TensionSetpoint
from schemas.rig import Rig
from tests.support.rigs import held_current

DT = 1e-3
EPOCH = 1_765_670_400_000
WALL = EPOCH / 1000.0 + 3600.0  # the modules' clock: an hour after the coordinator started
SEQ = itertools.count(1)
ROOT = Path(__file__).resolve().parent.parent


class Driven:
    """An agent core stepped by real inputs on its own clock."""

    def __init__(self, rig: Rig) -> None:
        self.rig = rig
        self.core = AgentCore(rig, rig.module("left-up"))
        self.core.on_coordinator(EPOCH, True, 0.0, WALL)
        self.t = 0.0
        self.fault = ""
        self.tension = 100.0  # what the load cell reads

    def setpoint(self, mode: SetpointMode = SetpointMode.ACTIVE) -> None:
        self.core.on_setpoint(TensionSetpoint(id="left-up", seq=next(SEQ), epoch=EPOCH,
                                              tension=100.0, mode=mode), self.t)

    def step(self, after: float = DT) -> ModuleMode:
        self.t += after
        self.core.update(Frame(self.tension, math.pi, -0.6, 40.0, 0.0,
                               held_current(self.core.rig, self.tension), self.t,
                               self.fault), self.t)
        return self.core.mode

    def active(self) -> None:
        for _ in range(20):
            self.setpoint()
            self.step()
        assert self.core.mode is ModuleMode.ACTIVE


def put_in(d: Driven, mode: ModuleMode, commanded: bool = True) -> None:
    """Bring the core to ``mode`` by its inputs (uncommanded: SAFE by an e-stop released
    before any setpoint was followed)."""
    s = d.rig.safety
    if mode is ModuleMode.STANDBY:
        d.step()
    elif mode is ModuleMode.SAFE and not commanded:
        d.step()
        d.core.on_estop(True)
        d.step()
        d.core.on_estop(False)
    else:
        d.active()
        if mode is ModuleMode.HOLD:
            d.step(s.hold_after * 1.5)
        elif mode is ModuleMode.SAFE:
            d.step(s.safe_after * 1.5)
        elif mode is ModuleMode.FAULT:
            d.core.fault("drive: test")
            d.step()
    assert d.core.mode is mode


def cause(d: Driven, event: Event) -> None:
    """Give the core the inputs of ``event`` (a reset is taken at once)."""
    if event is Event.FAULT:
        d.core.fault("drive: test")
    elif event is Event.LEAVE:
        d.core.leave()
    elif event is Event.ESTOP:
        d.core.on_estop(True)
    elif event is Event.COORDINATOR_GONE:
        d.core.on_coordinator(EPOCH, False, d.t, WALL)
    elif event is Event.SAFE_ASKED:
        d.setpoint(SetpointMode.SAFE)
    elif event is Event.FRESH:
        d.setpoint()
    elif event is Event.RESET:
        assert d.core.reset(d.t) == ""


def delay(d: Driven, event: Event) -> float:
    """The time the step that takes ``event`` comes after the last."""
    s = d.rig.safety
    last = d.core.setpoint_t
    if event is Event.STALE:
        return max(last + s.safe_after * 1.5 - d.t, DT)
    if event is Event.LATE:
        return max(last + (s.hold_after + s.safe_after) / 2.0 - d.t, DT)
    return DT


@pytest.mark.parametrize("edge", AGENT.table, ids=lambda e: f"{e.source}-{e.event}")
def test_each_edge_of_the_agents_table(edge: Edge, paper_rig: Rig) -> None:
    d = Driven(paper_rig)
    put_in(d, ModuleMode(edge.source), commanded=edge.event is not Event.UNCOMMANDED)
    cause(d, Event(edge.event))
    if edge.event is not Event.RESET:
        assert d.core.event(d.t + delay(d, Event(edge.event))) is edge.event
        d.step(delay(d, Event(edge.event)))
    assert d.core.mode is edge.target


@pytest.mark.parametrize("mode", list(ModuleMode))
def test_without_an_edge_the_agents_mode_stays(mode: ModuleMode, paper_rig: Rig) -> None:
    """Each event the table has no edge for in ``mode`` (among those that can be caused
    there) leaves the mode as it is."""
    for event in Event:
        if AGENT.next(mode, event) is not None or event is Event.UNCOMMANDED or \
                (event is Event.RESET and mode is not ModuleMode.FAULT):
            continue
        if mode is ModuleMode.STANDBY and event in (Event.COORDINATOR_GONE, Event.SAFE_ASKED,
                                                    Event.STALE, Event.LATE):
            continue  # uncommanded: these are not what a STANDBY module's step knows
        d = Driven(paper_rig)
        put_in(d, mode)
        cause(d, event)
        d.step(delay(d, event))
        assert d.core.mode is mode, (mode, event)


def test_an_estop_release_clears_no_fault_and_a_reset_waits_for_the_cause(
        paper_rig: Rig) -> None:
    d = Driven(paper_rig)
    d.active()
    d.fault = "drive: overcurrent"  # the drive says so in its frames
    d.step()
    assert d.core.mode is ModuleMode.FAULT
    d.core.on_estop(True)
    d.core.on_estop(False)
    d.setpoint()
    assert d.step() is ModuleMode.FAULT
    assert d.core.reset(d.t) == "reset refused: the hardware still reports 'drive: overcurrent'"
    d.fault = ""  # the drive's fault is gone
    d.step()
    assert d.core.reset(d.t) == "" and d.core.mode is ModuleMode.SAFE and not d.core.faults
    d.setpoint()
    assert d.step() is ModuleMode.ACTIVE


def test_a_broken_cables_reset_is_refused_while_it_reads_slack(paper_rig: Rig) -> None:
    d = Driven(paper_rig)
    for _ in range(300):  # taut past cable.taut_time: the detector is armed
        d.setpoint()
        d.step()
    d.tension = 0.3  # cut
    for _ in range(5):
        d.setpoint()
        d.step()
    assert d.core.mode is ModuleMode.FAULT and d.core.faults[0].startswith("cable: broken")
    assert "the cable still reads 0.3 N (slack)" in d.core.reset(d.t)


def test_a_same_epoch_replay_is_refused_and_counted(paper_rig: Rig) -> None:
    d = Driven(paper_rig)
    d.active()
    followed = d.core.setpoint_seq
    replay = TensionSetpoint(id="left-up", seq=followed - 5, epoch=EPOCH, tension=300.0)
    again = dataclasses.replace(replay, seq=followed)
    assert not d.core.on_setpoint(replay, d.t) and not d.core.on_setpoint(again, d.t)
    assert d.core.rejected == 2 and "is not after" in d.core.reject_reason
    assert d.core.setpoint_seq == followed and d.core.wanted == 100.0
    # a replay does not keep the module ACTIVE once the coordinator stops: SAFE on time
    for _ in range(round(paper_rig.safety.safe_after * 1.5 / DT)):
        d.core.on_setpoint(replay, d.t)
        d.step()
    assert d.core.mode is ModuleMode.SAFE


def test_a_forged_far_future_token_is_refused(paper_rig: Rig) -> None:
    d = Driven(paper_rig)
    d.active()
    d.core.on_coordinator(2**62, True, d.t, WALL)
    assert d.core.commanding_epoch == EPOCH and "ahead of this module's clock" in \
        d.core.reject_reason
    ahead = int((WALL + EPOCH_AHEAD * 0.9) * 1000)  # plausible, but later than the live one
    d.core.on_coordinator(ahead, True, d.t + TAKEOVER_RACE * 2, WALL)
    assert d.core.commanding_epoch == EPOCH  # no take-over of a live coordinator
    d.core.on_coordinator(EPOCH, False, d.t, WALL)  # the real one goes: the other commands
    assert d.core.commanding_epoch == ahead


def test_two_coordinators_started_together_settle_on_the_higher() -> None:
    from agents.core import CommandingCoordinator

    first, second = CommandingCoordinator(), CommandingCoordinator()
    first.on_token(EPOCH, True, 0.0, WALL)
    first.on_token(EPOCH + 3, True, 0.2, WALL)
    second.on_token(EPOCH + 3, True, 0.0, WALL)
    second.on_token(EPOCH, True, 0.1, WALL)
    assert first.epoch == second.epoch == EPOCH + 3


def _heavier(rig: Rig, factor: float) -> Rig:
    return dataclasses.replace(rig, payload=dataclasses.replace(
        rig.payload, mass=rig.payload.mass * factor))


SET_DOWN_MASS = 3.0
"""The paper rig's payload this many times heavier: its four cannot hold it at POSE, but can
20 cm lower (:class:`~coordinator.setdown.SetDownPlanner`, with its margin)."""


def _carrying_too_much(rig: Rig, factor: float) -> tuple[CoordinatorCore, Rig, float]:
    """A core of the rig with its payload ``factor`` times heavier, cycled past its ramp-in
    at POSE (where it cannot carry it): the core, the rig and the time."""
    from tests.test_coordinator_core import POSE, ready, states_at

    heavy = _heavier(rig, factor)
    late = rig.safety.ramp_in * 2
    core = ready(heavy)
    core.cycle(0.0)
    for s in states_at(heavy, POSE):
        core.on_state(s, late)
    core.cycle(late)
    return core, heavy, late


@pytest.mark.parametrize("edge", COORDINATOR.table, ids=lambda e: f"{e.source}-{e.event}")
def test_each_edge_of_the_coordinators_table(edge: Edge, paper_rig: Rig) -> None:
    from tests.test_coordinator_core import POSE, ready, states_at

    core = ready(paper_rig)
    late = paper_rig.safety.ramp_in * 2
    rig = paper_rig
    source = CoordinatorMode(edge.source)
    if source is CoordinatorMode.BACKUP:
        core.stand_by()
    elif source is CoordinatorMode.SET_DOWN:
        core, rig, late = _carrying_too_much(paper_rig, SET_DOWN_MASS)
    elif source is not CoordinatorMode.IDLE:
        core.cycle(0.0)
        if source is CoordinatorMode.SAFE:
            core.on_estop(True)
            core.cycle(0.001)
            core.on_estop(False)
    assert core.mode is source
    event = CEvent(edge.event)
    now = late + 0.002 if source is CoordinatorMode.SET_DOWN else 0.002
    if event is CEvent.STAND_BY:
        core.stand_by()
    elif event is CEvent.TAKE_RIG:
        core.take_rig()
    elif event is CEvent.NO_MEMBERS:
        core.cycle(now + paper_rig.safety.lost_after + 1.0)  # every state stale
    elif event is CEvent.ESTOP:
        core.on_estop(True)
        core.cycle(now)
    elif event in (CEvent.MEMBERS, CEvent.CAN_CARRY):
        core.cycle(now)
    elif event is CEvent.CANNOT_CARRY and source is CoordinatorMode.SET_DOWN:
        motion = core.director.motion  # its move over, still where it cannot: planned anew
        t = now + 30.0
        for s in states_at(rig, POSE):
            core.on_state(dataclasses.replace(s, seq=9), t)
        core.cycle(t)
        assert core.director.motion == motion + 1 and core.director.source is not None
        assert core.director.source.name == "set-down"
    elif event is CEvent.CANNOT_CARRY:
        core, _, _ = _carrying_too_much(paper_rig, SET_DOWN_MASS)
        assert core.set_down is not None and core.set_down.held
        assert core.set_down.goal[2] < POSE[2] and core.director.source is not None
        assert core.director.source.name == "set-down"
    elif event is CEvent.NOWHERE_NEAR and source is CoordinatorMode.ACTIVE:
        core, _, _ = _carrying_too_much(paper_rig, 20.0)
        assert core.set_down is not None and "every cable locked" in core.set_down.why
    elif event is CEvent.NOWHERE_NEAR:  # the right pair goes too: the left two hold nowhere
        t = now + paper_rig.safety.lost_after + 0.01
        for s in states_at(rig, POSE):
            if s.id.startswith("left"):
                core.on_state(dataclasses.replace(s, seq=5), t)
        core.cycle(t)
    elif event in (CEvent.LANDED, CEvent.HELD):  # on the ground; at its goal, moved
        assert core.set_down is not None
        where = core.set_down.goal if event is CEvent.HELD else \
            np.array([POSE[0], 0.0, rig.payload.home_position[2]])
        t = now + (30.0 if event is CEvent.HELD else 0.0)
        for k in range(20):  # the estimate converges on the cables' new lengths
            for s in states_at(rig, where):
                core.on_state(dataclasses.replace(s, seq=10 + k), t + 0.002 * k)
            core.cycle(t + 0.002 * k)
    assert core.mode is edge.target, core.set_down


def test_the_diagrams_in_the_design_are_drawn_from_the_tables() -> None:
    text = (ROOT / "docs" / "design.md").read_text(encoding="utf-8")
    for machine in (AGENT, COORDINATOR):
        block = text.split(docs.diagram_begin(machine.name) + "\n", 1)[1]
        block = block.split(docs.DIAGRAM_END, 1)[0]
        assert block == f"```mermaid\n{machine.mermaid()}\n```\n"
        assert len([line for line in block.splitlines() if "-->" in line]) == \
            len(machine.table)


def _mode_assignments(path: Path) -> list[tuple[int, str]]:
    """Where a file assigns to an attribute ``mode`` of anything (``x.mode = ...``), with
    the function it happens in."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    found = []
    for func in ast.walk(tree):
        if not isinstance(func, ast.FunctionDef | ast.AsyncFunctionDef):
            continue
        for node in ast.walk(func):
            targets = node.targets if isinstance(node, ast.Assign) else \
                [node.target] if isinstance(node, ast.AugAssign | ast.AnnAssign) else []
            for target in targets:
                for t in ast.walk(target):
                    if isinstance(t, ast.Attribute) and t.attr == "mode":
                        found.append((node.lineno, func.name))
    return found


def test_no_code_but_the_tables_edge_assigns_a_mode() -> None:
    """In the agents' and the coordinator's packages, a mode is assigned only in ``_enter``
    (which takes a table's edge) and once in ``__init__`` (the first mode)."""
    places = {}
    for package in ("agents", "coordinator"):
        for path in sorted((ROOT / package).rglob("*.py")):
            for line, func in _mode_assignments(path):
                places.setdefault(func, []).append(f"{path.relative_to(ROOT)}:{line}")
    assert set(places) <= {"_enter", "__init__"}, places
    assert len(places["_enter"]) == 2 and len(places["__init__"]) == 2, places
