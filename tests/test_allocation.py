"""Tension allocation, directly: the setpoints' step cap and SAFE lock, the QP for the
desired wrench less the held shares, the external wrench from the measured tensions."""

from __future__ import annotations

import numpy as np
import pytest

from coordinator.allocation import Allocation
from coordinator.geometry import cable_vectors, structure_matrix_from_units
from coordinator.qp import Bounds
from schemas.messages import SetpointMode
from schemas.rig import GRAVITY, Rig
from tests.support.states import POSE, states_at


def structure(rig: Rig) -> np.ndarray:
    units, levers, _ = cable_vectors(rig.anchors(), rig.attachments_from_com(), POSE,
                                     np.eye(3))
    return structure_matrix_from_units(units, levers)


def test_setpoints_step_no_more_than_the_cap_and_lock_in_safe(paper_rig: Rig) -> None:
    allocation = Allocation(paper_rig, epoch=7)
    states = states_at(paper_rig, POSE, tension=100.0)
    cap = paper_rig.safety.setpoint_step_max
    n = len(states)
    ids = [s.id for s in states]
    tracked = np.array([s.tension_cmd for s in states])
    seqs = np.array([s.seq for s in states])

    def result(tensions: float) -> np.ndarray:
        return np.full(n, tensions)

    first = allocation.setpoints(ids, tracked, seqs, result(100.0), safe=False, stamp=5.0)
    assert [sp.tension for sp in first] == pytest.approx([100.0] * n)
    assert {(sp.seq, sp.epoch, sp.stamp, sp.mode) for sp in first} == \
        {(1, 7, 5.0, SetpointMode.ACTIVE)}
    second = allocation.setpoints(ids, tracked, seqs, result(200.0), safe=False, stamp=5.002)
    assert [sp.tension for sp in second] == pytest.approx([100.0 + cap] * n)
    allocation.forget(states[0].id)  # joined anew: no cap from its last setpoint
    third = allocation.setpoints(ids, tracked, seqs, result(200.0), safe=False, stamp=5.004)
    assert third[0].tension == pytest.approx(200.0)
    assert third[1].tension == pytest.approx(100.0 + 2 * cap)
    locked = allocation.setpoints(ids, tracked, seqs, result(0.0), safe=True, stamp=5.006)
    assert [sp.tension for sp in locked] == pytest.approx([s.tension_cmd for s in states])
    assert {sp.mode for sp in locked} == {SetpointMode.SAFE} and locked[0].seq == 4


def test_the_qp_carries_the_weight_less_what_held_shares_carry(paper_rig: Rig) -> None:
    allocation = Allocation(paper_rig, epoch=1)
    J = structure(paper_rig)
    ids = paper_rig.module_ids
    allocation.wrench_des = allocation.pid.gravity.copy()
    lo = np.array([m.t_min for m in paper_rig.modules])
    hi = np.array([m.t_max for m in paper_rig.modules])
    weight = paper_rig.payload.mass * GRAVITY
    within = paper_rig.qp.residual_abs + paper_rig.qp.residual_rel * weight
    whole = allocation.solve(J, np.zeros(6), Bounds(lo, hi, len(ids)), ids)
    assert whole.feasible and allocation.last_result is whole
    assert (J @ whole.tensions)[2] == pytest.approx(weight, abs=within)
    held = J[:, 0] * 80.0  # a lost member's braked cable still pulls 80 N
    less = allocation.solve(J, held, Bounds(lo, hi, len(ids)), ids)
    assert (J @ less.tensions + held)[[0, 2]] == pytest.approx([0.0, weight], abs=within)
    assert less.tensions.sum() < whole.tensions.sum() - 40.0  # the held share's, not theirs
    assert allocation.can_carry(J, Bounds(lo, hi, len(ids)), ids)
    assert not allocation.can_carry(J, Bounds(lo, lo + 1.0, len(ids)), ids)


def test_the_external_wrench_is_what_the_cables_do_not_explain(paper_rig: Rig) -> None:
    """The payload still while its cables pull 20 N less upward than its weight: someone
    holds the rest up; the estimate settles there at the filter's pace."""
    allocation = Allocation(paper_rig, epoch=1)
    J = structure(paper_rig)
    rows = [0, 2]
    weight = allocation.pid.gravity
    target = weight.copy()
    target[2] -= 20.0
    tensions = np.linalg.lstsq(J[rows], target[rows], rcond=None)[0]
    for _ in range(2000):
        allocation.estimate_external(J, tensions, np.zeros(6), np.zeros(3), 0.002)
    assert allocation.external[2] == pytest.approx(20.0, abs=0.05)
    assert allocation.external[1] == 0.0  # a row the rig does not control
    before = allocation.external.copy()
    allocation.estimate_external(J, tensions, np.zeros(6), np.zeros(3), 0.0)
    assert np.array_equal(allocation.external, before)  # no time, no update


def test_a_planar_rigs_free_pitch_swing_is_damped_when_asked() -> None:
    """The gap crossing's plank, lifted near one stack, pitches to where it hangs (about
    17 deg) and, undamped (the paper's allocation: forces only), swings about it for good; with
    ``swing_damping`` the QP's moment row against its pitch rate stills it within seconds,
    its forces as before (the lift's height reached either way)."""
    from co3mandr.bench.harness import Harness
    from co3mandr.shipped import rig_path
    from schemas.rigfile import load_rig
    from tests.support.rigs import patched

    damped = load_rig(rig_path("gap-crossing"))
    assert damped.control.swing_damping > 0.0
    swings = {}
    for name, rig in (("damped", damped), ("free", patched(damped, "control",
                                                            swing_damping=0.0))):
        h = Harness(rig, seed=5, latency_steps=1, bus_latency_steps=1)
        h.run(10.0)
        rates = []
        for _ in range(round(2.0 / h.dt)):  # bounded: 2 s of the hold
            h.step()
            rates.append(abs(float(h.world.omega[1])))
        swings[name] = max(rates)
        assert h.world.position[2] == pytest.approx(rig.control.hold_position[2], abs=0.01)
    assert swings["damped"] < 0.1 * swings["free"] and swings["free"] > 0.5, swings
