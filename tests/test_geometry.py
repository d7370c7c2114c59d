"""The structure matrix: the sign convention of docs/design.md, rigid-body statics, row
selection."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coordinator.calibration import calibrate
from coordinator.geometry import (
    GeometryError,
    cable_vectors,
    controlled_rows,
    structure_matrix,
)
from coordinator.placement import Placement
from coordinator.poses import ideal_readings
from schemas.frames import (
    base_of,
    base_rotation,
    exit_point,
    matrix_to_quat,
    quat_to_matrix,
    rpy_to_matrix,
)
from schemas.rigfile import rig_from_dict
from sim.world import World
from tests.support.rigs import SPATIAL_RIG, rig_data


def test_a_positive_tension_pulls_toward_the_module() -> None:
    anchors = np.array([[0.0, 0.0, 3.0], [2.0, 0.0, 1.0]])
    attachments = np.array([[0.0, 0.0, 0.1], [0.1, 0.0, 0.0]])
    J = structure_matrix(anchors, attachments, [0.0, 0.0, 1.0], np.eye(3))
    assert J.shape == (6, 2)
    np.testing.assert_allclose(J[:3, 0], [0.0, 0.0, 1.0])
    np.testing.assert_allclose(J[:3, 1], [1.0, 0.0, 0.0])
    # r x u: the second cable pulls along +x at height 0 of the COM: no moment about y
    np.testing.assert_allclose(J[3:, 1], [0.0, 0.0, 0.0], atol=1e-12)


@given(st.lists(st.floats(-1, 1), min_size=3, max_size=3),
       st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),
       st.lists(st.floats(0, 100), min_size=4, max_size=4))
@settings(max_examples=100, deadline=None)
def test_wrench_is_the_sum_of_cable_forces_and_their_moments(
        position: list[float], rpy: list[float], tensions: list[float]) -> None:
    rng = np.random.default_rng(1)
    anchors = rng.uniform(-3, 3, (4, 3)) + np.array([0, 0, 5.0])
    attachments = rng.uniform(-0.3, 0.3, (4, 3))
    rotation = rpy_to_matrix(rpy)
    J = structure_matrix(anchors, attachments, position, rotation)
    force = np.zeros(3)
    moment = np.zeros(3)
    for a, b, t in zip(anchors, attachments, tensions, strict=True):
        point = np.asarray(position) + rotation @ b
        f = t * (a - point) / np.linalg.norm(a - point)
        force += f
        moment += np.cross(point - np.asarray(position), f)
    np.testing.assert_allclose(J @ np.asarray(tensions), np.concatenate([force, moment]),
                               atol=1e-9)


def test_coincident_points_and_bad_shapes() -> None:
    with pytest.raises(GeometryError, match="cable 1: exit point coincides"):
        cable_vectors(np.array([[0, 0, 2.0], [0.1, 0, 1.0]]), np.array([[0, 0, 0], [0.1, 0, 0]]),
                      [0, 0, 1.0], np.eye(3))
    with pytest.raises(GeometryError, match="n x 3"):
        structure_matrix(np.zeros((2, 3)), np.zeros((3, 3)), [0, 0, 0], np.eye(3))
    with pytest.raises(GeometryError, match="3 x 3"):
        structure_matrix(np.ones((1, 3)), np.zeros((1, 3)), [0, 0, 0], np.eye(2))


def test_controlled_rows() -> None:
    assert controlled_rows("planar-xz") == (0, 2)
    assert controlled_rows("point-xyz") == (0, 1, 2)
    assert controlled_rows("6dof") == (0, 1, 2, 3, 4, 5)
    assert controlled_rows(["z", "x", "ry"]) == (0, 2, 4)
    with pytest.raises(ValueError, match="unknown dof preset"):
        controlled_rows("5dof")
    with pytest.raises(ValueError, match="repeated"):
        controlled_rows(["x", "x"])


@given(st.lists(st.floats(-3, 3), min_size=3, max_size=3))
@settings(max_examples=100, deadline=None)
def test_quaternion_round_trip(rpy: list[float]) -> None:
    m = rpy_to_matrix(rpy)
    np.testing.assert_allclose(quat_to_matrix(matrix_to_quat(m)), m, atol=1e-9)


_COORD = st.floats(-0.3, 0.3)
_TURN = st.floats(-0.2, 0.2)


@settings(max_examples=25, deadline=None)
@given(offset=st.tuples(_COORD, _COORD, st.floats(0.0, 0.3)), heading=st.floats(-3.1, 3.1),
       tilt=st.tuples(_TURN, _TURN), exit_=st.tuples(_COORD, _COORD, st.floats(3.0, 4.5)))
def test_one_exit_point_for_the_loader_the_sim_the_coordinator_and_the_calibration(
        offset: tuple[float, float, float], heading: float, tilt: tuple[float, float],
        exit_: tuple[float, float, float]) -> None:
    """A module set down anywhere: the rig file's loader, the sim's world, the coordinator's
    placement and the calibration's residuals put its exit point in one place, and
    :func:`~schemas.frames.base_of` takes it back to its base."""
    data = rig_data(SPATIAL_RIG)
    entry = data["modules"][0]
    base = [b + o for b, o in zip(entry["base"], offset, strict=True)]
    entry.update(base=base, heading=heading, tilt=list(tilt), exit=list(exit_))
    data["sim"] = {**data.get("sim", {}), "base_error": 0.0, "heading_error": 0.0,
                   "tilt_error": 0.0, "length_zero_error": 0.0}
    rig = rig_from_dict(data)
    spec = rig.modules[0]
    loader = np.asarray(spec.anchor)
    rotation = base_rotation(heading, tilt)
    assert loader == pytest.approx(exit_point(base, rotation, exit_))
    assert base_of(loader, rotation, exit_) == pytest.approx(base)
    assert World(rig).anchors[0] == pytest.approx(loader, abs=1e-12)
    placement = Placement(rig)
    placement.orient(np.array([placement.index[spec.id]]), np.array([tilt]),
                     np.array([(0.0, 0.0, 1.0)]))
    assert placement.anchors[0] == pytest.approx(loader, abs=1e-12)
    # the calibration's residuals vanish at the rig file's base pose: it stays there
    rest = ideal_readings(rig, rig.payload.home_position, rig.payload.home_rpy, rest=True)
    found = calibrate(rig, rest, [], modules=[spec.id]).modules[spec.id]
    assert found.base == pytest.approx(base, abs=1e-6)
    assert found.heading == pytest.approx(heading, abs=1e-6)
