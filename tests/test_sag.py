"""The coordinator believes the catenary (issue 32, :mod:`coordinator.sag`): the chords its
pose estimate fits, the attachment-end pulls its QP allocates, the setpoints at the pulleys,
the sag floors; against cables made by the elastic catenary itself, and against the straight
line they were read as before."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from coordinator.estimator import PoseEstimator, estimated_dof
from coordinator.geometry import cable_vectors, structure_matrix_from_units
from coordinator.placement import Placement
from coordinator.sag import SAG_MARGIN, Sag
from coordinator.statics import rig_solver
from schemas import catenary
from schemas.rig import GRAVITY, Rig
from schemas.rigfile import load_rig
from tests.support.rigs import RIGS
from tests.support.states import POSE, cables_of, hanging, hanging_states, read, states_at

SPAN = RIGS / "span30-steel.toml"
HOLD = np.array([15.0, 0.0, 3.0])
TENSIONS = np.array([1300.0, 700.0, 1100.0, 800.0])  # pulley-end, N: about the rig's at its hold


@pytest.fixture(scope="module")
def span_rig() -> Rig:
    return load_rig(SPAN)


def cables_at(rig: Rig, position: np.ndarray, tensions: np.ndarray):  # type: ignore[no-untyped-def]
    states, pulls = hanging_states(rig, position, tensions)
    return cables_of(Placement(rig), states), states, pulls


def straight_tensions(rig: Rig) -> np.ndarray:
    """The tensions a straight-line coordinator's QP sets at the hold: the weight along the
    chords, each cable at least its module's floor."""
    units, _, _ = cable_vectors(rig.anchors(), rig.attachments_from_com(), HOLD, np.eye(3))
    J = structure_matrix_from_units(units, rig.attachments_from_com())
    rows = list(rig.dof)
    wanted = np.array([0.0, 0.0, rig.payload.mass * GRAVITY, 0.0, 0.0, 0.0])
    return rig_solver(rig).solve(J[rows], wanted[rows], np.full(4, rig.modules[0].t_min),
                                 np.full(4, rig.modules[0].t_max)).tensions


def test_a_weightless_rig_reads_its_cables_as_before(paper_rig: Rig) -> None:
    """No weight: the chords are the readings, the pulls the directions, the bounds and the
    setpoints pass as they are (today's coordinator, exactly)."""
    states = states_at(paper_rig, POSE, tension=120.0)
    placement = Placement(paper_rig)
    idx, newest = read(placement, states)
    cables = placement.cables(idx, newest)
    assert not cables.hangs
    np.testing.assert_array_equal(cables.lengths, placement.lengths(idx, newest))
    np.testing.assert_array_equal(cables.units, placement.units[idx])
    np.testing.assert_array_equal(cables.pulls, placement.units[idx])
    lo, hi = np.full(4, 30.0), np.full(4, 400.0)
    assert cables.bounds(lo, hi) == (lo, hi)
    t = np.array([50.0, 60.0, 70.0, 80.0])
    assert cables.at_pulleys(t) is t


@pytest.mark.parametrize(("name", "least", "most"), [("span30-steel", 0.3, 3.0),
                                                     ("span30-synthetic", 0.05, 0.6)])
def test_the_chords_and_pulls_are_the_catenarys(name: str, least: float, most: float) -> None:
    """From the pulley-end readings of true catenaries on either shipped rope: each chord
    within a micrometre of the true one, each pull along the true attachment-end force, its
    size the tension the payload feels, and the setpoint that gives it the load cell's; the
    pulley ends' directions off the chords by what each rope's weight makes of it."""
    span_rig = load_rig(RIGS / f"{name}.toml")
    cables, states, pulls = cables_at(span_rig, HOLD, TENSIONS)
    units, _, lengths = cable_vectors(span_rig.anchors(), span_rig.attachments_from_com(),
                                      HOLD, np.eye(3))
    np.testing.assert_allclose(cables.lengths, lengths, atol=1e-6)
    np.testing.assert_allclose(cables.units, units, atol=1e-7)
    felt = np.linalg.norm(pulls, axis=1)
    np.testing.assert_allclose(cables.pulls, pulls / felt[:, None], atol=1e-9)
    np.testing.assert_allclose(cables.tensions, felt, rtol=1e-9)
    np.testing.assert_allclose(cables.at_pulleys(cables.tensions),
                               [s.tension for s in states], rtol=1e-9)
    # read as the straight line, the directions are off the chords
    placement = Placement(span_rig)
    idx, _ = read(placement, states)
    turn = np.degrees(np.arccos(np.einsum("ij,ij->i", cables.units, placement.units[idx])))
    assert np.all((turn > least) & (turn < most)), turn


def test_the_pose_estimate_from_chords_is_within_a_millimetre_where_straight_misses(
        span_rig: Rig) -> None:
    """Issue 32's target on the estimate: the payload at its hold on hanging steel rope at the
    tensions a straight-line coordinator sets, estimated within 1 cm (here, with exact
    readings, 1 mm) by the catenary; the same readings taken as straight lines place it more
    than 10 cm off."""
    cables, states, _ = cables_at(span_rig, HOLD, straight_tensions(span_rig))
    anchors, attachments = span_rig.anchors(), span_rig.attachments_from_com()
    dof = estimated_dof(span_rig.dof)
    start = HOLD + np.array([0.05, 0.0, -0.05])
    by_chords = PoseEstimator(dof, start, iterations=20)
    by_chords.update(anchors, attachments, cables.lengths, cables.units, 0.0)
    assert np.linalg.norm(by_chords.position - HOLD) < 1e-3
    placement = Placement(span_rig)
    idx, newest = read(placement, states)
    straight = PoseEstimator(dof, start, iterations=20)
    straight.update(anchors, attachments, placement.lengths(idx, newest), placement.units[idx],
                    0.0)
    assert np.linalg.norm(straight.position - HOLD) > 0.03


def test_the_qp_on_the_pulls_holds_the_payload_on_the_true_catenaries(span_rig: Rig) -> None:
    """The QP allocates attachment-end tensions along the pulls and its setpoints are the
    pulley-end tensions that give them: hung at those pulley tensions, the true catenaries
    hold the payload's weight to a percent. The straight model's setpoints, on the same
    cables, miss by the cables' weight and more."""
    cables, _, _ = cables_at(span_rig, HOLD, TENSIONS)
    levers = span_rig.attachments_from_com()
    J = structure_matrix_from_units(cables.pulls, levers)
    weight = span_rig.payload.mass * GRAVITY
    rows = list(span_rig.dof)
    wanted = np.array([0.0, 0.0, weight, 0.0, 0.0, 0.0])
    lo, hi = cables.bounds(np.full(4, 150.0), np.full(4, 2000.0))
    result = rig_solver(span_rig).solve(J[rows], wanted[rows], lo, hi)
    assert result.feasible
    setpoints = cables.at_pulleys(result.tensions)
    units, _, lengths = cable_vectors(span_rig.anchors(), levers, HOLD, np.eye(3))
    held = np.zeros(3)
    for i, m in enumerate(span_rig.module_ids):
        spec = span_rig.module(m)
        _, _, pull, pulley = hanging(units[i] * lengths[i], float(setpoints[i]),
                                     spec.cable.weight, spec.cable_ea)
        assert pulley == pytest.approx(setpoints[i], abs=1.0)
        held += pull
    assert abs(held[2] - weight) < 0.01 * weight and abs(held[0]) < 0.01 * weight
    # the straight model: the same tensions along the chords, set at the pulleys
    plain = rig_solver(span_rig).solve(structure_matrix_from_units(units, levers)[rows],
                                       wanted[rows], np.full(4, 150.0), np.full(4, 2000.0))
    missed = np.zeros(3)
    for i, m in enumerate(span_rig.module_ids):
        spec = span_rig.module(m)
        missed += hanging(units[i] * lengths[i], float(plain.tensions[i]), spec.cable.weight,
                          spec.cable_ea)[2]
    cable_weight = sum(span_rig.module(m).cable.weight * lengths[i]
                       for i, m in enumerate(span_rig.module_ids))
    assert weight - missed[2] > 0.5 * cable_weight


def test_the_sag_floor_raises_the_qps_floor_and_maps_the_ceiling(span_rig: Rig) -> None:
    """Each cable's floor is the least tension that keeps its turn off its chord under the
    rig file's 2 degrees (its sag bound, 15 cm, is the weaker here), with its margin; the
    ceiling is the pulley's mapped to the attachment."""
    cables, _, _ = cables_at(span_rig, HOLD, TENSIONS)
    chords = cables.units * cables.lengths[:, None]
    level = np.hypot(chords[:, 0], chords[:, 1])
    w = span_rig.modules[0].cable.weight
    turn = w * level / (2.0 * span_rig.safety.sag_angle)
    sag = w * cables.lengths * level / (8.0 * span_rig.safety.sag)
    np.testing.assert_allclose(cables.floors, (1.0 + SAG_MARGIN) * np.maximum(turn, sag))
    assert np.all(turn > sag) and np.all((cables.floors > 400.0) & (cables.floors < 700.0))
    lo, hi = cables.bounds(np.full(4, 150.0), np.full(4, 2000.0))
    np.testing.assert_allclose(lo, cables.floors)
    np.testing.assert_allclose(cables.at_pulleys(hi), 2000.0)
    # a floor over the ceiling is held at the ceiling
    lo, hi = cables.bounds(np.full(4, 150.0), np.full(4, 500.0))
    np.testing.assert_allclose(lo, hi)
    # a rig without sag bounds keeps its floors
    bare = dataclasses.replace(span_rig, safety=dataclasses.replace(
        span_rig.safety, sag=None, sag_angle=None))
    assert not np.any(cables_at(bare, HOLD, TENSIONS)[0].floors)


def test_the_rig_files_cable_table(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """``[modules.cable]``: a mass per metre and EA, or a modulus with a diameter; each
    impossible or doubly given value refused with where it is."""
    from schemas.errors import RigError

    text = SPAN.read_text()
    rig = load_rig(SPAN)
    assert rig.modules[0].cable_mass == 0.25
    assert rig.modules[0].cable_ea == pytest.approx(60e9 * math.pi * 0.008**2 / 4.0)
    for old, new, problem in (
            ('modulus = "60 GPa"', 'modulus = "60 GPa"\nea = "3e6 N"', "ea both given"),
            ('diameter = "8 mm"', "", "needs the rope's diameter"),
            ('mass = "0.25 kg/m"', 'mass = "2.5 kg/m"', "denser than any rope"),
            ('mass = "0.25 kg/m"', 'mass = "-1 kg/m"', "must be in"),
            ('[module_defaults]\n', '[module_defaults]\ncable_ea = "3e6 N"\n', "given twice"),
            ('modulus = "60 GPa"', 'modulus = "2000 GPa"', "must be in")):
        path = tmp_path / "rig.toml"
        path.write_text(text.replace(old, new, 1))
        with pytest.raises(RigError, match=problem):
            load_rig(path)


def test_the_sag_model_on_its_own() -> None:
    """:class:`Sag` of a rig: the weights per metre and stiffnesses by rig order."""
    rig = load_rig(SPAN)
    sag = Sag(rig)
    assert sag.hangs and sag.weight == pytest.approx([0.25 * GRAVITY] * 4)
    chords, unstretched = sag.chords([0], np.array([[0.8, 0.0, 0.6]]), np.array([1000.0]),
                                     np.array([16.0]))
    assert unstretched[0] == pytest.approx(16.0 / (1.0 + 1000.0 / rig.modules[0].cable_ea))
    x, z = catenary.span(800.0, 600.0, unstretched[0], sag.weight[0], rig.modules[0].cable_ea)
    np.testing.assert_allclose(chords[0], [float(x), 0.0, float(z)])


def test_a_moving_bases_chord_is_read_in_its_own_frame(span_rig: Rig, paper_rig: Rig) -> None:
    """A relocation's and a glide's estimate of a base take its cable's chord in its base's
    frame (only its IMU's tilt known): on hanging rope, the true chord turned into that frame;
    on a weightless rig, the readings as they are."""
    _, states, _ = cables_at(span_rig, HOLD, TENSIONS)
    placement = Placement(span_rig)
    units, _, lengths = cable_vectors(span_rig.anchors(), span_rig.attachments_from_com(),
                                      HOLD, np.eye(3))
    for i, s in enumerate(states):
        u, length = placement.chord_of(s)
        assert length == pytest.approx(lengths[i], abs=1e-6)
        np.testing.assert_allclose(u, span_rig.module(s.id).rotation().T @ units[i], atol=1e-7)
    plain = states_at(paper_rig, POSE, tension=120.0)[0]
    u, length = Placement(paper_rig).chord_of(plain)
    assert tuple(u) == plain.u and length == plain.length
