"""The whole rig's cores in one process (no zenoh): lift, hold, lose a module, rejoin,
coordinator loss. The multi-process tests repeat these over zenoh."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from co3mandr.bench.harness import Harness
from schemas.messages import CoordinatorMode, ModuleMode
from schemas.rig import Rig
from tests.support.rigs import weight

TARGET = np.array([0.0, 0.0, 1.0])
LATENCY = 5  # ms from a frame to the command that answers it, as over a loaded bus


@pytest.fixture(scope="module")
def lifted(paper_rig: Rig) -> Harness:
    """The paper rig lifted to its hold (tests that change it work on a copy)."""
    h = Harness(paper_rig, latency_steps=LATENCY)
    h.run(6.0)
    return h


def test_lifts_and_holds_the_paper_payload(lifted: Harness, paper_rig: Rig) -> None:
    assert np.linalg.norm(lifted.world.position - TARGET) < 0.01
    assert all(a.mode is ModuleMode.ACTIVE for a in lifted.agents.values())
    assert lifted.coordinator.mode is CoordinatorMode.ACTIVE
    # the cables carry the weight: vertical force of the tensions = m g
    units = lifted.world.geometry()[0]
    assert float(units[:, 2] @ lifted.world.tensions) == pytest.approx(weight(paper_rig),
                                                                       rel=0.03)
    floor = min(m.t_min for m in paper_rig.modules)
    assert np.all(lifted.world.tensions >= floor - 5.0)  # 5 N: the load cell's noise and lag


def test_the_spatial_rig_lifts_and_holds_its_payload_with_steady_tensions(
        spatial_rig: Rig) -> None:
    """Eight cables on a 120 kg payload: lifted to the hold, every module stays ACTIVE and
    each cable's tension steady while the payload hangs still. Before the setpoint guard
    shaped moves only, a cable went slack at the hold (SAFE); before the turn's damping was
    lowered, the tensions swung 240 N peak to peak at 25 Hz."""
    h = Harness(spatial_rig, latency_steps=1, bus_latency_steps=1)
    h.run(8.0)
    tensions, positions = [], []
    for _ in range(100):
        h.run(0.01)
        tensions.append(h.world.cable_tensions().copy())
        positions.append(h.world.position.copy())
    assert all(a.mode is ModuleMode.ACTIVE for a in h.agents.values())
    hold = np.asarray(spatial_rig.control.hold_position)
    assert np.max(np.linalg.norm(np.array(positions) - hold, axis=1)) < 0.005
    t = np.array(tensions)
    assert t.min() > 2.0 * min(m.t_min for m in spatial_rig.modules)
    # the payload's weight is shared about 300 N a cable; a swing of the turn's loop (the
    # cables' lag against its damping) shows as its peak to peak
    assert float(np.ptp(t, axis=0).max()) < 150.0


def test_losing_a_module_and_rejoining(paper_rig: Rig, lifted: Harness) -> None:
    h = copy.deepcopy(lifted)  # lifted once for the module: 6 s of simulated time
    before = h.world.position.copy()
    h.remove("left-low")
    h.run(0.01)
    assert "left-low" not in h.coordinator.membership.active
    worst = 0.0
    for _ in range(2000):
        h.step()
        worst = max(worst, float(np.linalg.norm(h.world.position - before)))
    assert worst < 0.03
    assert h.coordinator.mode is CoordinatorMode.ACTIVE
    h.add("left-low")
    sent: list[tuple[float, float]] = []  # (time since the join, tension)
    joined: float | None = None
    last_seq = -1
    for _ in range(1500):
        h.step()
        sp = next((s for s in (h.last.setpoints if h.last else []) if s.id == "left-low"), None)
        if sp is not None and sp.seq != last_seq:
            joined = h.t if joined is None else joined
            sent.append((h.t - joined, sp.tension))
            last_seq = sp.seq
    assert "left-low" in h.coordinator.membership.active
    # from what it holds, within the ramp's envelope: its range over ramp_in
    ramp, spec = paper_rig.safety.ramp_in, paper_rig.module("left-low")
    pinned = sent[0][1]
    for elapsed, tension in sent:
        allowed = min(elapsed / ramp, 1.0) * (spec.t_max - spec.t_min)
        assert abs(tension - pinned) <= allowed + 1e-6, (elapsed, tension, pinned)
    assert np.linalg.norm(h.world.position - TARGET) < 0.02


def test_a_lost_members_braked_cable_keeps_its_share_ramped_out(paper_rig: Rig,
                                                               lifted: Harness) -> None:
    def excursion(keep_share: bool) -> tuple[float, Harness]:
        h = copy.deepcopy(lifted)
        before = h.world.position.copy()
        h.remove("left-up")  # its drive's watchdog brakes its drum: its cable still carries
        worst = 0.0
        for _ in range(1500):
            if not keep_share:
                # as if it carried nothing from the moment it went
                h.coordinator.membership.held.clear()
            h.step()
            worst = max(worst, float(np.linalg.norm(h.world.position - before)))
        return worst, h

    kept, h = excursion(True)
    dropped, _ = excursion(False)
    members = h.coordinator.membership
    assert h.coordinator.mode is CoordinatorMode.ACTIVE and "left-up" not in members.active
    assert members.held == {}  # ramped out within ramp_in (0.5 s of the 1.5 s)
    assert kept < 0.01, kept  # its share handed over as a leaving module's would be
    assert kept < 0.5 * dropped, (kept, dropped)  # (taken from it at once: 18 mm here)


def test_slack_modules_join_a_held_payload_without_letting_it_down(paper_rig: Rig) -> None:
    """The upper two hold; the lower two join with 0.45 m of slack each (their drums braked
    where the payload rested). Counted on before their cables were taken up, they let the
    payload down 0.29-0.47 m and then snapped taut at 400 N; the bound is the 3 cm of a lost
    module's (the shares move by 60-100 N each within ``ramp_in``, the pose loop follows:
    1.2-2.2 cm here, by the sensors' noise)."""
    h = Harness(paper_rig, modules=("left-up", "right-up"), latency_steps=LATENCY)
    h.run(8.0)
    before = h.world.position.copy()
    assert np.linalg.norm(before - TARGET) < 0.01
    h.add("left-low")
    h.add("right-low")
    worst, peak = 0.0, 0.0
    for _ in range(3000):
        h.step()
        worst = max(worst, float(np.linalg.norm(h.world.position - before)))
        peak = max(peak, float(h.world.tensions.max()))
    assert set(h.coordinator.membership.active) == set(paper_rig.module_ids)
    assert worst < 0.03, worst
    # taken up at take_up_speed, the cables come taut with a jolt, not a snap: within Tmax
    # (without the wait they snapped taut under the falling payload at 435 N)
    assert peak < paper_rig.module("left-low").t_max, peak


def test_coordinator_loss_locks_every_cable(paper_rig: Rig, lifted: Harness) -> None:
    h = copy.deepcopy(lifted)  # lifted once for the module: 6 s of simulated time
    before = h.world.position.copy()
    h.coordinator_alive = False
    for agent in h.agents.values():
        agent.on_coordinator(h.coordinator.epoch, False)
    h.run(0.005)
    assert all(a.mode is ModuleMode.SAFE for a in h.agents.values())
    # the worst excursion over the next second, not only where it ends: locked drums hold
    # the payload on elastic cables, a few mm of sag and swing (2 cm is the margin)
    worst = 0.0
    for _ in range(1000):
        h.step()
        worst = max(worst, float(np.linalg.norm(h.world.position - before)))
    assert worst < 0.02


def test_too_few_modules_command_safe(paper_rig: Rig, lifted: Harness) -> None:
    h = copy.deepcopy(lifted)  # lifted once for the module: 6 s of simulated time
    for module_id in ("left-up", "left-low", "right-low"):
        h.remove(module_id)
    h.run(0.05)
    assert h.coordinator.mode is CoordinatorMode.SAFE
    assert h.agents["right-up"].mode is ModuleMode.SAFE


def assert_only_out(h: Harness, rig: Rig, module_id: str) -> None:
    """``module_id`` is out of the members, every other module ACTIVE, and so the rig."""
    assert module_id not in h.coordinator.membership.active
    others = [m for m in rig.module_ids if m != module_id]
    assert all(h.agents[m].mode is ModuleMode.ACTIVE for m in others)
    assert h.coordinator.mode is CoordinatorMode.ACTIVE


@pytest.mark.parametrize("fault", ["drop_sensor", "stick_motor"])
def test_a_sensor_dropout_or_a_jammed_drum_faults_that_module_only(paper_rig: Rig, lifted: Harness,
                                                                   fault: str) -> None:
    h = copy.deepcopy(lifted)  # lifted once for the module: 6 s of simulated time
    getattr(h.world, fault)("right-low")
    if fault == "stick_motor":  # a jam shows once the module must change its tension
        h.coordinator.director.move_to((0.3, 0.0, 1.2), h.t, speed=0.2)
    h.run(2.5)
    assert h.agents["right-low"].mode is ModuleMode.FAULT
    assert_only_out(h, paper_rig, "right-low")


@pytest.mark.parametrize("fault", ["drift", "stuck"])
def test_a_drifting_or_stuck_load_cell_faults_that_module_and_the_payload_holds(
        paper_rig: Rig, lifted: Harness, fault: str) -> None:
    """Issue 34's load cell, against the motor's current: one running off at 50 N/s is
    judged once its 0.1 s average is past the drive's friction plus 15 N for 0.2 s
    (25 N / 50 N/s + 0.1 s + 0.2 s: within 1.2 s with the lag), and one stuck once the
    module's tension moves (a goto); that module only goes FAULT, named for its load cell,
    the coordinator takes it out, and the three left hold the payload within 3 cm."""
    h = copy.deepcopy(lifted)  # lifted once for the module: 6 s of simulated time
    start = h.world.position.copy()
    if fault == "drift":
        h.world.drift_load_cell("right-low", 50.0)
    else:
        h.world.stick_load_cell("right-low")
        h.coordinator.director.move_to((0.2, 0.0, 1.2), h.t, speed=0.2)
    t0, found, worst = h.t, None, 0.0
    for _ in range(2500):
        h.step()
        if found is None and h.agents["right-low"].mode is ModuleMode.FAULT:
            found = h.t - t0
        if fault == "drift":
            worst = max(worst, float(np.linalg.norm(h.world.position - start)))
    agent = h.agents["right-low"]
    assert found is not None and agent.faults[0].startswith("sensor: load cell"), agent.faults
    assert ("stuck" in agent.faults[0]) is (fault == "stuck"), agent.faults
    if fault == "drift":
        assert found < 1.2, found
        assert worst < 0.03, worst
    assert_only_out(h, paper_rig, "right-low")


@pytest.mark.parametrize("motion", ["goto", "amplify"])
def test_a_cable_broken_mid_goto_stops_it_and_amplification_goes_on(
        paper_rig: Rig, lifted: Harness, motion: str) -> None:
    """Issue 34: a member lost while a goto runs stops the goto along its path (a Stop, the
    payload held where it stopped, never taken on to the goal); the operator's own motion,
    amplification, goes on."""
    h = copy.deepcopy(lifted)  # lifted once for the module: 6 s of simulated time
    if motion == "goto":
        assert h.command("goto", position=[0.25, 0.0, 1.2]).ok
    else:
        assert h.command("amplify", mass=20.0).ok
    h.run(0.3)
    h.world.cut_cable("right-up")
    h.run(0.05)
    assert "right-up" not in h.coordinator.membership.active
    source = h.coordinator.director.source
    assert source is not None and source.name == ("stop" if motion == "goto" else "amplify")
    if motion == "goto":
        h.run(2.0)
        goal = np.array([0.25, 0.0, 1.2])
        assert np.linalg.norm(h.world.position - goal) > 0.05, "not taken on to the goal"
