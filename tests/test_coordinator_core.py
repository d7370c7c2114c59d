"""The coordinator's cycle, directly: membership, ramp-in, the estimator, operator moves."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from agents.core import module_info
from coordinator.core import CoordinatorCore
from coordinator.estimator import PoseEstimator
from coordinator.geometry import cable_vectors
from schemas.frames import rpy_to_matrix
from schemas.messages import (
    CoordinatorMode,
    MocapPose,
    PoseSource,
    SetpointMode,
)
from schemas.rig import Rig
from tests.support.rigs import patched
from tests.support.states import POSE, states_at


def ready(rig: Rig, now: float = 0.0) -> CoordinatorCore:
    core = CoordinatorCore(rig, epoch=3)
    for m in rig.module_ids:
        core.on_alive(m, True)
        core.on_info(module_info(rig, m))
    for s in states_at(rig, POSE):
        core.on_state(s, now)
    return core


def test_joining_modules_are_ramped_in(paper_rig: Rig) -> None:
    """The ramp's shape and duration: a module that joins at 30 N while its share is far
    above is held to ``pinned + (t - join) / ramp_in * (ceiling - pinned)`` (the ceiling:
    its ``Tmax`` less the headroom; the step cap made large so that it does not hide the
    ramp), and so reaches its share no sooner than that."""
    rig = patched(paper_rig, "safety", setpoint_step_max=1e6)
    core = ready(rig)
    low = [dataclasses.replace(s, tension=30.0, tension_cmd=30.0)
           for s in states_at(rig, POSE)]
    for s in low:
        core.on_state(s, 0.0)
    first = core.cycle(0.0)
    assert set(first.joined) == set(rig.module_ids)
    assert [sp.tension for sp in first.setpoints] == pytest.approx([30.0] * 4)  # pinned
    ramp, period = rig.safety.ramp_in, 0.002
    share: dict[str, float] = {}
    t, history = 0.0, []
    for _ in range(int(2 * ramp / period)):
        t += period
        for s in low:
            core.on_state(dataclasses.replace(s, seq=s.seq + 1), t)
        out = core.cycle(t)
        history.append((t, {sp.id: sp.tension for sp in out.setpoints}))
    share = history[-1][1]  # free after the ramp: each module's share
    assert out.result is not None and out.result.feasible
    for module_id in rig.module_ids:
        spec = rig.module(module_id)
        assert share[module_id] > 30.0 + 10.0, "the test needs a share well above the pin"
        top = spec.t_max - rig.safety.tension_headroom * (spec.t_max - spec.t_min)
        for t, tensions in history:
            envelope = 30.0 + min(t / ramp, 1.0) * (top - 30.0)
            assert tensions[module_id] <= envelope + 1e-6, (module_id, t)
        # the ramp sets the pace: at the envelope until the share is reached
        reached = next(t for t, tensions in history
                       if tensions[module_id] >= share[module_id] - 0.5)
        assert reached >= (share[module_id] - 0.5 - 30.0) / (top - 30.0) * ramp - 1e-9
        # and early on it sits on the envelope: the ramp's shape, not just a bound
        t, tensions = history[9]
        assert tensions[module_id] == pytest.approx(30.0 + t / ramp * (top - 30.0))


def test_too_few_modules_to_carry_the_weight_command_safe(paper_rig: Rig) -> None:
    core = ready(paper_rig)
    for m in ("left-up", "left-low", "right-low"):
        core.on_alive(m, False)
    out = core.cycle(0.0)
    assert core.mode == "SAFE"
    assert [sp.mode for sp in out.setpoints] == ["SAFE"]


@pytest.mark.parametrize("rig_name", ["paper_rig", "spatial_rig"])
def test_estimator_recovers_the_pose_from_noisy_cables(rig_name: str,
                                                       request: pytest.FixtureRequest) -> None:
    rig: Rig = request.getfixturevalue(rig_name)
    rng = np.random.default_rng(4)
    true_p = np.asarray(rig.control.hold_position) + np.array([0.05, 0.0, -0.04])
    if rig.dof == (0, 1, 2, 3, 4, 5):
        true_p[1] += 0.03
        rotation = rpy_to_matrix([0.02, -0.03, 0.05])
    else:
        rotation = rpy_to_matrix([0.0, 0.04, 0.0])  # the payload turns in its plane
    units, _, lengths = cable_vectors(rig.anchors(), rig.attachments_from_com(), true_p,
                                      rotation)
    step = 2 * np.pi / 4096  # 12-bit encoders
    noisy_u = units + rng.normal(0.0, step, units.shape)
    noisy_u /= np.linalg.norm(noisy_u, axis=1)[:, None]
    noisy_l = lengths + rng.normal(0.0, 0.0005, lengths.shape)
    free = (0, 2, 4) if rig.dof == (0, 2) else rig.dof
    estimator = PoseEstimator(free, rig.control.hold_position)
    for k in range(10):
        estimator.update(rig.anchors(), rig.attachments_from_com(), noisy_l, noisy_u, k * 0.002)
    assert np.linalg.norm(estimator.position - true_p) < 0.005
    turn = estimator.rotation @ rotation.T
    assert np.arccos(min(1.0, (np.trace(turn) - 1) / 2)) < 0.01


@pytest.mark.parametrize("free", [(0, 1, 2, 3, 4, 5), (0, 2, 4)])
def test_the_estimators_float_and_array_steps_agree(free: tuple[int, ...]) -> None:
    """Below VECTOR_FROM cables the steps run in plain floats, from it over arrays: the same
    Gauss-Newton steps, to rounding."""
    from coordinator import estimator as est

    rng = np.random.default_rng(7)
    n = est.VECTOR_FROM
    anchors = rng.uniform(-4.0, 4.0, (n, 3)) + np.array([0.0, 0.0, 5.0])
    attachments = rng.uniform(-0.5, 0.5, (n, 3))
    rotation = rpy_to_matrix([0.03, -0.02, 0.04] if len(free) == 6 else [0.0, 0.04, 0.0])
    true_p = np.array([0.2, 0.1 if len(free) == 6 else 0.0, 1.0])
    units, _, lengths = cable_vectors(anchors, attachments, true_p, rotation)
    lengths = lengths + rng.normal(0.0, 0.001, n)
    poses = []
    for refine in ("_refine_floats", "_refine_arrays"):
        e = PoseEstimator(free, (0.0, 0.0, 1.1))
        poses.append(getattr(e, refine)(anchors, attachments, lengths, units, list(free),
                                        len(free) > 3))
    np.testing.assert_allclose(poses[0][0], poses[1][0], atol=1e-9)
    np.testing.assert_allclose(poses[0][1], poses[1][1], atol=1e-9)
    assert np.linalg.norm(poses[1][0] - true_p) < 0.01


def test_operator_move_goes_in_a_straight_line_under_the_speed_limit(paper_rig: Rig) -> None:
    core = ready(paper_rig)
    core.cycle(0.0)
    start = core.director.current_reference().position.copy()
    goal = np.array([0.3, 0.0, 1.2])
    source = core.director.move_to((0.3, 0.0, 1.2), 0.0, speed=0.1)
    profile = source.profile
    distance = float(np.linalg.norm(goal - start))
    accel = paper_rig.control.max_acceleration
    assert profile.duration == pytest.approx(distance / 0.1 + 0.1 / accel)  # a trapezoid
    half = profile.at(profile.duration / 2)
    assert half.position == pytest.approx((start + goal) / 2)  # straight and symmetric
    assert np.linalg.norm(half.velocity) == pytest.approx(0.1)  # at its top speed
    assert not source.done(profile.duration * 0.99) and source.done(profile.duration)
    assert core.director.motion == 1


def test_motion_capture_as_the_pose_source(paper_rig: Rig) -> None:
    core = CoordinatorCore(paper_rig, epoch=1, pose_source="mocap")
    for m in paper_rig.module_ids:
        core.on_alive(m, True)
        core.on_info(module_info(paper_rig, m))
    for s in states_at(paper_rig, POSE):
        core.on_state(s, 0.0)
    core.on_mocap(MocapPose(seq=1, position=(0.2, 0.0, 0.9), quaternion=(1.0, 0.0, 0.0, 0.0),
                            velocity=(0.0, 0.0, 0.0), angular_velocity=(0.0, 0.0, 0.0)), 0.0)
    out = core.cycle(0.001)
    assert out.payload is not None and out.payload.source == "mocap"
    assert out.payload.position == pytest.approx((0.2, 0.0, 0.9))
    # a silent motion-capture source falls back to forward kinematics
    for s in states_at(paper_rig, POSE):
        core.on_state(s, 0.5)
    out = core.cycle(0.5)
    assert out.payload is not None and out.payload.source == "fk"
    assert np.linalg.norm(np.subtract(out.payload.position, POSE)) < 0.01


# --------------------------------------------------------------------------- the cycle's steps


def test_estimate_uses_fresh_motion_capture_only(paper_rig: Rig) -> None:
    core = CoordinatorCore(paper_rig, epoch=1, pose_source="mocap")
    for m in paper_rig.module_ids:
        core.on_alive(m, True)
        core.on_info(module_info(paper_rig, m))
        core.on_state(states_at(paper_rig, POSE)[paper_rig.module_ids.index(m)], 0.0)
    ids = core.membership.current(0.0)
    cables = core.placement.cables(core.membership.places(ids), core.membership.newest)
    assert core.estimate(ids, cables, 0.0) == PoseSource.FK  # no capture yet
    core.on_mocap(MocapPose(seq=1, position=(0.2, 0.0, 0.9), quaternion=(1.0, 0.0, 0.0, 0.0),
                            velocity=(0.0, 0.0, 0.0), angular_velocity=(0.0, 0.0, 0.0)), 0.0)
    timeout = paper_rig.safety.mocap_timeout
    assert core.estimate(ids, cables, timeout * 0.9) == PoseSource.MOCAP
    assert core.estimator.position == pytest.approx((0.2, 0.0, 0.9))
    assert core.estimate(ids, cables, timeout * 1.1) == PoseSource.FK
    assert np.linalg.norm(core.estimator.position - POSE) < 0.01


def test_desired_wrench_at_rest_is_the_weight(paper_rig: Rig) -> None:
    core = ready(paper_rig)
    core.director.goal = POSE.copy()
    ids = core.membership.current(0.0)
    cables = core.placement.cables(core.membership.places(ids), core.membership.newest)
    core.estimate(ids, cables, 0.0)
    J = core.desired_wrench(ids, cables, 0.0, 0.002)
    assert J.shape == (6, len(ids))
    weight = paper_rig.payload.mass * 9.81
    # at the target and at rest the pose PID adds nothing but what the estimate is off by
    assert core.allocation.wrench_des[2] == pytest.approx(weight, abs=0.02 * weight)
    # rows the rig does not control
    assert core.allocation.wrench_des[[1, 3, 5]] == pytest.approx(0.0)


def test_decide_mode_estop_and_resume_from_what_the_modules_hold(paper_rig: Rig) -> None:
    core = ready(paper_rig)
    core.cycle(0.0)
    assert core.mode is CoordinatorMode.ACTIVE
    core.on_estop(True)
    out = core.cycle(0.002)
    assert core.mode is CoordinatorMode.SAFE
    assert {sp.mode for sp in out.setpoints} == {SetpointMode.SAFE}
    # in SAFE each module is told to lock at what it tracks
    assert [sp.tension for sp in out.setpoints] == pytest.approx([100.0] * 4)
    core.on_estop(False)
    for s in states_at(paper_rig, POSE, tension=120.0):
        core.on_state(s, 0.004)
    out = core.cycle(0.004)
    assert core.mode is CoordinatorMode.ACTIVE
    # every member is ramped in anew: bounds pinned at what it holds now
    assert all(core.membership.members[m].joined_t == 0.004 for m in paper_rig.module_ids)
    assert [sp.tension for sp in out.setpoints] == pytest.approx([120.0] * 4, abs=1e-6)


def test_solve_goes_safe_when_the_members_cannot_carry_the_weight(paper_rig: Rig) -> None:
    heavy = dataclasses.replace(paper_rig, payload=dataclasses.replace(
        paper_rig.payload, mass=paper_rig.payload.mass * 20))
    late = heavy.safety.ramp_in * 2  # the joins have ramped in: full bounds
    for rig, mode in ((heavy, CoordinatorMode.SAFE), (paper_rig, CoordinatorMode.ACTIVE)):
        core = ready(rig)
        core.cycle(0.0)
        for s in states_at(rig, POSE):
            core.on_state(s, late)
        out = core.cycle(late)
        assert out.result is not None
        assert out.result.feasible is (mode is CoordinatorMode.ACTIVE)
        assert core.mode is mode


def test_setpoint_steps_are_capped_by_the_rig_setting(paper_rig: Rig) -> None:
    cap = 4.0
    rig = dataclasses.replace(paper_rig, safety=dataclasses.replace(
        paper_rig.safety, setpoint_step_max=cap))
    core = ready(rig)
    first = core.cycle(0.0)
    core.director.goal = POSE + np.array([0.0, 0.0, 0.5])  # a big jump in the wanted wrench
    core.director.source = None
    late = rig.safety.ramp_in * 2
    for s in states_at(rig, POSE):
        core.on_state(s, late)
    second = core.cycle(late)
    steps = [abs(b.tension - a.tension) for a, b in zip(first.setpoints, second.setpoints,
                                                        strict=True)]
    assert max(steps) == pytest.approx(cap)  # the QP asked for more; the cap holds it


def test_safe_is_left_once_enough_modules_return(paper_rig: Rig) -> None:
    core = ready(paper_rig)
    core.cycle(0.0)
    assert core.mode is CoordinatorMode.ACTIVE
    for m in ("left-up", "left-low", "right-low"):
        core.on_alive(m, False)
    t = 0.002
    for s in states_at(paper_rig, POSE):
        core.on_state(s, t)
    core.cycle(t)
    assert core.mode is CoordinatorMode.SAFE  # one cable cannot hold the planar payload
    for m in ("left-up", "right-low"):
        core.on_alive(m, True)
    t = 0.004
    for s in states_at(paper_rig, POSE, tension=90.0):
        core.on_state(s, t)
    out = core.cycle(t)
    assert core.mode is CoordinatorMode.ACTIVE
    assert set(core.membership.active) == {"left-up", "right-up", "right-low"}
    # bumpless: every member is pinned at what it holds
    assert [sp.tension for sp in out.setpoints] == pytest.approx([90.0] * 3, abs=1e-6)


def test_a_set_down_follows_exactly_when_no_bounded_tensions_carry_the_weight(
        paper_rig: Rig) -> None:
    """The heaviest payload the paper rig's four cables carry at ``POSE`` with their full
    bounds (an LP, outside the code under test), and the heaviest whose weight they make
    within the QP's residual tolerance (``abs + rel |w|``): a payload 2 % lighter than the
    first and one 1 % lighter than the second are held ACTIVE with tensions that make their
    weight to that tolerance; 1 % heavier than the second, the QP says infeasible and the
    payload is set down (issue 34: lower, where the cables are steeper, they hold it)."""
    from scipy.optimize import linprog

    from coordinator.geometry import structure_matrix_from_units

    units = np.array([paper_rig.module(s.id).rotation() @ s.u
                      for s in states_at(paper_rig, POSE)])  # into the world
    J = structure_matrix_from_units(units, paper_rig.attachments_from_com())[list(paper_rig.dof)]
    n = len(paper_rig.module_ids)
    g = np.zeros(len(paper_rig.dof))
    g[list(paper_rig.dof).index(2)] = 9.81  # the weight per kilogram on the z row
    # maximise m subject to J T = m g, Tmin <= T <= Tmax: variables (T, m)
    lp = linprog(np.r_[np.zeros(n), -1.0], A_eq=np.c_[J, -g], b_eq=np.zeros(len(g)),
                 bounds=[(m.t_min, m.t_max) for m in paper_rig.modules] + [(0.0, None)],
                 method="highs")
    heaviest = float(lp.x[-1])
    assert heaviest > paper_rig.payload.mass
    late = paper_rig.safety.ramp_in * 2  # joined and ramped in: full bounds
    held_here = patched(patched(paper_rig, "control", hold_position=tuple(POSE)),  # Wdes:
                        "safety", tension_headroom=0.0)  # the weight; the whole range
    q = paper_rig.qp
    edge = (heaviest * 9.81 + q.residual_abs) / ((1.0 - q.residual_rel) * 9.81)
    for mass, mode in ((0.98 * heaviest, CoordinatorMode.ACTIVE),
                       (0.99 * edge, CoordinatorMode.ACTIVE),
                       (1.01 * edge, CoordinatorMode.SET_DOWN)):
        rig = dataclasses.replace(held_here, payload=dataclasses.replace(
            paper_rig.payload, mass=mass))
        core = ready(rig)
        core.cycle(0.0)
        for s in states_at(rig, POSE):
            core.on_state(s, late)
        out = core.cycle(late)
        assert out.result is not None and core.mode is mode, (mass, out.result)
        if mode is CoordinatorMode.SET_DOWN:  # from the first cycle on; lowered since
            assert core.set_down is not None and core.set_down.held
            assert core.set_down.goal[2] < POSE[2] and core.estimator.position[2] > \
                core.set_down.goal[2]
        else:
            assert out.result.feasible is (mode is CoordinatorMode.ACTIVE), out.result
        if mode is CoordinatorMode.ACTIVE:  # its tensions make the weight, to tolerance
            w = core.allocation.wrench_des[list(rig.dof)]
            assert np.all(np.abs(out.result.wrench - w) <= q.residual_abs +
                          q.residual_rel * np.abs(w)), out.result


def test_late_cycles_are_reported_in_the_status_and_its_line(paper_rig: Rig) -> None:
    from co3mandr.rig.status import format_status

    core = ready(paper_rig)
    core.cycle(0.0)
    on_time = core.status(0.0, qp_hz=500.0)
    assert on_time.late_cycles == 0 and "late" not in format_status(on_time)
    late = core.status(0.0, qp_hz=380.0, late_cycles=1234)
    assert late.late_cycles == 1234 and "1234 cycles late" in format_status(late)
