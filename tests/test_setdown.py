"""The controlled set-down (issue 34): where the planner sends the payload, and the spatial box
losing a lower cable at its hold: lowered where the seven can hold it, the tensions within
their bounds, the operator told why, motion commands refused, the e-stop overriding it."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from co3mandr.bench.harness import Harness
from co3mandr.rig.status import format_status
from coordinator.setdown import MARGIN, STEP, SetDownPlanner
from coordinator.workspace import Reach
from schemas.messages import CoordinatorMode
from schemas.rig import Rig

LEFT = ("left-up", "left-low")


def test_the_ways_are_tried_nearest_first_every_step(paper_rig: Rig) -> None:
    planner = SetDownPlanner(paper_rig)
    here = np.array([0.1, 0.0, 1.0])
    ways = planner.ways(here, paper_rig.module_ids)
    distances = [float(np.linalg.norm(p - here)) for p in ways]
    assert np.all(np.diff(distances) >= -1e-9) and distances[0] == pytest.approx(STEP)
    ground = paper_rig.payload.home_position[2]
    assert any(np.allclose(p, [0.1, 0.0, ground + 0.05], atol=1e-9) for p in ways)  # down
    assert max(distances) <= float(np.linalg.norm(planner.under(LEFT, ground) - here)) + 1e-9


def test_a_payload_too_heavy_here_is_set_down_lower_where_it_holds_with_margin(
        paper_rig: Rig) -> None:
    heavy = dataclasses.replace(paper_rig, payload=dataclasses.replace(
        paper_rig.payload, mass=paper_rig.payload.mass * 3.0))
    here = np.array([0.1, 0.0, 1.0])
    assert not Reach(heavy).holds(here, np.eye(3))
    plan = SetDownPlanner(heavy).plan(here, np.eye(3), heavy.module_ids)
    assert plan.held and plan.goal[2] < here[2] and plan.members == heavy.module_ids
    # with the margin: its cables' ranges drawn in by a tenth, the goal still holds
    narrow = dataclasses.replace(heavy, modules=tuple(
        dataclasses.replace(m, t_max=m.t_max - MARGIN * (m.t_max - m.t_min))
        for m in heavy.modules))
    assert Reach(narrow).holds(plan.goal, np.eye(3))
    # the nearest: a step less far down does not hold
    assert not Reach(narrow).holds(plan.goal + np.array([0.0, 0.0, STEP]), np.eye(3))
    assert "the 4 members cannot hold the payload where it is: set down to" in plan.why


def test_two_cables_on_one_side_hold_it_nowhere_near(paper_rig: Rig) -> None:
    plan = SetDownPlanner(paper_rig).plan([0.0, 0.0, 1.0], np.eye(3), LEFT)
    assert not plan.held and plan.why.startswith("right-up, right-low lost: the 2 left")
    assert SetDownPlanner.keeps_locked(plan, LEFT)
    assert not SetDownPlanner.keeps_locked(plan, (*LEFT, "right-up"))  # one back
    assert not SetDownPlanner.keeps_locked(None, LEFT)


def test_the_box_losing_a_lower_cable_is_set_down_where_the_seven_hold_it(
        spatial_rig: Rig) -> None:
    """se-low cut at the hold (the campaign's case: locked, it swung 12 mm and came back in
    1.1 s): set down, the remaining tensions under their ``t_max``, the operator told why,
    motion refused; the e-stop overrides it."""
    h = Harness(spatial_rig, seed=0, latency_steps=1, bus_latency_steps=1)
    h.run(8.0)
    assert h.coordinator.mode is CoordinatorMode.ACTIVE
    rest = [i for i, m in enumerate(spatial_rig.module_ids) if m != "se-low"]
    t_max = np.array([spatial_rig.modules[i].t_max for i in rest])
    h.world.cut_cable("se-low")
    peak, modes = 0.0, set()
    for _ in range(1500):
        h.step()
        peak = max(peak, float(np.max(h.world.tensions[rest] / t_max)))
        modes.add(h.coordinator.mode)
    assert h.coordinator.mode is CoordinatorMode.SET_DOWN and CoordinatorMode.SAFE not in modes
    status = h.coordinator.status(h.t)
    assert status.set_down.startswith("se-low lost: the 7 left members cannot hold the payload")
    assert status.source == "set-down" and status.set_down in format_status(status)
    assert peak <= 1.0, peak
    reply = h.command("goto", position=list(spatial_rig.control.hold_position))
    assert not reply.ok and "setting the payload down" in reply.message
    held = copy.deepcopy(h)
    h.coordinator.on_estop(True)
    h.run(0.01)
    assert h.coordinator.mode is CoordinatorMode.SAFE
    # let be, it is held where it was set down: ACTIVE again, the tensions still bounded
    for _ in range(12):  # 9.5 s measured
        held.run(1.0)
        peak = max(peak, float(np.max(held.world.tensions[rest] / t_max)))
        if held.coordinator.mode is CoordinatorMode.ACTIVE:
            break
    assert held.coordinator.mode is CoordinatorMode.ACTIVE and peak <= 1.0, peak
    assert held.command("goto", position=list(held.world.position)).ok
