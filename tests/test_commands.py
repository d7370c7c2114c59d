"""Operator motion commands on the coordinator's core: bad arguments change nothing and say
what was wrong; accepted ones move the payload in the in-process rig (the same agent and
coordinator code as the processes, on a simulated clock)."""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
import pytest

from co3mandr.bench.harness import Harness
from co3mandr.rig.client import late_renewal
from schemas.messages import CoordinatorMode
from schemas.rig import Rig
from sim.operator import ScriptedOperator, walk
from tests.support.rigs import patched

LATENCY = 2


@pytest.fixture(scope="module")
def lifted(paper_rig: Rig) -> Harness:
    """The paper rig lifted to its hold (tests that move it work on a copy)."""
    h = Harness(paper_rig, latency_steps=LATENCY)
    h.run(7.0)
    assert h.coordinator.arrived(h.t)
    return h


BAD: list[tuple[str, dict[str, Any], str]] = [
    ("goto", {}, "needs args.position"),
    ("goto", {"position": [0.0, 0.0]}, "list of 3 numbers"),
    ("goto", {"position": [0.0, 0.3, 1.0]}, "does not control y"),
    ("goto", {"position": [0.2, 0.0, 1.0], "rpy": [0.0, 0.2, 0.0]}, "orientation"),
    ("goto", {"position": [0.2, 0.0, 1.0], "speed": -1.0}, "args.speed must be a number > 0"),
    ("goto", {"position": [0.2, 0.0, 1.0], "speed": 3.0}, "above the rig's limit"),
    ("goto", {"position": [9.0, 0.0, 1.0]}, "workspace box"),
    ("goto", {"position": [1.5, 0.0, 2.2]}, "wrench-feasible"),
    ("path", {}, "either args.square"),
    ("path", {"square": 1.0, "waypoints": [[0.0, 0.0, 1.0]]}, "either args.square"),
    ("path", {"square": 1.0, "plane": "xy"}, "does not control the xy plane"),
    ("path", {"square": 1.0, "plane": "ab"}, "args.plane"),
    ("path", {"square": 3.5}, "waypoint 0 (-1.750, 0.000, -0.750) m, outside the workspace"),
    ("path", {"waypoints": [[0.0, 0.0]]}, "3 or 6 numbers"),
    ("path", {"waypoints": [1.0, 2.0, 3.0]}, "list of [x, y, z]"),
    ("path", {"square": 1.0, "loops": 0}, "args.loops"),
    ("path", {"square": 1.0, "loops": 1.5}, "args.loops"),
    ("jog", {"velocity": [0.0, 0.1, 0.0]}, "does not control y"),
    ("jog", {"velocity": [0.1, 0.0, 0.0], "ttl_ms": 5000.0}, "args.ttl_ms"),
    ("jog", {"velocity": [0.1, 0.0, 0.0], "angular_velocity": [0.0, 0.1, 0.0]},
     "does not control y"),
    ("amplify", {"on": "yes"}, "args.on"),
    ("amplify", {"on": False}, "not on"),
    ("amplify", {"mass": 0.0}, "args.mass"),
    ("dance", {}, "unknown command"),
]


@pytest.mark.parametrize(("name", "args", "problem"), BAD, ids=[f"{b[0]}-{i}"
                                                                 for i, b in enumerate(BAD)])
def test_a_bad_command_changes_nothing_and_says_why(lifted: Harness, name: str,
                                                    args: dict[str, Any], problem: str) -> None:
    core = lifted.coordinator
    before = (core.director.source, core.director.motion, core.director.goal.copy())
    reply = lifted.command(name, **args)
    assert not reply.ok
    assert problem in reply.message, reply.message
    assert (core.director.source, core.director.motion) == before[:2]
    assert core.director.goal == pytest.approx(before[2])


def test_motion_commands_are_refused_while_safe(paper_rig: Rig) -> None:
    h = Harness(paper_rig, latency_steps=LATENCY)
    h.run(1.0)
    h.coordinator.on_estop(True)
    h.run(0.1)
    reply = h.command("goto", position=[0.0, 0.0, 1.0])
    assert not reply.ok and "SAFE" in reply.message
    assert h.coordinator.mode is CoordinatorMode.SAFE


def test_goto_and_path_arrive_and_report_their_duration(paper_rig: Rig, lifted: Harness) -> None:
    h = copy.deepcopy(lifted)  # lifted once for the module: 7 s of simulated time
    reply = h.command("goto", position=[0.5, 0.0, 1.3], speed=0.2)
    assert reply.ok and reply.data["source"] == "goto"
    h.run(reply.data["duration_s"] + 1.0)
    tolerance = paper_rig.control.position_tolerance
    assert np.linalg.norm(h.world.position - [0.5, 0.0, 1.3]) < tolerance
    assert h.coordinator.arrived(h.t)
    status = h.coordinator.status(h.t)
    assert status.arrived and status.motion == reply.data["motion"]
    reply = h.command("path", waypoints=[[0.0, 0.0, 1.0], [-0.5, 0.0, 1.2]], loops=2)
    assert reply.ok, reply.message
    h.run(reply.data["duration_s"] * 0.25)
    assert not h.coordinator.arrived(h.t)  # under way
    h.run(reply.data["duration_s"] * 0.75 + 1.0)
    assert np.linalg.norm(h.world.position - [-0.5, 0.0, 1.2]) < tolerance


def test_a_switch_mid_motion_does_not_jump_the_tensions(paper_rig: Rig, lifted: Harness) -> None:
    h = copy.deepcopy(lifted)  # lifted once for the module: 7 s of simulated time
    h.command("goto", position=[0.8, 0.0, 1.0])
    h.run(1.5)  # at top speed
    commanded = []
    h.command("stop")
    for _ in range(300):
        h.run(0.002)
        commanded.append([sp.tension for sp in h.last.setpoints])  # type: ignore[union-attr]
    steps = np.abs(np.diff(np.array(commanded), axis=0))
    assert steps.max() < paper_rig.safety.setpoint_step_max  # not even at the cap
    h.run(2.0)
    assert np.linalg.norm(h.world.velocity) < 0.01  # stopped, and holds


def test_a_jog_moves_the_payload_and_stops_when_it_is_not_renewed(paper_rig: Rig,
                                                                  lifted: Harness) -> None:
    h = copy.deepcopy(lifted)  # lifted once for the module: 7 s of simulated time
    start = h.world.position.copy()
    for _ in range(10):
        reply = h.command("jog", velocity=[0.0, 0.0, 0.1], ttl_ms=300.0)
        assert reply.ok and reply.data["lapsed_ms"] == 0.0  # renewed in time
        h.run(0.1)
    assert h.world.position[2] - start[2] > 0.05
    h.run(0.3)  # 0.4 s after the last renewal: 100 ms after its jog had lapsed
    late = h.command("jog", velocity=[0.0, 0.0, 0.1], ttl_ms=300.0)
    assert late.ok and late.data["lapsed_ms"] == pytest.approx(100.0, abs=2.0)
    assert "after the jog had lapsed" in late.message
    assert late_renewal(late).startswith("a jog renewal came 100 ms after its jog had lapsed")
    h.run(1.5)  # no renewal: the ttl runs out
    z = h.world.position[2]
    h.run(1.0)
    assert abs(h.world.position[2] - z) < 0.003
    assert h.coordinator.director.source is not None and h.coordinator.director.source.done(h.t)


@pytest.mark.parametrize("bus_latency_ms", [0, 20])
def test_amplification_follows_the_operator_stably(paper_rig: Rig, bus_latency_ms: int) -> None:
    h = Harness(paper_rig, latency_steps=LATENCY, bus_latency_steps=bus_latency_ms)
    h.run(7.0)
    assert h.command("amplify").ok
    h.run(3.0)  # nobody pushes: it stays
    rest = h.world.position.copy()
    assert np.linalg.norm(rest - paper_rig.control.hold_position) < 0.01
    operator = ScriptedOperator(rest, walk(0.4, 0.0, 3.0)[:2], h.t)
    forces = []

    def push(hh: Harness) -> None:
        f = operator.force(hh.t, hh.world.position, hh.world.velocity)
        hh.world.set_external_wrench(np.concatenate([f, np.zeros(3)]))
        forces.append(float(np.linalg.norm(f)))

    h.before_step.append(push)
    h.run(2.0)  # halfway out
    assert h.world.position[0] - rest[0] > 0.15  # it followed the hand
    h.run(operator.end - h.t + 2.0)
    weight = paper_rig.payload.mass * 9.81
    assert max(forces) < 0.4 * weight  # the rig carried the weight: not the operator
    assert np.linalg.norm(h.world.position - rest) < 0.05  # back where the hand brought it
    assert np.linalg.norm(h.world.velocity) < 0.02  # settled, no oscillation


def test_amplify_off_stops_and_holds(paper_rig: Rig) -> None:
    h = Harness(patched(paper_rig, "control"), latency_steps=LATENCY)
    h.run(7.0)
    assert h.command("amplify", mass=20.0, damping=200.0).ok
    reply = h.command("amplify", on=False)
    assert reply.ok and reply.data["source"] == "stop"
    assert math.isfinite(reply.data["duration_s"])


def test_amplification_survives_every_member_being_lost_for_a_moment(paper_rig: Rig,
                                                                     lifted: Harness) -> None:
    h = copy.deepcopy(lifted)  # lifted once for the module: 7 s of simulated time
    assert h.command("amplify", mass=20.0).ok
    h.run(0.5)
    motion = h.coordinator.director.motion
    for module_id in paper_rig.module_ids:  # the network stalls: no state reaches it
        h.coordinator.membership.members[module_id].state_t = -1e9
    h.coordinator.cycle(h.t)
    assert h.coordinator.mode is CoordinatorMode.IDLE
    h.run(2.0)  # the states flow again
    source = h.coordinator.director.source
    assert source is not None and source.name == "amplify"  # the operator's mode is kept
    assert source.admittance.mass == 20.0  # type: ignore[attr-defined]
    assert h.coordinator.director.motion == motion and h.coordinator.mode is CoordinatorMode.ACTIVE
    assert np.linalg.norm(h.world.position - paper_rig.control.hold_position) < 0.02
