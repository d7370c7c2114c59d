"""The tension QP: KKT conditions, agreement with an exact reference, the paper's statics and
every edge case of the issue."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coordinator.geometry import structure_matrix
from coordinator.qp import (
    BACKENDS,
    QP_BACKENDS,
    Bounds,
    QPInputError,
    TensionResult,
    TensionSolver,
    solve_tensions,
)
from coordinator.statics import solve_at_pose
from schemas.rig import Rig

FAST = ("daqp", "osqp")


def assert_kkt(J: np.ndarray, w: np.ndarray, result: TensionResult, lo: np.ndarray,
               hi: np.ndarray, weights: np.ndarray | None = None, wt: float = 1e-3) -> None:
    """Box-constrained QP optimality: the gradient vanishes on free tensions and points out
    of the box on tensions at a bound."""
    weights = np.ones(J.shape[0]) if weights is None else weights
    t = result.tensions
    assert np.all(t >= lo - 1e-9) and np.all(t <= hi + 1e-9)
    grad = 2.0 * (J.T @ (weights * (J @ t - w))) + 2.0 * wt * t
    scale = 1e-4 * (1.0 + np.abs(J).sum() * np.abs(w).max() + wt * np.abs(t).max())
    span = np.maximum(hi - lo, 1.0)
    at_lo = t - lo <= 1e-5 * span
    at_hi = hi - t <= 1e-5 * span
    free = ~(at_lo | at_hi)
    assert np.all(np.abs(grad[free]) <= scale), (grad, t)
    assert np.all(grad[at_lo & ~at_hi] >= -scale), (grad, t)
    assert np.all(grad[at_hi & ~at_lo] <= scale), (grad, t)


def random_problem(seed: int, n: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    anchors = rng.uniform(-3, 3, (n, 3)) + np.array([0.0, 0.0, 4.0])
    attachments = rng.uniform(-0.4, 0.4, (n, 3)) if k == 6 else np.zeros((n, 3))
    position = rng.uniform(-0.5, 0.5, 3) + np.array([0.0, 0.0, 1.0])
    rows = {2: [0, 2], 3: [0, 1, 2], 6: [0, 1, 2, 3, 4, 5]}[k]
    J = structure_matrix(anchors, attachments, position, np.eye(3))[rows]
    w = np.zeros(6)
    w[2] = rng.uniform(50, 1500)
    w[:2] += rng.normal(0, 30, 2)
    return J, w[rows]


@pytest.mark.parametrize("backend", BACKENDS)
@given(seed=st.integers(0, 10**6), n=st.integers(1, 12), k=st.sampled_from([2, 3, 6]))
@settings(max_examples=60, deadline=None, derandomize=True)  # the same examples on every run
def test_kkt_on_random_geometries(backend: str, seed: int, n: int, k: int) -> None:
    J, w = random_problem(seed, n, k)
    lo, hi = np.full(n, 30.0), np.full(n, 800.0)
    result = solve_tensions(J, w, lo, hi, backend=backend)
    status, _, exact = result.status.partition("; ")
    assert status in ("solved", "inaccurate") and exact in ("", "exact", "within")
    if exact:  # the paper's cost missed and the exact step made the wrench instead
        assert result.feasible and np.all(result.tensions >= lo) and np.all(result.tensions <= hi)
    else:
        assert_kkt(J, w, result, lo, hi)
    np.testing.assert_allclose(result.wrench, J @ result.tensions)
    np.testing.assert_allclose(result.residual, w - result.wrench)


@pytest.mark.parametrize("backend", FAST)
@given(seed=st.integers(0, 10**6), n=st.integers(2, 16), k=st.sampled_from([3, 6]))
@settings(max_examples=60, deadline=None, derandomize=True)  # the same examples on every run
def test_objective_matches_the_exact_reference(backend: str, seed: int, n: int, k: int) -> None:
    J, w = random_problem(seed, n, k)
    reference = solve_tensions(J, w, 30.0, 800.0, backend="scipy")
    result = solve_tensions(J, w, 30.0, 800.0, backend=backend)
    assert result.objective <= reference.objective * (1 + 1e-5) + 1e-6
    assert result.objective >= reference.objective * (1 - 1e-5) - 1e-6


def test_gravity_compensation_on_the_paper_rig(paper_rig: Rig) -> None:
    solution = solve_at_pose(paper_rig, [0.0, 0.0, 1.0], np.eye(3))
    r = solution.result
    assert r.feasible
    weight = 27.2 * 9.81
    assert r.wrench[1] == pytest.approx(weight, rel=0.01)  # z, the second controlled row
    assert abs(r.wrench[0]) < 1.0
    assert np.all(r.tensions >= 30.0 - 1e-9)
    t = dict(zip(solution.modules, r.tensions, strict=True))
    assert t["left-up"] == pytest.approx(t["right-up"], rel=1e-4)  # symmetric pose
    assert t["left-low"] == pytest.approx(t["right-low"], rel=1e-4)


def test_four_modules_halve_the_mean_tension_of_two(paper_rig: Rig) -> None:
    """The paper's scaling result (E3): mean tension with four ~ half of that with two."""
    ratios = []
    for x, z in [(0.0, 1.0), (-0.5, 0.8), (0.5, 1.3), (0.3, 0.6)]:
        four = solve_at_pose(paper_rig, [x, 0.0, z], np.eye(3)).result
        two = solve_at_pose(paper_rig, [x, 0.0, z], np.eye(3),
                            modules=["left-up", "right-up"]).result
        assert four.feasible and two.feasible
        ratios.append(four.tensions.mean() / two.tensions.mean())
    assert 0.4 <= float(np.mean(ratios)) <= 0.65


def test_spatial_rig_holds_its_payload(spatial_rig: Rig) -> None:
    result = solve_at_pose(spatial_rig, spatial_rig.control.hold_position, np.eye(3)).result
    assert result.feasible
    assert result.wrench[2] == pytest.approx(120 * 9.81, rel=0.01)


@pytest.mark.parametrize("backend", BACKENDS)
def test_fewer_cables_than_dof_is_best_effort(backend: str) -> None:
    J = structure_matrix(np.array([[0, 0, 3.0]]), np.zeros((1, 3)), [0.5, 0, 1], np.eye(3))[:3]
    result = solve_tensions(J, [0.0, 0.0, 200.0], 30.0, 500.0, backend=backend)
    assert not result.feasible
    assert result.status in ("solved", "inaccurate")
    assert_kkt(J, np.array([0.0, 0.0, 200.0]), result, np.array([30.0]), np.array([500.0]))


@pytest.mark.parametrize("backend", BACKENDS)
def test_parallel_and_coincident_cables(backend: str) -> None:
    anchors = np.array([[0, 0, 3.0], [0, 0, 3.0], [0, 0, 3.0]])
    J = structure_matrix(anchors, np.zeros((3, 3)), [0, 0, 1.0], np.eye(3))[:3]
    result = solve_tensions(J, [0.0, 0.0, 300.0], 30.0, 500.0, backend=backend)
    assert result.feasible
    np.testing.assert_allclose(result.tensions, [100.0, 100.0, 100.0], atol=0.1)


@pytest.mark.parametrize("backend", BACKENDS)
def test_unreachable_wrench_is_best_effort(backend: str) -> None:
    J, w = random_problem(3, 4, 3)
    lo, hi = np.full(4, 30.0), np.full(4, 60.0)
    result = solve_tensions(J, w * 100, lo, hi, backend=backend)
    assert not result.feasible
    assert np.all(result.tensions <= 60.0 + 1e-9)
    assert_kkt(J, w * 100, result, lo, hi)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_input_is_a_clear_error(bad: float) -> None:
    J, w = random_problem(1, 4, 3)
    J_bad = J.copy()
    J_bad[1, 2] = bad
    with pytest.raises(QPInputError, match="J must be finite"):
        solve_tensions(J_bad, w, 30.0, 400.0)
    with pytest.raises(QPInputError, match="w_des must be finite"):
        solve_tensions(J, [0.0, bad, 1.0], 30.0, 400.0)
    with pytest.raises(QPInputError, match="t_max must be finite"):
        solve_tensions(J, w, 30.0, [400.0, bad, 400.0, 400.0])


def test_bad_bounds_and_shapes() -> None:
    J, w = random_problem(1, 4, 3)
    with pytest.raises(QPInputError, match="t_min > t_max for cable 2"):
        solve_tensions(J, w, [30.0, 30.0, 500.0, 30.0], 400.0)
    with pytest.raises(QPInputError, match="cannot push"):
        solve_tensions(J, w, -1.0, 400.0)
    with pytest.raises(QPInputError, match="3 entries"):
        solve_tensions(J, [1.0, 2.0], 30.0, 400.0)
    with pytest.raises(QPInputError, match="4 entries"):
        solve_tensions(J, w, [30.0, 30.0], 400.0)
    with pytest.raises(QPInputError, match="unknown QP backend"):
        TensionSolver("cplex")
    with pytest.raises(QPInputError, match="bounds for 3 cables, J has 4"):
        TensionSolver().solve_within(J, w, Bounds(30.0, 400.0, 3))
    with pytest.raises(QPInputError, match="t_min must be finite"):
        Bounds([np.nan, 30.0], 400.0, 2)


def test_bounds_are_checked_once_and_are_the_solvers_own() -> None:
    """``Bounds`` made once answer as the bounds given each call do, and writing the arrays
    they were made from afterwards changes nothing (they are copies)."""
    J, w = random_problem(3, 6, 3)
    lo, hi = np.full(6, 30.0), np.full(6, 800.0)
    bounds = Bounds(lo, hi, 6)
    lo[:] = 1000.0  # after the check: not seen
    solver, fresh = TensionSolver(), TensionSolver()
    for i in range(5):
        shifted = w + np.array([5.0 * i, 0.0, 0.0])
        np.testing.assert_allclose(solver.solve_within(J, shifted, bounds).tensions,
                                   fresh.solve(J, shifted, 30.0, 800.0).tensions, atol=1e-9)
    assert bounds.lo[0] == 30.0
    assert Bounds(0.0, 1e308, 3).hi[2] == 1e308  # finite, though their sum overflows


def _exact_cold(J: np.ndarray, w: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                solver: TensionSolver) -> np.ndarray | None:
    """The exact step as it was before issue 33: a cold ``daqp.solve`` of each problem, the
    exact one first."""
    import daqp

    k, n = J.shape
    band = 0.999 * (solver.residual_abs + solver.residual_rel * np.abs(w))
    for width, sense in ((np.zeros(k), 5), (band, 0)):
        senses = np.concatenate([np.zeros(n), np.full(k, sense)]).astype(np.intc)
        x, _, flag, _ = daqp.solve(2.0 * solver.tension_weight * np.eye(n), np.zeros(n), J,
                                   np.concatenate([hi, w + width]),
                                   np.concatenate([lo, w - width]), senses)
        if flag in (1, 2):
            return np.clip(x, lo, hi)
    return None


def test_the_warm_exact_step_gives_the_cold_answers_along_a_path() -> None:
    """Along ``bench qp``'s path of the 8-cable box (the paper's cost misses at a quarter of
    its poses, exact and within answers and none among them), the warm exact step, which
    tries ``within`` first after a pose with no answer, returns the cold solves' answers."""
    from co3mandr.bench.qp import bench_geometry, pose_sequence

    anchors, attachments = bench_geometry(8, 6)
    solver = TensionSolver()
    bounds = Bounds(30.0, 2000.0, 8)
    kinds: set[str] = set()
    for i, (position, rotation) in enumerate(pose_sequence(600)):
        J = structure_matrix(anchors, attachments, list(position), rotation)
        w = np.array([20.0 * np.sin(i / 50.0), 0.0, 120.0 * 9.81, 0.0, 0.0, 0.0])
        result = solver.solve_within(J, w, bounds)
        kind = result.status.partition("; ")[2]
        paper = TensionSolver(exact=False).solve(J, w, 30.0, 2000.0)
        cold = None if paper.feasible else _exact_cold(J, w, bounds.lo, bounds.hi, solver)
        if cold is None:
            np.testing.assert_allclose(result.tensions, paper.tensions, atol=1e-6)
            kinds.add(kind or ("none" if not paper.feasible else "paper"))
        else:
            np.testing.assert_allclose(result.tensions, cold, atol=1e-6)
            kinds.add(kind)
    assert kinds == {"paper", "exact", "within", "none"}, kinds


@pytest.mark.parametrize("backend", FAST)
def test_warm_solver_sets_up_only_when_members_change(backend: str) -> None:
    solver = TensionSolver(backend)
    anchors = np.array([[-2, 0, 2.5], [-2, 0, 1.9], [2, 0, 2.5], [2, 0, 1.9]])
    for i in range(50):
        J = structure_matrix(anchors, np.zeros((4, 3)), [0.01 * i, 0, 1.0], np.eye(3))[[0, 2]]
        result = solver.solve(J, [0.0, 266.8], 30.0, 400.0, members=("a", "b", "c", "d"))
        assert result.feasible and result.status == "solved"
    assert solver.setups == 1
    J3 = J[:, :3]
    solver.solve(J3, [0.0, 266.8], 30.0, 400.0, members=("a", "b", "c"))
    assert solver.setups == 2
    solver.solve(J3, [0.0, 266.8], 30.0, 400.0, members=("a", "b", "d"))  # same n, other set
    assert solver.setups == 3


class _Crashing:
    """A QP backend whose first workspace crashes on its solve (a lab's flaky plugin, say);
    a workspace made after that is DAQP's."""

    made = 0

    def __init__(self, n: int) -> None:
        _Crashing.made += 1
        self.crashes = _Crashing.made == 1
        self.daqp = QP_BACKENDS.get("daqp")(n)

    def solve(self, *args: Any) -> tuple[np.ndarray, str]:
        if self.crashes:
            raise RuntimeError("solver crashed")
        return self.daqp.solve(*args)  # type: ignore[no-any-return]


def test_backend_failure_falls_back_and_never_raises() -> None:
    J, w = random_problem(5, 6, 3)
    good = TensionSolver("daqp").solve(J, w, 30.0, 800.0)
    QP_BACKENDS.register("crashing", _Crashing)
    try:
        solver = TensionSolver("crashing")
        result = solver.solve(J, w, 30.0, 800.0)
        assert result.status.startswith("fallback: solver crashed")
        np.testing.assert_allclose(result.tensions, good.tensions, atol=1.0)
        again = solver.solve(J, w, 30.0, 800.0)  # a fresh workspace after the failure
        assert again.status == "solved" and _Crashing.made == 2
    finally:
        QP_BACKENDS.unregister("crashing")


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_answer_and_its_flag_agree_at_the_bounds_edge(backend: str) -> None:
    """Two vertical cables of 60 N each under a weight, with a tension weight large enough
    that the paper's cost trades a third of the wrench for smaller tensions: where bounded
    tensions make the wrench, they are returned (the least of them); where only tensions
    within the residual tolerance exist (just inside what the bounds allow), the least of
    those; just outside it, not feasible."""
    solver = TensionSolver(backend, tension_weight=1.0)
    J, lo, hi = np.array([[1.0, 1.0]]), np.zeros(2), np.full(2, 60.0)
    paper = TensionSolver(backend, tension_weight=1.0, exact=False).solve(J, [100.0], lo, hi)
    assert not paper.feasible and paper.tensions == pytest.approx([33.3, 33.3], abs=0.1)
    inside = solver.solve(J, [100.0], lo, hi)
    assert inside.feasible and inside.status.endswith("exact")
    assert inside.tensions == pytest.approx([50.0, 50.0], abs=1e-6)
    tolerance = solver.residual_abs + solver.residual_rel * 124.0  # 4.48 N at 124 N
    edge = solver.solve(J, [124.0], lo, hi)  # 4 N more than the bounds make
    assert tolerance > 124.0 - 120.0 and edge.feasible and edge.status.endswith("within")
    # the least tensions within the tolerance: on its edge (a thousandth inside), equal
    assert edge.tensions.sum() == pytest.approx(124.0 - 0.999 * tolerance, abs=1e-6)
    assert edge.tensions[0] == pytest.approx(edge.tensions[1], abs=1e-6)
    beyond = solver.solve(J, [125.0], lo, hi)  # 5 N more: out of its 4.5 N tolerance
    assert not beyond.feasible and abs(beyond.residual[0]) > solver.residual_abs + \
        solver.residual_rel * 125.0


def test_feasible_is_true_exactly_when_the_tensions_make_the_wrench() -> None:
    """At the edge of the 8-cable box's workspace (``bench qp --edge``): the flag agrees with
    the tensions returned at every pose, and wherever an LP finds bounded tensions within
    tolerance, the solver returns such tensions."""
    from co3mandr.bench.qp import edge_check

    check = edge_check(120)
    assert check.missed > 0 and check.exact_exist > 0  # the edge was reached: not vacuous
    assert check.flag_disagrees == 0 and check.wrong_false == 0, check
