"""Carrying beyond the modules' reach (issue 31): the plan of moves and relocations, found within
its budget or refused naming where it stops, its steps over the wire, and the carry made step by
step in the harness (held by an e-stop, ended by a refusal)."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest

from co3mandr.bench.harness import Harness
from co3mandr.shipped import rig_path
from coordinator.plan import Step, steps_from_args
from coordinator.planner import PLAN_BUDGET, CarryPlanner
from schemas.messages import CoordinatorMode
from schemas.rig import Mobility, Rig
from schemas.rigfile import load_rig

START, GOAL = (-10.5, 0.0, 0.8), (17.0, 0.0, 0.8)


@pytest.fixture(scope="module")
def gap_rig() -> Rig:
    return load_rig(rig_path("gap-crossing"))


def test_a_plan_takes_the_payload_across_within_its_budget(gap_rig: Rig) -> None:
    """The shipped gap crossing: a plan from the start to the far bank, 27.5 m, found within
    issue 31's 10 s of CPU, every step with the planner's margin below the ceilings, each
    relocation of one module to a site of its own, the payload ending at the goal; the
    starting placement reaches less than a third of the way."""
    planner = CarryPlanner(gap_rig)
    began = time.process_time()
    plan = planner.plan(START, GOAL)
    took = time.process_time() - began
    assert plan.ok, plan.reason
    assert took <= PLAN_BUDGET
    assert planner.reach(START, GOAL) * 3.0 <= math.dist(START, GOAL)
    assert plan.steps[-1].kind == "move" and plan.steps[-1].to == pytest.approx(GOAL)
    assert plan.headroom >= planner.margin - 1e-6
    sites = {m.id: m.mobility.sites for m in gap_rig.modules if m.mobility is not None}
    for step in plan.steps:
        if step.kind == "relocate":
            assert any(math.dist(step.to, s) < 1e-9 for s in sites[step.module])
    xs = [s.to[0] for s in plan.steps if s.kind == "move"]
    assert xs == sorted(xs)  # forward only
    assert plan.relocations >= 4 and plan.lines()[-1].startswith(f"{len(plan.steps)} steps")


def test_a_plan_that_cannot_be_made_is_refused_where_it_stops(gap_rig: Rig) -> None:
    """With 120 N of margin no relocation can be made from the start: the refusal names how
    far the payload gets; a payload the modules cannot hold where it is is refused at once."""
    plan = CarryPlanner(gap_rig, margin=120.0).plan(START, GOAL)
    assert not plan.ok and "gets no further than" in plan.reason
    assert plan.relocations == 0
    held = CarryPlanner(gap_rig).plan((4.0, 0.0, 0.8), GOAL)  # over the gap, far from both
    assert not held.ok and "cannot hold the payload where it is" in held.reason


def test_the_steps_go_over_the_wire_and_bad_ones_are_named(gap_rig: Rig) -> None:
    plan = CarryPlanner(gap_rig).plan(START, GOAL)
    back = steps_from_args([s.args() for s in plan.steps], gap_rig)
    assert [(s.kind, s.to, s.module) for s in back] == \
        [(s.kind, s.to, s.module) for s in plan.steps]
    for bad, words in (([], "must be a list"),
                       ([{"kind": "fly", "to": [0, 0, 0]}], r"steps\[0\] must have kind"),
                       ([{"kind": "move", "to": [0, 0]}], r"steps\[0\].to"),
                       ([{"kind": "move", "to": [0, 0, 1]},
                         {"kind": "relocate", "to": [0, 0, 0], "module": "nobody"}],
                        r"steps\[1\].module")):
        with pytest.raises(ValueError, match=words):
            steps_from_args(bad, gap_rig)


def _mobile_paper(paper_rig: Rig) -> Rig:
    base = paper_rig.module("left-up").base_position
    return dataclasses.replace(paper_rig, modules=tuple(
        dataclasses.replace(m, mobility=Mobility(0.3, 0.2, (base, (-3.0, 0.0, 0.0))))
        if m.id == "left-up" else m for m in paper_rig.modules))


def _carry(h: Harness, steps: list[Step], seconds: float) -> None:
    reply = h.command("carry", steps=[s.args() for s in steps])
    assert reply.ok, reply.message
    _carry_on(h, seconds)


def test_a_carry_is_made_step_by_step_and_an_estop_holds_it(paper_rig: Rig) -> None:
    """A move, a relocation and a move made by ``carry`` in the harness, an e-stop during the
    first move: held, then the move given again from where the payload is, and the rest
    made; the payload at the goal, the module's new base where it drove."""
    rig = _mobile_paper(paper_rig)
    h = Harness(rig, latency_steps=1, bus_latency_steps=1)
    h.run(8.0)
    steps = [Step("move", (0.3, 0.0, 1.0), 0.0, 0.0),
             Step("relocate", (-3.0, 0.0, 0.0), 0.0, 0.0, "left-up", 0.0),
             Step("move", (0.0, 0.0, 1.0), 0.0, 0.0)]
    reply = h.command("carry", steps=[s.args() for s in steps])
    assert reply.ok, reply.message
    assert "under way" in h.command("carry", steps=[s.args() for s in steps]).message
    h.run(0.5)
    h.coordinator.on_estop(True)
    h.run(0.5)
    assert h.coordinator.mode is CoordinatorMode.SAFE
    carry = h.coordinator.carry
    assert carry is not None and not carry.over and carry.index == 0
    h.coordinator.on_estop(False)
    _carry_on(h, 40.0)
    assert carry.done, carry.words()
    assert h.coordinator.status(h.t).carry.startswith("done")
    assert float(np.linalg.norm(h.world.position - (0.0, 0.0, 1.0))) <= 0.02
    assert h.world.base_poses[0].base == pytest.approx((-3.0, 0.0, 0.0))


def _carry_on(h: Harness, seconds: float) -> None:
    for _ in range(round(seconds / h.dt)):  # bounded
        h.step()
        carry = h.coordinator.carry
        if carry is not None and carry.over:
            return


def test_a_step_refused_ends_the_carry_and_the_payload_stays_held(paper_rig: Rig) -> None:
    """A relocation to a place that is none of the module's sites, second in the plan, is
    refused when its turn comes (each step is checked as it begins): the carry fails there,
    naming why, the payload held where the move left it."""
    h = Harness(_mobile_paper(paper_rig), latency_steps=1, bus_latency_steps=1)
    h.run(8.0)
    _carry(h, [Step("move", (0.2, 0.0, 1.0), 0.0, 0.0),
               Step("relocate", (-3.5, 0.0, 0.0), 0.0, 0.0, "left-up", 0.0)], 15.0)
    carry = h.coordinator.carry
    assert carry is not None and carry.failed and not carry.done
    assert carry.words().startswith("failed at step 2") and "sites" in carry.words()
    h.run(1.0)
    assert h.coordinator.mode is CoordinatorMode.ACTIVE and h.coordinator.relocation is None
    assert float(np.linalg.norm(h.world.position - (0.2, 0.0, 1.0))) <= 0.01
