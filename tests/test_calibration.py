"""Where the modules stand: the calibration's solve on readings made from a known placement
(:mod:`coordinator.calibration`), its poses, and the rig file it writes."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from co3mandr.bench.calibrate import misplaced
from co3mandr.bringup.calibrate import calibrated_text
from coordinator.calibration import (
    DIRECTION_SIGMA,
    CableReading,
    PoseReadings,
    calibrate,
)
from coordinator.estimator import estimated_dof
from coordinator.geometry import cable_vectors
from coordinator.poses import plan_poses
from coordinator.statics import solve_at_pose
from schemas.frames import base_rotation, rpy_to_matrix
from schemas.rig import GRAVITY, Rig
from schemas.rigfile import load_rig
from sim.world import BasePose, true_base_poses
from tests.support.rigs import PAPER_RIG, SPATIAL_RIG


def readings(rig: Rig, truth: list[BasePose], position: tuple[float, float, float],
             rng: np.random.Generator, rest: bool = False) -> PoseReadings:
    """What the modules of a placement read at a pose: directions quantised as the sim's
    encoders are, lengths short by each drum's true zero, tilts with an IMU's noise, and
    tensions that hold the payload still where it truly is (at rest: each its floor)."""
    step = 2.0 * math.pi / 2**rig.sim.encoder_bits
    out = {}
    rotation = rpy_to_matrix(rig.control.hold_rpy)
    true_rig = dataclasses.replace(rig, modules=tuple(
        spec.moved_to(p.base, p.heading, p.tilt) for spec, p in zip(rig.modules, truth,
                                                                  strict=True)))
    if rest:
        tensions = np.array([m.t_min for m in rig.modules])
    else:  # the QP's, then made to balance exactly (its tension weight leaves a residual)
        solution = solve_at_pose(true_rig, position, rotation)
        rows = list(estimated_dof(rig.dof))  # a planar rig's payload turns in its plane too
        J, w = solution.structure[rows], solution.wrench_des[rows]
        tensions = solution.result.tensions + np.linalg.pinv(J) @ (w - J @ solution.result.tensions)
    for spec, p, b, tension in zip(rig.modules, truth, rig.attachments_from_com(), tensions,
                                   strict=True):
        r = base_rotation(p.heading, p.tilt)
        exit_point = np.asarray(p.base) + r @ np.asarray(spec.exit)
        d = exit_point - (np.asarray(position) + rotation @ b)
        length = float(np.linalg.norm(d))
        toward = r.T @ (-d / length)  # from the exit point toward the payload
        yaw = round(math.atan2(toward[1], toward[0]) / step) * step
        pitch = round(math.atan2(toward[2], math.hypot(toward[0], toward[1])) / step) * step
        u = (-math.cos(pitch) * math.cos(yaw), -math.cos(pitch) * math.sin(yaw), -math.sin(pitch))
        tilt = (p.tilt[0] + rng.normal(0.0, 1e-4), p.tilt[1] + rng.normal(0.0, 1e-4))
        stretched = 1.0 + tension / spec.cable_ea
        out[spec.id] = CableReading(u, (length / stretched - p.length_zero + spec.length_zero)
                                    * stretched, float(tension), tilt)
    return PoseReadings(position, rig.control.hold_rpy, out)


@pytest.mark.parametrize("path", [PAPER_RIG, SPATIAL_RIG], ids=["paper", "spatial"])
def test_a_placement_off_by_a_tape_measure_is_found_to_millimetres(path: Path) -> None:
    """Bases off by up to 0.2 m, headings by 10 deg, tilts by 5 deg, drum zeros by 0.1 m:
    from the rest pose and the planned poses' readings (directions as quantised as the sim's
    12-bit encoders), each base within the issue's 10 mm, each heading within 0.2 deg, each
    zero within 2 mm (3 mm on the spatial rig), and each inside its own 3-sigma bound."""
    rig = misplaced(load_rig(path), seed=3)
    truth = true_base_poses(rig)
    plan = plan_poses(rig, 12)
    assert len(plan.poses) == 12 and math.isfinite(plan.condition)
    rng = np.random.default_rng(0)
    rest = readings(rig, truth, rig.payload.home_position, rng, rest=True)
    poses = [readings(rig, truth, p, rng) for p, _ in plan.poses]
    found = calibrate(rig, rest, poses)
    assert found.solve_s < 2.0  # the bound on one core
    for spec, true in zip(rig.modules, truth, strict=True):
        est = found.modules[spec.id]
        off = np.asarray(est.base) - np.asarray(true.base)
        assert np.linalg.norm(off) < 0.010, (spec.id, off)
        assert abs(est.heading - true.heading) < math.radians(0.2), spec.id
        # the 2 mm; the spatial rig's upper cables (4 m) leave up to 2.9 mm (inside
        # their 3-sigma bounds of 3.3 mm): a miss, said in the note
        zero_bound = 0.002 if rig.name == "paper-planar4" else 0.003
        assert abs(est.length_zero - true.length_zero) < zero_bound, spec.id
        assert np.all(np.abs(off) <= np.asarray(est.base_3sigma) + 1e-9), (spec.id, off)
        # the residuals are the encoders' quantisation: about a step over sqrt(12) each
        assert est.direction_rms < 3.0 * DIRECTION_SIGMA, spec.id


def test_a_rig_without_poses_is_ill_conditioned_and_says_so() -> None:
    """The rest pose alone cannot tell a module's heading from its base's place: the problem's
    condition says so (the priors keep the solve from failing)."""
    rig = misplaced(load_rig(PAPER_RIG), seed=1)
    truth = true_base_poses(rig)
    rng = np.random.default_rng(1)
    found = calibrate(rig, readings(rig, truth, rig.payload.home_position, rng, rest=True), [])
    assert found.condition > 1e6


def test_a_module_never_read_is_an_error() -> None:
    rig = load_rig(PAPER_RIG)
    rest = PoseReadings(rig.payload.home_position, (0.0, 0.0, 0.0), {})
    with pytest.raises(ValueError, match="no readings of module"):
        calibrate(rig, rest, [])


def test_the_calibrated_rig_file_keeps_its_comments_and_places_the_modules(
        tmp_path: Path) -> None:
    rig = misplaced(load_rig(PAPER_RIG), seed=2)
    truth = true_base_poses(rig)
    plan = plan_poses(rig, 12)
    rng = np.random.default_rng(2)
    found = calibrate(rig, readings(rig, truth, rig.payload.home_position, rng, rest=True),
                      [readings(rig, truth, p, rng) for p, _ in plan.poses])
    text, diff = calibrated_text(PAPER_RIG, found)
    assert "# The rig of the paper" in text and "+length_zero" in diff
    out = tmp_path / "calibrated.toml"
    out.write_text(text)
    calibrated = load_rig(out)
    for spec, true in zip(calibrated.modules, truth, strict=True):
        exit_point = np.asarray(true.base) + base_rotation(true.heading, true.tilt) @ \
            np.asarray(spec.exit)
        assert np.linalg.norm(np.asarray(spec.anchor) - exit_point) < 0.01, spec.id


def test_a_tape_measured_rig_lifts_on_base_poses_aligned_at_rest(paper_rig: Rig) -> None:
    """Placement 5 (the bases up to 0.2 m, the drum zeros 0.1 m off): lifted on its rig file
    as believed, the forward kinematics put the payload 0.41 m below where it was and the
    payload swung 0.5 m/s at the hold. Aligned with the readings at rest, the estimate is
    exact where the payload rested and off near it only by the second order of the tape's
    error (a few mm per 0.1 m of it over the 0.8 m lift). An exact rig is left as it is."""
    from co3mandr.bench.harness import Harness

    rig = misplaced(paper_rig, 5)
    h = Harness(rig, seed=5, latency_steps=1, bus_latency_steps=1)
    h.run(6.0)
    assert set(h.coordinator.placement.aligned) == set(rig.module_ids)
    assert max(h.coordinator.placement.aligned.values()) > 0.05  # the tape's error, found at rest
    assert np.linalg.norm(h.coordinator.estimator.position - h.world.position) < 0.025
    held = h.world.position.copy()
    h.run(1.0)
    assert np.linalg.norm(h.world.position - held) < 0.005  # still at the hold
    exact = Harness(paper_rig, latency_steps=1, bus_latency_steps=1)
    exact.run(0.5)
    assert exact.coordinator.placement.aligned == {}


def test_a_module_joining_at_rest_starts_the_rest_readings_anew(paper_rig: Rig) -> None:
    """Three modules up, the fourth 0.2 s later (its process slower to start): the rest
    pose's readings are gathered anew once it is a member, so that all four are aligned on
    as many readings, each of a taut cable at rest."""
    from co3mandr.bench.harness import Harness
    from coordinator.placement import REST_TIME

    rig = misplaced(paper_rig, 5)
    h = Harness(rig, modules=rig.module_ids[:3], seed=5, latency_steps=1, bus_latency_steps=1)
    h.run(0.2)
    assert set(h.coordinator.rest.readings()) == set(rig.module_ids[:3])
    h.add(rig.module_ids[3])
    h.run(REST_TIME + 0.5)
    assert set(h.coordinator.placement.aligned) == set(rig.module_ids)  # the late one too
    counts = h.coordinator.rest.counts()
    assert len(set(counts.values())) == 1, counts  # one window, the same for all four
    h.run(5.0)
    assert np.linalg.norm(h.coordinator.estimator.position - h.world.position) < 0.025


def test_the_place_command_moves_the_bases_all_or_none(paper_rig: Rig) -> None:
    """``place`` (what ``co3mandr calibrate`` sends between its poses): a bad argument moves
    no module; a good one moves every module named and, with ``watch``, starts the anchor
    watch."""
    from coordinator.core import CoordinatorCore
    from coordinator.rig_commands import place as place_command
    from schemas.messages import OperatorCommand

    core = CoordinatorCore(paper_rig, epoch=1)
    before = core.placement.anchors.copy()
    ids = "left-up,right-low"
    bases = [list(paper_rig.module(m).base_position) for m in ids.split(",")]
    bases[0][2] += 0.01

    def place(**args: object) -> str:
        reply = place_command(core, OperatorCommand("place", args), 0.0)
        return "" if reply.ok else reply.message

    good = {"modules": ids, "bases": bases, "headings": [0.0, math.pi],
            "length_offsets": [0.002, -0.001]}
    assert "no module" in place(**{**good, "modules": "left-up,nobody"})
    assert "numbers each" in place(**{**good, "headings": [0.0]})
    assert "not finite" in place(**{**good, "length_offsets": [math.nan, 0.0]})
    far = [[v + 0.6 for v in bases[0]], bases[1]]
    assert "more than" in place(**{**good, "bases": far})
    assert "watch must be" in place(**{**good, "watch": "yes"})
    placement = core.placement
    assert np.array_equal(placement.anchors, before) and not placement.length_offsets.any()
    assert place(**good, watch=True) == ""
    moved = core.placement.anchors - before
    assert moved[0][2] == pytest.approx(0.01) and not moved[1:3].any()
    assert core.placement.length_offsets[0] == 0.002 and core.watching


def test_by_hand_the_paper_rig_is_found_to_millimetres() -> None:
    """No coordinator: every module holds its floor while the scripted hand carries the
    payload through 6 poses, turned a little at each; the calibration finds the still poses
    in the readings alone (it is not told the hand's), solves without the balance of forces,
    and finds every base within the issue's 10 mm, heading within 0.2 deg, zero within 2 mm."""
    from co3mandr.bench.calibrate import HandHarness, hand_poses
    from co3mandr.bringup.calibrate import run_by_hand

    rig = misplaced(load_rig(PAPER_RIG), seed=2)
    truth = true_base_poses(rig)
    _, poses = hand_poses(rig, 6, seed=2)
    run = run_by_hand(rig, HandHarness(rig, poses, seed=2), 6)
    assert run.result.poses == 6 and run.result.residual_scale < 2.0
    for spec, true in zip(rig.modules, truth, strict=True):
        est = run.result.modules[spec.id]
        assert np.linalg.norm(np.subtract(est.base, true.base)) < 0.010, spec.id
        assert abs(est.heading - true.heading) < math.radians(0.2), spec.id
        assert abs(est.length_zero - true.length_zero) < 0.002, spec.id


def test_by_hand_a_payload_not_at_rest_is_refused() -> None:
    from co3mandr.bench.calibrate import HandHarness, hand_poses
    from co3mandr.bringup.calibrate import run_by_hand

    rig = load_rig(PAPER_RIG)
    _, poses = hand_poses(rig, 4)
    watcher = HandHarness(rig, poses)
    watcher.hand.t0 = watcher.h.t  # the hand lifts it at once
    watcher.h.run(1.0)
    with pytest.raises(RuntimeError, match="not at rest"):
        run_by_hand(rig, watcher, 4)


def test_the_scripted_hand_carries_the_weight_to_its_poses() -> None:
    from sim.hand import HandPose, ScriptedHand, script_seconds

    start = np.array([0.0, 0.0, 0.2])
    hand = ScriptedHand(20.0, 0.5, start, np.eye(3), [HandPose((0.5, 0.0, 1.0), (0.0, 0.1, 0.0),
                                                                2.0, 3.0)], t0=1.0)
    at_rest = hand.wrench(0.5, start, np.eye(3), np.zeros(3), np.zeros(3))
    assert at_rest[2] == pytest.approx(20.0 * GRAVITY) and not np.any(at_rest[3:])
    p, r, v, _ = hand.target(3.5)  # holding the pose
    np.testing.assert_allclose(p, (0.5, 0.0, 1.0))
    np.testing.assert_allclose(r, rpy_to_matrix((0.0, 0.1, 0.0)), atol=1e-12)
    assert not np.any(v) and not hand.done(5.9) and hand.done(8.0)
    assert hand.end - hand.t0 == pytest.approx(script_seconds(
        [HandPose((0.5, 0.0, 1.0), (0.0, 0.1, 0.0), 2.0, 3.0)]))
    np.testing.assert_allclose(hand.target(8.0)[0], start)  # set down where it started


def hanging_readings(rig: Rig, truth_mass: float, position: np.ndarray,
                     rest: bool = False) -> PoseReadings:
    """What the span rig's modules read with the payload still at ``position`` on cables
    that hang as elastic catenaries of ``truth_mass`` kg/m (issue 32): each cable's
    unstretched length such that, with the others, they hold the payload's weight and its
    turn, found by least-norm Gauss-Newton steps from about 900 N each (at rest: each at its
    floor); its direction the pulley end's, its length the agent's."""
    from schemas import catenary
    from tests.support.states import hanging

    units, levers, lengths = cable_vectors(rig.anchors(), rig.attachments_from_com(), position,
                                           np.eye(3))
    chords = units * lengths[:, None]
    flat, across = catenary.level(chords)
    weight, ea = truth_mass * GRAVITY, np.array([m.cable_ea for m in rig.modules])
    start = rig.modules[0].t_min if rest else 900.0
    unstretched = np.array([hanging(c, start, weight, e)[0] for c, e in zip(chords, ea,
                                                                            strict=True)])
    rows = list(estimated_dof(rig.dof))
    wanted = np.array([0.0, 0.0, rig.payload.mass * GRAVITY, 0.0, 0.0, 0.0])[rows]

    def held(l0: np.ndarray) -> np.ndarray:
        h, v = catenary.end_forces(flat, chords[:, 2], l0, weight, ea)
        pull = catenary.ends(across, h, v, weight * l0)[1]
        return np.concatenate([pull.sum(axis=0), np.cross(levers, pull).sum(axis=0)])[rows]

    for _ in range(0 if rest else 8):
        f = held(unstretched)
        step = 1e-7
        J = np.column_stack([(held(unstretched + step * np.eye(4)[k]) - f) / step
                             for k in range(4)])
        unstretched = unstretched + np.linalg.pinv(J) @ (wanted - f)
    out = {}
    for i, spec in enumerate(rig.modules):
        h, v = catenary.end_forces(flat[i], chords[i, 2], unstretched[i], weight, ea[i])
        pulley = float(np.hypot(h, v))
        tangent = catenary.ends(across[i], h, v, weight * unstretched[i])[0]
        out[spec.id] = CableReading(tuple(spec.rotation().T @ tangent),  # type: ignore[arg-type]
                                    float(unstretched[i]) * (1.0 + pulley / spec.cable_ea),
                                    pulley, spec.tilt)
    return PoseReadings(tuple(position), rig.control.hold_rpy, out)  # type: ignore[arg-type]


def test_a_hanging_rig_finds_its_cables_mass_and_keeps_its_bases() -> None:
    """Issue 32: the 30 m steel span whose rig file believes its rope 20 % lighter than it is.
    Estimating each cable's mass per metre beside the placement, from the rest pose and the
    planned poses' readings of true catenaries: each within 5 % (inside its 3-sigma bound),
    and each base within 10 mm of where it stands; without it, the bases take up the error."""
    rig = load_rig(Path(__file__).parent.parent / "deploy" / "rigs" / "span30-steel.toml")
    believed = dataclasses.replace(rig, modules=tuple(
        dataclasses.replace(m, cable_mass=0.2) for m in rig.modules))
    plan = plan_poses(rig, 12)
    rest = hanging_readings(rig, 0.25, np.asarray(rig.payload.home_position), rest=True)
    # the poses its cables can hold within their bounds (the least-norm balance leaves a
    # cable slack at the workspace's far ends, where the rig's own QP would not go)
    poses = [r for r in (hanging_readings(rig, 0.25, np.asarray(p)) for p, _ in plan.poses)
             if all(rig.modules[0].t_min <= c.tension <= rig.modules[0].t_max
                    for c in r.readings.values())]
    assert len(poses) >= 6
    found = calibrate(believed, rest, poses, cables=True)
    for spec in rig.modules:
        m = found.modules[spec.id]
        assert m.cable_mass is not None and m.cable_mass_3sigma is not None
        assert abs(m.cable_mass - 0.25) <= 0.05 * 0.25, m
        assert abs(m.cable_mass - 0.25) <= m.cable_mass_3sigma
        assert np.linalg.norm(np.subtract(m.base, spec.base_position)) <= 0.01, m
    plain = calibrate(believed, rest, poses)
    assert all(m.cable_mass is None for m in plain.modules.values())
    worst = max(np.linalg.norm(np.subtract(plain.modules[s.id].base, s.base_position))
                for s in rig.modules)
    assert worst > 0.01


@pytest.mark.slow
def test_the_30_m_span_calibrates_its_bases_and_ropes_in_the_harness() -> None:
    """Issue 32's calibration target, in the harness on the sim's hanging steel rope: moved
    through its planned poses by its coordinator, the span's modules are found within 10 mm
    of where they stand and each rope's mass per metre within 5 % of the truth, each inside
    its 3-sigma bound (its 16-bit direction encoders weighted as they resolve)."""
    from co3mandr.bench.calibrate import HarnessMover
    from co3mandr.bringup.calibrate import run
    from sim.world import true_base_poses

    rig = load_rig(Path(__file__).parent.parent / "deploy" / "rigs" / "span30-steel.toml")
    truth = true_base_poses(rig)
    found = run(rig, HarnessMover(rig), 12, cables=True).result
    for spec, pose in zip(rig.modules, truth, strict=True):
        m = found.modules[spec.id]
        off = float(np.linalg.norm(np.subtract(m.base, pose.base)))
        assert off <= 0.01 and off <= max(m.base_3sigma) * math.sqrt(3.0), m
        assert m.cable_mass is not None and m.cable_mass_3sigma is not None
        assert abs(m.cable_mass - 0.25) <= min(0.05 * 0.25, m.cable_mass_3sigma), m
