"""A broken or slack cable, caught within ``cable_confirm_time`` on the agent and on the
coordinator (one detector, :mod:`schemas.detectors`, on the module's own time):
that module is out, the rest re-solve and the status says which module and why; with too few
left, SAFE. In the in-process rig, and on the multi-process rig with the fault injected over
the wire (``co3mandr/<rig>/sim/fault``)."""

from __future__ import annotations

import asyncio
import dataclasses
import time
from collections.abc import Iterator

import numpy as np
import pytest

from agents.core import AgentCore, Frame
from co3mandr.bench.harness import Harness
from coordinator.core import CoordinatorCore
from schemas import keys
from schemas.link import FaultKind, SimFault
from schemas.messages import CoordinatorMode, ModuleMode, TensionSetpoint
from schemas.rig import Rig
from tests.support.commands import until
from tests.support.rigs import held_current
from tests.support.running import RunningRig, SharedRig

TAUT = 250  # tension-loop steps (0.25 s at 1 kHz): past the default cable_taut_time, 0.2 s
TAUT_STATES = 125  # states at 500 Hz: the same time


NOISE = (0.0, 0.02, -0.01)  # N: a live load cell's reading never repeats for long


def active_core(rig: Rig) -> AgentCore:
    core = AgentCore(rig, rig.modules[0])
    core.on_coordinator(1, True)
    return core


def step(core: AgentCore, tension: float, k: int, wanted: float = 100.0,
         drum_speed: float = 0.0) -> None:
    """One tension-loop step at 1 kHz, with a setpoint (the drum reels in: negative speed)."""
    t = k * 0.001
    core.on_setpoint(TensionSetpoint(id=core.spec.id, seq=k + 1, epoch=1, tension=wanted), t)
    core.update(Frame(tension, 0.0, 0.5, 10.0, drum_speed, held_current(core.rig, tension), t),
                t)


def test_the_agent_catches_a_cut_cable_within_its_confirm_time(paper_rig: Rig) -> None:
    core = active_core(paper_rig)
    for k in range(TAUT):  # a cable that has carried its load a while
        step(core, 100.0, k)
    assert core.mode is ModuleMode.ACTIVE
    confirm = round(paper_rig.safety.cable.confirm_time / 0.001)  # 2 steps
    for k in range(confirm):
        step(core, 0.3, TAUT + k)
        assert core.mode is ModuleMode.ACTIVE  # not yet: a sample or two could be noise
    step(core, 0.2, TAUT + confirm)
    assert core.mode is ModuleMode.FAULT  # slack for the confirm time: in this very step
    assert core.faults == ["cable: broken (0.2 N, floor 30 N)"]
    assert core.state(0.0).mode is ModuleMode.FAULT


def test_a_cable_cut_while_its_module_was_safe_is_caught_when_it_resumes(
        paper_rig: Rig) -> None:
    """SAFE locks the drum and stops judging the cable; cut meanwhile, it reads slack when the
    setpoints flow again. Nothing tells that from a cable gone slack while the others moved
    the payload (or its agent stalled): it is broken once it stays slack through
    ``cable_takeup_time`` of take-up, and not before."""
    core = active_core(paper_rig)
    for k in range(TAUT):
        step(core, 100.0, k)
    t = TAUT * 0.001
    stale = t + paper_rig.safety.safe_after + 0.01  # no setpoint since t: SAFE
    core.update(Frame(0.2, 0.0, 0.5, 10.0, 0.0, 1.0, stale), stale)
    assert core.mode is ModuleMode.SAFE and not core.faults
    k0 = round(stale / 0.001) + 1
    takeup = round(paper_rig.safety.cable.takeup_time / 0.001)
    for k in range(takeup):  # the setpoints flow again: ACTIVE, reeling the cable in
        step(core, 0.3 + NOISE[k % 3], k0 + k, drum_speed=-5.0)
    assert core.mode is ModuleMode.ACTIVE, core.faults  # slack, perhaps still taken up
    step(core, 0.2, k0 + takeup, drum_speed=-5.0)
    assert core.mode is ModuleMode.FAULT and core.faults[0].startswith("cable: broken")


def test_a_cable_gone_slack_while_safe_is_taken_up_not_faulted(paper_rig: Rig) -> None:
    """The frozen agent's case (seen here: a false "cable: broken" after SIGCONT): its cable
    went slack while it stood still; driven again, it is taut within the take-up time."""
    core = active_core(paper_rig)
    for k in range(TAUT):
        step(core, 100.0, k)
    stale = TAUT * 0.001 + 3.0
    core.update(Frame(0.2, 0.0, 0.5, 10.0, 0.0, 1.0, stale), stale)
    assert core.mode is ModuleMode.SAFE
    k0 = round(stale / 0.001) + 1
    for k in range(100):  # 0.1 s of take-up, then taut again
        step(core, 0.2 + NOISE[k % 3] if k < 80 else 60.0, k0 + k,
             drum_speed=-5.0 if k < 80 else 0.0)
    for k in range(100, 1000):
        step(core, 100.0, k0 + k)
    assert core.mode is ModuleMode.ACTIVE and not core.faults


def test_the_coordinator_catches_a_cable_cut_while_its_module_was_safe(paper_rig: Rig
                                                                       ) -> None:
    from tests.test_coordinator_core import POSE, ready, states_at

    core: CoordinatorCore = ready(paper_rig)
    core.cycle(0.0)
    takeup = round(paper_rig.safety.cable.takeup_time / 0.002) + 1  # states at 500 Hz
    script = [(100.0, ModuleMode.ACTIVE)] * (TAUT_STATES + 5) + \
        [(0.3, ModuleMode.SAFE)] * 50 + [(0.3, ModuleMode.ACTIVE)] * takeup
    for k, (tension, mode) in enumerate(script):
        t = 0.002 * (k + 1)
        for s in states_at(paper_rig, POSE):
            s = dataclasses.replace(s, seq=2 * (k + 1))  # 500 Hz of a 1 kHz loop's steps
            if s.id == "right-low":
                s = dataclasses.replace(s, tension=tension, mode=mode)
            core.on_state(s, t)
        core.cycle(t)
    assert core.status(t).out == (
        "right-low: cable: broken (0.3 N for 0.5 s of take-up, floor 30 N)",)


def test_a_cable_being_taken_up_is_not_broken(paper_rig: Rig) -> None:
    core = active_core(paper_rig)
    for k in range(600):  # slack, then bouncing taut and slack: a cable being taken up
        step(core, 0.0 if k < 100 else (40.0 if (k // 50) % 2 else 0.5), k)
    assert core.mode is ModuleMode.ACTIVE and not core.faults


def test_a_sudden_drop_while_paying_out_is_caught(paper_rig: Rig) -> None:
    core = active_core(paper_rig)
    for k in range(TAUT):
        step(core, 200.0, k, wanted=200.0)
    for k, tension in enumerate((60.0, 25.0, 2.0), start=TAUT):  # dropping to slack
        core.on_setpoint(TensionSetpoint(id=core.spec.id, seq=k + 1, epoch=1, tension=200.0),
                         k * 0.001)
        core.update(Frame(tension, 0.0, 0.5, 10.0, 2.0, 1.0, k * 0.001), k * 0.001)
    assert core.mode is ModuleMode.FAULT and core.faults[0].startswith("cable: broken")


def test_the_coordinator_drops_a_module_whose_cable_broke(paper_rig: Rig) -> None:
    from tests.test_coordinator_core import POSE, ready, states_at

    core: CoordinatorCore = ready(paper_rig)
    core.cycle(0.0)
    for k, tension in enumerate([100.0] * (TAUT_STATES + 5) + [0.4, 0.3, 0.3]):
        t = 0.002 * (k + 1)
        for s in states_at(paper_rig, POSE):
            s = dataclasses.replace(s, seq=2 * (k + 1))
            if s.id == "right-low":  # its agent did not say so: the coordinator sees it
                s = dataclasses.replace(s, tension=tension)
            core.on_state(s, t)
        core.cycle(t)
    assert "right-low" not in core.membership.active
    assert core.status(t).out == ("right-low: cable: broken (0.3 N, floor 30 N)",)
    # its reset is refused while the cable reads slack; once taut again, it is a member again
    assert core.reset("right-low") == "the cable still reads 0.3 N (slack)"
    with pytest.raises(KeyError, match="not in rig"):
        core.reset("nope")
    for s in states_at(paper_rig, POSE):
        core.on_state(dataclasses.replace(s, seq=2 * (k + 2)), t + 0.002)
    assert core.reset("right-low") == ""
    assert "right-low" in core.membership.current(t + 0.002) and core.status(t).out == ()


def test_a_cut_cable_in_the_rig_is_survived_and_two_are_safe(paper_rig: Rig) -> None:
    h = Harness(paper_rig, latency_steps=2)
    h.run(7.0)
    origin = h.world.position.copy()
    h.world.cut_cable("right-low")
    h.run(0.002)  # slack for 2 ms: not yet (a sample or two could be noise)
    assert h.agents["right-low"].mode is ModuleMode.ACTIVE
    h.run(paper_rig.safety.cable.confirm_time)  # past the confirm time
    assert h.agents["right-low"].mode is ModuleMode.FAULT
    h.run(3.0)
    assert "right-low" not in h.coordinator.membership.active
    assert h.coordinator.mode is CoordinatorMode.ACTIVE
    assert np.linalg.norm(h.world.position - origin) < 0.02
    assert h.coordinator.status(h.t).out[0].startswith("right-low: cable: broken")
    h.world.cut_cable("right-up")  # the left modules alone cannot hold it, nor near it
    h.run(0.5)
    assert h.coordinator.mode is CoordinatorMode.SAFE  # locked (issue 34: no set-down here)
    assert h.coordinator.status(h.t).set_down.endswith("nor near it: every cable locked")


@pytest.fixture
def rig(shared_rig: SharedRig) -> Iterator[RunningRig]:
    """The session's plain rig; the cut cable spoils it for any test after."""
    yield shared_rig.get()
    shared_rig.spoiled = True


@pytest.mark.integration
@pytest.mark.spoils_rig
async def test_a_cable_cut_over_the_wire_is_survived(rig: RunningRig) -> None:
    ids = rig.rig.module_ids
    assert await until(lambda: rig.settled(ids, 0.02), timeout=40.0), rig.where()
    origin = rig.position()
    t0 = time.monotonic()
    rig.bus.publisher(keys.sim_fault(rig.rig.name)).put(
        SimFault(module="right-low", fault=FaultKind.CUT_CABLE))
    three = tuple(m for m in ids if m != "right-low")
    assert await until(lambda: set(rig.members()) == set(three), timeout=5.0), rig.where()
    state = rig.observer.latest_state("right-low")
    assert state is not None and state.mode is ModuleMode.FAULT
    assert state.faults[0].startswith("cable: broken")
    await asyncio.sleep(1.0)
    assert rig.worst_excursion(t0, origin) < 0.03, rig.where()
    status = rig.fresh_status()
    assert status is not None and status.out and status.out[0].startswith("right-low: cable")


def test_a_frozen_agents_first_states_are_not_a_snap(paper_rig: Rig) -> None:
    """An agent frozen for 3 s: its loop's steps (seq) stopped while the world went on and its
    cable went slack meanwhile. Its states before and after lie two steps apart but 3 s apart
    by their stamps: too far apart to tell a snap from a slow slackening (it was seen here as
    a false "cable: broken" after SIGCONT); a cut is judged on states close in both."""
    from tests.test_coordinator_core import POSE, ready, states_at

    core: CoordinatorCore = ready(paper_rig)
    core.cycle(0.0)
    k = 0
    for k in range(TAUT_STATES + 5):
        for s in states_at(paper_rig, POSE):
            core.on_state(dataclasses.replace(s, seq=2 * (k + 1), stamp=0.002 * (k + 1)),
                          0.002 * (k + 1))
    for j, tension in enumerate((-0.3, -0.2, -0.3), start=1):  # after the freeze
        s = dataclasses.replace(states_at(paper_rig, POSE)[3], tension=tension,
                                seq=2 * (k + 1 + j), stamp=0.002 * (k + 1) + 3.0 + 0.002 * j)
        core.on_state(s, s.stamp)
    assert core.membership.members["right-low"].cable.verdict == ""
