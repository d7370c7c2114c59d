"""Where the coordinator believes the modules stand, directly: directions into the world, a
base's orientation made anew when it tips, a calibration's ``place`` all or none, the anchor
watch's new exit point, the rest pose's readings and the rest alignment."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from coordinator.placement import (
    ALIGN_LENGTH,
    PLACE_MOST,
    REST_TIME,
    TILT_STEP,
    Placement,
    RestPose,
)
from schemas.frames import base_rotation
from schemas.messages import ModuleMode
from schemas.rig import Rig
from tests.support.states import read, states_at


def orient_one(placement: Placement, module_id: str, tilt: tuple[float, float],
               u: tuple[float, ...]) -> None:
    placement.orient(np.array([placement.index[module_id]]), np.array([tilt]), np.array([u]))


def test_a_direction_is_turned_into_the_world_by_its_base(spatial_rig: Rig) -> None:
    placement = Placement(spatial_rig)
    module = spatial_rig.modules[1]
    tilt = (0.02, -0.01)
    rotation = base_rotation(module.heading, tilt)
    world = np.array([0.6, 0.0, 0.8])
    orient_one(placement, module.id, tilt, tuple(rotation.T @ world))
    assert placement.units[placement.index[module.id]] == pytest.approx(world)
    anchors, _ = placement.of((module.id,))
    assert anchors[0] == pytest.approx(module.moved_to(module.base_position, module.heading,
                                                     tilt).anchor)


def test_the_base_is_made_anew_only_when_it_tips_beyond_the_step(paper_rig: Rig) -> None:
    placement = Placement(paper_rig)
    module_id = paper_rig.module_ids[0]
    orient_one(placement, module_id, (0.0, 0.0), (0.0, 0.0, 1.0))
    before = placement.anchors[0].copy()
    orient_one(placement, module_id, (0.9 * TILT_STEP, 0.0), (0.0, 0.0, 1.0))
    assert np.array_equal(placement.anchors[0], before)
    orient_one(placement, module_id, (0.0, 0.05), (0.0, 0.0, 1.0))
    assert not np.allclose(placement.anchors[0], before)
    assert placement.tilts[0] == (0.0, 0.05)


def test_place_moves_every_module_named_or_none(paper_rig: Rig) -> None:
    placement = Placement(paper_rig)
    ids = ["left-up", "right-low"]
    bases = np.array([paper_rig.module(m).base_position for m in ids])
    before = placement.anchors.copy()
    far = bases.copy()
    far[1, 0] += PLACE_MOST + 0.01
    assert "right-low more than" in placement.place(ids, far, [0.0, 0.0], [0.0, 0.0])
    assert "not finite" in placement.place(ids, bases, [np.nan, 0.0], [0.0, 0.0])
    assert np.array_equal(placement.anchors, before)
    moved = bases.copy()
    moved[0, 2] += 0.01
    headings = [paper_rig.module(m).heading for m in ids]
    assert placement.place(ids, moved, headings, [0.002, 0.0]) == ""
    shift = placement.anchors - before
    i = paper_rig.module_ids.index("left-up")
    assert shift[i] == pytest.approx([0.0, 0.0, 0.01])
    assert placement.length_offsets[i] == 0.002
    with pytest.raises(KeyError):
        placement.place(["nobody"], bases[:1], [0.0], [0.0])


def test_a_new_exit_point_moves_the_base_under_it(spatial_rig: Rig) -> None:
    placement = Placement(spatial_rig)
    module = spatial_rig.modules[2]
    orient_one(placement, module.id, (0.01, 0.0), (0.0, 0.0, 1.0))
    target = placement.anchors[2] + np.array([0.05, -0.02, 0.01])
    placement.move_exit(module.id, target)
    assert placement.anchors[2] == pytest.approx(target)
    assert placement.headings[2] == module.heading


def test_lengths_carry_each_modules_offset(paper_rig: Rig) -> None:
    placement = Placement(paper_rig)
    placement.set_base("left-low", np.asarray(paper_rig.module("left-low").base_position),
                       paper_rig.module("left-low").heading, length_offset=0.03)
    states = states_at(paper_rig, np.array([0.1, 0.0, 1.0]))
    lengths = placement.lengths(*read(placement, states))
    k = paper_rig.module_ids.index("left-low")
    assert lengths[k] == pytest.approx(states[k].length + 0.03)
    assert np.delete(lengths, k) == pytest.approx([s.length for s in np.delete(states, k)])


def test_the_rest_pose_gathers_one_set_of_members(paper_rig: Rig) -> None:
    home = np.asarray(paper_rig.payload.home_position)
    states = states_at(paper_rig, home, tension=30.0, mode=ModuleMode.STANDBY)
    rest = RestPose()
    three, four = paper_rig.module_ids[:3], paper_rig.module_ids
    assert rest.gather(three, states[:3], 0.0)
    assert rest.gather(three, states[:3], 0.1)
    assert rest.counts() == dict.fromkeys(three, 2)
    assert rest.gather(four, states, 0.15)  # one joined: gathered anew
    assert rest.counts() == dict.fromkeys(four, 1)
    assert not rest.gather(four, states, 0.15 + REST_TIME + 1e-9) and rest.done
    readings = rest.readings()
    assert readings[four[0]][:3] == pytest.approx(states[0].u)
    assert readings[four[0]][3:5] == pytest.approx((states[0].length, 30.0))


def test_the_rest_alignment_leaves_a_rig_that_agrees_alone(paper_rig: Rig) -> None:
    home = np.asarray(paper_rig.payload.home_position)
    states = states_at(paper_rig, home, tension=30.0, mode=ModuleMode.STANDBY)
    rest = RestPose()
    rest.gather(paper_rig.module_ids, states, 0.0)
    placement = Placement(paper_rig)
    misfit = placement.rest_misfit(rest.readings())
    assert max(length for length, _ in misfit.values()) < 1e-9
    placement.align_at_rest(rest.readings())
    assert placement.aligned == {}  # nothing to align: nothing moved
    off = [dataclasses.replace(s, length=s.length - 2 * ALIGN_LENGTH) if k == 0 else s
           for k, s in enumerate(states)]
    rest = RestPose()
    rest.gather(paper_rig.module_ids, off, 0.0)
    assert placement.rest_misfit(rest.readings())[off[0].id][0] == pytest.approx(
        2 * ALIGN_LENGTH)
