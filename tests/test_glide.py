"""Modules that drive while they carry (issue 31): the planner's glides, the ``glide`` command's
checks, a glide in the harness on the gap rig, and every edge of its table."""

from __future__ import annotations

import math

import numpy as np
import pytest

from co3mandr.bench.harness import Harness
from co3mandr.experiments.cross import far_goal
from co3mandr.shipped import rig_path
from coordinator.glide import GLIDE, GLIDE_BOUND
from coordinator.moves import ARRIVAL_SLACK, SETTLE_LIMIT, Phase
from coordinator.plan import MARGIN, Step, steps_from_args
from coordinator.planner import PLAN_BUDGET, CarryPlanner
from schemas.messages import CoordinatorMode
from schemas.rig import Rig
from schemas.rigfile import load_rig

LEFT = ("left-up", "left-low")


@pytest.fixture(scope="module")
def gap_rig() -> Rig:
    """The shipped gap-crossing rig (E5)."""
    return load_rig(rig_path("gap-crossing"))


def test_the_planner_walks_the_plank_across_by_glides(gap_rig: Rig) -> None:
    """By glides the plan crosses the gap with no relocation: each glide drives one stack one
    site on, every base of it the same way, the payload along the line no further than they
    went and not back, with the margin below the ceilings all along; found within
    issue 31's 10 s, and quicker to make than by relocations."""
    planner = CarryPlanner(gap_rig, glide=True)
    hold = gap_rig.control.hold_position
    plan = planner.plan(hold, far_goal(gap_rig), budget=PLAN_BUDGET)
    assert plan.ok, plan.reason
    assert plan.relocations == 0 and plan.glides >= 4
    assert {s.kind for s in plan.steps} == {"move", "glide"}
    here = np.asarray(hold, dtype=float)
    bases = {m.id: np.asarray(m.base_position) for m in gap_rig.modules}
    for step in plan.steps:
        if step.kind == "glide":
            ways = [np.subtract(site, bases[m]) for m, site in zip(step.modules, step.sites,
                                                                   strict=True)]
            assert all(np.allclose(w, ways[0]) for w in ways)
            assert 0.0 <= step.to[0] - here[0] <= ways[0][0] + 1e-9
            assert step.headroom >= MARGIN - 1e-6
            bases.update({m: np.asarray(site) for m, site in zip(step.modules, step.sites,
                                                                 strict=True)})
        here = np.asarray(step.to)
    assert here == pytest.approx(far_goal(gap_rig))
    by_relocations = CarryPlanner(gap_rig).plan(hold, far_goal(gap_rig))
    assert plan.time < by_relocations.time


def test_a_glide_step_goes_over_the_wire_and_bad_ones_are_named(gap_rig: Rig) -> None:
    step = Step("glide", (1.0, 0.0, 0.8), 0.0, 0.0, modules=LEFT,
                sites=((-9.0, 0.0, 0.0), (-9.0, 0.0, 0.0)))
    assert steps_from_args([step.args()], gap_rig) == (step,)
    with pytest.raises(ValueError, match=r"steps\[0\].sites"):
        steps_from_args([{**step.args(), "sites": [[-9.0, 0.0, 0.0]]}], gap_rig)
    with pytest.raises(ValueError, match=r"steps\[0\].modules"):
        steps_from_args([{**step.args(), "modules": ["left-up", "nobody"]}], gap_rig)
    with pytest.raises(ValueError, match=r"steps\[0\].sites\[1\]"):
        steps_from_args([{**step.args(), "sites": [[-9.0, 0.0, 0.0], [1.0, "x", 0.0]]}],
                        gap_rig)


def test_the_glide_command_refuses_what_cannot_be_done(gap_rig: Rig) -> None:
    """Refused, saying why: two bases that do not drive the same way, a place that is no
    site, and a glide the modules cannot carry with the margin asked; nothing begins."""
    h = Harness(gap_rig, seed=5, latency_steps=1, bus_latency_steps=1)
    h.run(8.0)
    here = [float(v) for v in h.coordinator.estimator.position]
    ahead = [here[0] + 3.0, here[1], here[2]]
    apart = h.command("glide", modules=list(LEFT), sites=[[-9.0, 0.0, 0.0], [-6.0, 0.0, 0.0]],
                      to=ahead)
    assert not apart.ok and "the same way" in apart.message
    nowhere = h.command("glide", modules=list(LEFT), sites=[[-10.0, 0.0, 0.0]] * 2, to=ahead)
    assert not nowhere.ok and "sites" in nowhere.message
    heavy = h.command("glide", modules=list(LEFT), sites=[[-9.0, 0.0, 0.0]] * 2, to=ahead,
                      margin=250.0)
    assert not heavy.ok and "cannot hold the payload" in heavy.message
    assert h.coordinator.glide is None and h.coordinator.glides == 0


def test_a_glide_carries_the_payload_along_its_path(gap_rig: Rig) -> None:
    """The plan's first move and glide: the left stack drives 3 m on while it carries (its
    odometry up to 5 % off), the payload with it within issue 31's 2 cm of its path (the
    line to its goal) all along, and at its goal; every cable taut and within what its drive
    can pull (its current limit: 630 N, the QP's ceiling 600 N, the load cells' noise tens of
    newtons); the glided bases placed anew within 20 mm of their truth."""
    h = Harness(gap_rig, seed=5, latency_steps=1, bus_latency_steps=1)
    h.run(8.0)
    core, world = h.coordinator, h.world
    plan = CarryPlanner(gap_rig, glide=True).plan(
        tuple(float(v) for v in core.estimator.position), far_goal(gap_rig))
    steps = list(plan.steps[:2])
    assert [s.kind for s in steps] == ["move", "glide"], plan.lines()
    assert h.command("carry", steps=[s.args() for s in steps], margin=plan.margin).ok
    most = np.array([m.drive.current_limit * m.drive.newtons_per_amp() for m in gap_rig.modules])
    start = world.position.copy()
    line = np.asarray(far_goal(gap_rig)) - start
    line /= np.linalg.norm(line)
    off, low, high = 0.0, math.inf, -math.inf
    for _ in range(round((plan.steps[0].time + plan.steps[1].time + 20.0) / h.dt)):
        h.step()
        d = world.position - start
        off = max(off, float(np.linalg.norm(d - (d @ line) * line)))
        if core.glide is not None and core.glide.phase is Phase.DRIVE:
            low = min(low, float(world.tensions.min()))
            high = max(high, float((world.tensions - most).max()))
        if core.carry is not None and core.carry.over:
            break
    assert core.carry is not None and core.carry.done, core.carry.words()
    assert float(np.linalg.norm(world.position - np.asarray(steps[1].to))) <= 0.02
    assert off <= 0.020, off
    assert low > 0.5 * min(m.t_min for m in gap_rig.modules) and high < 0.0
    for m in LEFT:
        i = world.index(m)
        assert math.dist(core.placement.bases[i], world.base_poses[i].base) <= GLIDE_BOUND
    assert core.mode is CoordinatorMode.ACTIVE


def test_every_edge_of_the_glide_table_is_taken(gap_rig: Rig,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    """A glide stopped by an e-stop while it drives holds (its bases stopped where they
    are), goes on once released; stopped again while its cables are read, reads them anew,
    and is placed; one whose vehicles never answer is stuck after its time (and may be
    given again); one whose bases are never found within their bound is stuck after its
    readings' time. Together they take every edge of the table."""
    h = Harness(gap_rig, seed=5, latency_steps=1, bus_latency_steps=1)
    h.run(8.0)
    core, world = h.coordinator, h.world
    taken: list = []

    def glide(sites: float, to: float, limit: float) -> None:
        here = [float(v) for v in core.estimator.position]
        reply = h.command("glide", modules=list(LEFT), sites=[[sites, 0.0, 0.0]] * 2,
                          to=[to, here[1], here[2]])
        assert reply.ok, reply.message
        g = core.glide
        assert g is not None
        pending = [Phase.DRIVE, Phase.SETTLE] if sites == -9.0 else []
        for _ in range(round(limit / h.dt)):
            h.step()
            if pending and g.phase is pending[0] and (g.phase is Phase.SETTLE or
                                                      world.odometry(LEFT[0]).moving):
                phase = pending.pop(0)
                core.on_estop(True)
                h.run(0.3)
                assert core.mode is CoordinatorMode.SAFE
                if phase is Phase.DRIVE:
                    assert g.phase is Phase.HELD
                    assert not any(world.odometry(m).moving for m in LEFT)
                core.on_estop(False)
            if g.over:
                break
        assert not pending
        taken.extend(g.taken)
        assert (core.glide is None) == (g.phase is Phase.DONE)

    glide(-9.0, -7.7, 40.0)
    assert taken[-1].target is Phase.DONE
    h.silent_vehicles.update(LEFT)
    glide(-6.0, -4.7, 40.0 + ARRIVAL_SLACK)
    assert taken[-1].target is Phase.STUCK
    h.silent_vehicles.clear()
    monkeypatch.setattr("coordinator.glide.GLIDE_BOUND", 0.0)  # never tight
    glide(-6.0, -4.7, 40.0 + SETTLE_LIMIT)
    assert taken[-1].target is Phase.STUCK
    assert set(taken) == set(GLIDE.table)
    assert core.mode is CoordinatorMode.ACTIVE
