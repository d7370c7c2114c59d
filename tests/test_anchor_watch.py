"""The anchor watch in the in-process harness: a module whose base slides, tips or creeps is
caught, the payload held, its base re-estimated and the work resumed; a rig at work with its
sensors' noise raises no false alarm (coordinator/anchorwatch.py)."""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest

from co3mandr.bench.harness import Harness
from schemas.rig import Rig

DETECT = 0.2  # s: the bound for a 2 cm slide or a 2 degree tip
REESTIMATE = 10.0  # s: the bound to a 10 mm estimate


@pytest.fixture(scope="module")
def watched(paper_rig: Rig) -> Harness:
    """The paper rig with its anchor watch on, lifted to its hold (tests work on copies)."""
    rig = dataclasses.replace(paper_rig, safety=dataclasses.replace(paper_rig.safety,
                                                                    anchor_watch=True))
    h = Harness(rig, latency_steps=2, bus_latency_steps=1)
    h.run(7.0)
    assert not h.coordinator.watch.reason
    return h


def _until(h: Harness, seconds: float, done: object) -> float | None:
    """Step until ``done(h)`` holds (at most ``seconds``); the time it took, or None."""
    start = h.t
    for _ in range(round(seconds / h.dt)):
        h.step()
        if done(h):  # type: ignore[operator]
            return h.t - start
    return None


def _exit_error(h: Harness, module_id: str) -> float:
    """How far the coordinator's exit point of a module is from the true one (m)."""
    i = h.rig.module_ids.index(module_id)
    return float(np.linalg.norm(h.coordinator.placement.anchors[i] - h.world.anchors[i]))


@pytest.mark.parametrize(("offset", "tilt", "over"),
                         [((0.0, 0.02, 0.0), (0.0, 0.0), 0.1),
                          ((0.0, 0.0, 0.0), (math.radians(2.0), 0.0), 0.2)],
                         ids=["slide 2 cm", "tip 2 deg"])
def test_a_base_that_slides_or_tips_is_caught_held_reestimated_and_work_resumes(
        watched: Harness, offset: tuple[float, float, float], tilt: tuple[float, float],
        over: float) -> None:
    """A slip across the cable in 0.1 s, a tip sideways in 0.2 s (a slip toward the payload
    in that time slackens the cable faster than its drum takes it up: the broken-cable
    detector's, not the watch's; a 2 deg tip toward it moves the 2.5 m high pulley 9 cm)."""
    h = copy.deepcopy(watched)
    h.world.shift_base("left-up", offset, tilt, over)
    caught = _until(h, 1.0, lambda h: bool(h.coordinator.watch.suspect))
    assert caught is not None and caught < DETECT, caught
    assert h.coordinator.watch.suspect == "left-up"
    status = h.coordinator.status(h.t)
    assert "left-up" in status.anchor_watch and status.source == "stop"
    refused = h.command("goto", position=[0.2, 0.0, 1.0])
    assert not refused.ok and "anchor watch" in refused.message
    done = _until(h, REESTIMATE, lambda h: not h.coordinator.watch.suspect)
    assert done is not None, h.coordinator.watch.reason
    assert _exit_error(h, "left-up") < 0.01
    moved = h.command("goto", position=[0.2, 0.0, 1.0])
    assert moved.ok, moved.message
    h.run(float(moved.data["duration_s"]) + 1.0)
    assert np.linalg.norm(h.world.position - [0.2, 0.0, 1.0]) < 0.01
    assert not h.coordinator.watch.suspect


def test_a_creeping_base_is_caught_before_it_has_moved_2_cm(watched: Harness) -> None:
    """1 cm a minute, from 9 mm already crept (not yet a move: the watch says nothing) to
    save the test its first 54 s: caught once the misfit passes 1 cm, before 2 cm."""
    h = copy.deepcopy(watched)
    speed, head_start = 0.01 / 60.0, 0.009
    h.world.shift_base("right-low", (0.0, 0.0, -head_start), over=1.0)
    h.run(2.0)
    assert not h.coordinator.watch.suspect, h.coordinator.watch.reason
    h.world.shift_base("right-low", (0.0, 0.0, -0.02), over=0.02 / speed)
    caught = _until(h, (0.02 - head_start) / speed, lambda h: bool(h.coordinator.watch.suspect))
    assert caught is not None, "not caught before 2 cm"
    assert h.coordinator.watch.suspect == "right-low"
    assert head_start + caught * speed < 0.02


def test_no_false_alarm_holding_moving_joining_and_leaving(watched: Harness) -> None:
    """The sensors' noise over 10 s of holding, a square path, a module leaving and one
    joining: the watch says nothing (a 10-minute hold and 10 loops: docs/benchmarks.md)."""
    h = copy.deepcopy(watched)
    alarms: list[str] = []
    h.before_step.append(lambda h: alarms.append(h.coordinator.watch.reason)
                         if h.coordinator.watch.reason and not alarms else None)
    h.run(10.0)
    square = [[0.4, 0.0, 1.0], [0.4, 0.0, 1.4], [-0.4, 0.0, 1.4], [-0.4, 0.0, 1.0],
              [0.0, 0.0, 1.0]]
    reply = h.command("path", waypoints=square)
    assert reply.ok, reply.message
    h.run(float(reply.data["duration_s"]) + 1.0)
    h.remove("left-low")
    h.run(3.0)
    h.add("left-low")
    h.run(5.0)
    assert set(h.coordinator.membership.active) == set(h.rig.module_ids)
    assert not alarms, alarms
