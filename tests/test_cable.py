"""A broken or slack cable, caught within two samples on the agent and on the coordinator:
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

from agents.core import CABLE_TAUT, AgentCore, Frame
from co3mandr.harness import Harness
from coordinator.core import TAUT_STATES, CoordinatorCore
from schemas import keys
from schemas.messages import (
    CoordinatorMode,
    FaultKind,
    ModuleMode,
    SimFault,
    TensionSetpoint,
)
from schemas.rig import Rig
from tests.conftest import RunningRig, SharedRig, until


def active_core(rig: Rig) -> AgentCore:
    core = AgentCore(rig, rig.modules[0])
    core.on_coordinator(1, True)
    return core


def step(core: AgentCore, tension: float, k: int, wanted: float = 100.0) -> None:
    t = k * 0.001
    core.on_setpoint(TensionSetpoint(id=core.spec.id, seq=k + 1, epoch=1, tension=wanted,
                                     ttl_ms=6.0), t)
    core.update(Frame(tension, 0.0, 0.5, 10.0, 0.0, 1.0, t), t)


def test_the_agent_catches_a_cut_cable_within_two_samples(paper_rig: Rig) -> None:
    core = active_core(paper_rig)
    for k in range(CABLE_TAUT + 50):  # a cable that has carried its load a while
        step(core, 100.0, k)
    assert core.mode is ModuleMode.ACTIVE
    step(core, 0.3, CABLE_TAUT + 50)
    assert core.mode is ModuleMode.ACTIVE  # one sample could be noise
    step(core, 0.2, CABLE_TAUT + 51)
    assert core.mode is ModuleMode.FAULT  # the second says so, in this very state
    assert core.faults == ["cable: broken (0.2 N, floor 30 N)"]
    assert core.state(0.0).mode is ModuleMode.FAULT


def test_a_cable_being_taken_up_is_not_broken(paper_rig: Rig) -> None:
    core = active_core(paper_rig)
    for k in range(600):  # slack, then bouncing taut and slack: a cable being taken up
        step(core, 0.0 if k < 100 else (40.0 if (k // 50) % 2 else 0.5), k)
    assert core.mode is ModuleMode.ACTIVE and not core.faults


def test_a_sudden_drop_while_paying_out_is_caught(paper_rig: Rig) -> None:
    core = active_core(paper_rig)
    for k in range(CABLE_TAUT + 50):
        step(core, 200.0, k, wanted=200.0)
    for k, tension in enumerate((60.0, 25.0), start=CABLE_TAUT + 50):  # dropping, yet carrying
        core.on_setpoint(TensionSetpoint(id=core.spec.id, seq=k + 1, epoch=1, tension=200.0,
                                         ttl_ms=6.0), k * 0.001)
        core.update(Frame(tension, 0.0, 0.5, 10.0, 2.0, 1.0, k * 0.001), k * 0.001)
    assert core.mode is ModuleMode.FAULT and core.faults[0].startswith("cable: broken")


def test_the_coordinator_drops_a_module_whose_cable_broke(paper_rig: Rig) -> None:
    from tests.test_coordinator_core import POSE, ready, states_at

    core: CoordinatorCore = ready(paper_rig)
    core.cycle(0.0)
    for k, tension in enumerate([100.0] * (TAUT_STATES + 5) + [0.4, 0.3]):
        t = 0.002 * (k + 1)
        for s in states_at(paper_rig, POSE):
            if s.id == "right-low":  # its agent did not say so: the coordinator sees it
                s = dataclasses.replace(s, tension=tension)
            core.on_state(s, t)
        core.cycle(t)
    assert "right-low" not in core.active
    assert core.status(t).out == ("right-low: cable: broken (0.3 N, floor 30 N)",)


def test_a_cut_cable_in_the_rig_is_survived_and_two_are_safe(paper_rig: Rig) -> None:
    h = Harness(paper_rig, latency_steps=2)
    h.run(7.0)
    origin = h.world.position.copy()
    h.world.cut_cable("right-low")
    h.run(0.002)
    assert h.agents["right-low"].mode is ModuleMode.FAULT
    h.run(3.0)
    assert "right-low" not in h.coordinator.active
    assert h.coordinator.mode is CoordinatorMode.ACTIVE
    assert np.linalg.norm(h.world.position - origin) < 0.02
    assert h.coordinator.status(h.t).out[0].startswith("right-low: cable: broken")
    h.world.cut_cable("right-up")  # the left modules alone cannot hold it
    h.run(0.5)
    assert h.coordinator.mode is CoordinatorMode.SAFE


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
