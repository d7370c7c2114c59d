"""The motion director, directly: the lift from rest, a hand-over between sources without a
step, resuming after every member was lost, the anchor watch's stop and resume, arrival."""

from __future__ import annotations

import numpy as np
import pytest

from coordinator.director import HANDOVER, MotionDirector
from coordinator.estimator import PoseEstimator, estimated_dof
from coordinator.sources import Admittance, Amplify, Box, Goto, Hold, Jog, Stop
from schemas.frames import rpy_to_matrix
from schemas.rig import Rig


def director_of(rig: Rig, at: tuple[float, float, float] = (0.0, 0.0, 0.5)
                ) -> MotionDirector:
    estimator = PoseEstimator(estimated_dof(rig.dof), at, np.eye(3))
    return MotionDirector(rig, estimator, Box.of(rig))


def test_the_lift_goes_from_the_payload_at_rest_to_the_goal_at_the_lift_speed(
        paper_rig: Rig) -> None:
    d = director_of(paper_rig)
    assert d.source is None and d.current_reference().position == pytest.approx([0, 0, 0.5])
    d.lift(0.0)
    assert isinstance(d.source, Goto) and d.motion == 0  # not an operator's motion
    profile = d.source.profile
    assert profile.goal == pytest.approx(paper_rig.control.hold_position)
    mid = profile.at(profile.duration / 2)
    assert float(np.linalg.norm(mid.velocity)) <= paper_rig.control.lift_speed + 1e-9


def test_a_new_source_takes_over_without_a_step(paper_rig: Rig) -> None:
    d = director_of(paper_rig)
    d.lift(0.0)
    before = d.reference_now(1.0, 0.002, np.zeros(6))
    d.switch(Hold(np.array([0.4, 0.0, 1.0]), np.eye(3)), 1.0)
    assert d.motion == 1
    at_switch = d.reference_now(1.0, 0.002, np.zeros(6))
    assert at_switch.position == pytest.approx(before.position)  # the old one's, at first
    halfway = d.reference_now(1.0 + HANDOVER / 2, 0.002, np.zeros(6)).position
    assert np.linalg.norm(halfway - before.position) > 1e-3  # blending toward the hold
    after = d.reference_now(1.0 + HANDOVER, 0.002, np.zeros(6))
    assert after.position == pytest.approx([0.4, 0.0, 1.0])
    assert d.goal == pytest.approx([0.4, 0.0, 1.0])  # a hold's goal is where it holds


def test_resuming_keeps_amplify_and_jog_and_lifts_to_the_goal_otherwise(
        paper_rig: Rig) -> None:
    d = director_of(paper_rig)
    d.lift(0.0)
    d.switch(Amplify(d.current_reference(), d.limits, d.box, Admittance(15.0, 150.0, 3.0)),
             0.0)
    d.lost = True
    d.resume(1.0)
    assert isinstance(d.source, Amplify) and not d.lost
    d.switch(Jog(d.current_reference(), d.limits, d.box, d.rotation_axes), 1.0)
    d.resume(2.0)
    assert isinstance(d.source, Jog)
    d.move_to((0.3, 0.0, 1.2), 2.0)
    d.resume(3.0)
    assert isinstance(d.source, Goto)
    assert d.source.profile.goal == pytest.approx([0.3, 0.0, 1.2])
    assert d.source.profile.start == pytest.approx(d.estimator.position)


def test_a_goto_stopped_by_the_watch_goes_on_and_a_hold_stays(paper_rig: Rig) -> None:
    d = director_of(paper_rig)
    d.lift(0.0)
    d.move_to((0.3, 0.0, 1.2), 0.0, rotation=rpy_to_matrix((0.0, 0.1, 0.0)))
    d.stop_for_watch(0.5)
    assert isinstance(d.source, Stop)
    motion = d.motion
    d.resume_after_watch(2.0)
    assert isinstance(d.source, Goto) and d.motion == motion + 1
    assert d.source.profile.goal == pytest.approx([0.3, 0.0, 1.2])
    assert d.source.profile.goal_rotation == pytest.approx(rpy_to_matrix((0.0, 0.1, 0.0)))
    d.switch(Hold(np.array([0.1, 0.0, 1.0]), np.eye(3)), 3.0)
    d.stop_for_watch(3.5)
    d.resume_after_watch(4.0)
    assert isinstance(d.source, Stop)  # held where it stopped


def test_arrival_needs_the_motion_done_and_the_pose_within_tolerance(
        paper_rig: Rig) -> None:
    d = director_of(paper_rig, at=(0.3, 0.0, 1.2))
    assert not d.arrived(0.0)  # no motion
    source = d.move_to((0.3, 0.0, 1.2), 0.0)
    assert d.arrived(source.duration)
    d.estimator.position[2] += 2 * paper_rig.control.position_tolerance
    assert not d.arrived(source.duration)
    assert d.errors()[0] == pytest.approx(2 * paper_rig.control.position_tolerance)
    d.estimator.position[1] += 1.0  # an axis the planar rig does not control
    assert d.errors()[0] == pytest.approx(2 * paper_rig.control.position_tolerance)
