"""``co3mandr bench qp``: solve time of each QP backend over a smooth sequence of poses."""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from coordinator.geometry import structure_matrix
from coordinator.qp import BACKENDS, Bounds, TensionSolver
from schemas.frames import rpy_to_matrix


@dataclass(frozen=True, slots=True)
class QPBenchRow:
    """Figures of one backend on one problem family."""

    dof: int
    modules: int
    backend: str
    calls: int
    p50_us: float
    p99_us: float
    max_us: float
    max_tension_diff: float  # N, against the first backend measured
    feasible_share: float
    bare_p50_us: float = math.nan  # the same problems, DAQP's own update + solve only
    bare_p99_us: float = math.nan


def bench_geometry(n: int, dof: int, seed: int = 7) -> tuple[np.ndarray, np.ndarray]:
    """Anchors around a 6 x 6 x 4 m frame (alternating heights) and attachments: at the COM for
    a point mass (3-DoF), on the corners of a 0.8 x 0.6 x 0.4 m box for a rigid body (6-DoF)."""
    rng = np.random.default_rng(seed)
    angles = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False) + rng.uniform(-0.1, 0.1, n)
    heights = np.where(np.arange(n) % 2 == 0, 4.0, 3.4)
    anchors = np.column_stack([3.0 * np.cos(angles), 3.0 * np.sin(angles), heights])
    if dof == 3:
        return anchors, np.zeros((n, 3))
    corners = np.array([[sx * 0.4, sy * 0.3, sz * 0.2]
                        for sz in (1, -1) for sx in (1, -1) for sy in (1, -1)])
    order = [0, 7, 2, 5, 1, 6, 3, 4]  # alternate top and bottom corners around the box
    attachments = np.array([corners[order[i % 8]] for i in range(n)])
    return anchors, attachments


def pose_sequence(steps: int) -> Iterable[tuple[np.ndarray, np.ndarray]]:
    """A slow circle of 0.3 m radius with a gentle rocking, as a control loop sees it."""
    for i in range(steps):
        phase = 2.0 * math.pi * i / steps
        position = np.array([0.3 * math.cos(phase), 0.3 * math.sin(phase), 1.5])
        rpy = (0.05 * math.sin(phase), 0.05 * math.cos(phase), 0.1 * math.sin(2 * phase))
        yield position, rpy_to_matrix(rpy)


def bench_qp(sizes: Sequence[int] = (2, 4, 8, 16, 32), dofs: Sequence[int] = (3, 6),
             backends: Sequence[str] = BACKENDS, steps: int = 2000,
             reference_steps: int = 300, mass: float = 120.0) -> list[QPBenchRow]:
    """Time every backend at every size and DoF count over ``steps`` consecutive poses (the
    scipy reference over ``reference_steps``, being slow); the first ``backend`` is the one the
    others' tensions are compared with."""
    rows: list[QPBenchRow] = []
    for dof in dofs:
        selected = [0, 1, 2] if dof == 3 else [0, 1, 2, 3, 4, 5]
        for n in sizes:
            anchors, attachments = bench_geometry(n, dof)
            reference: list[np.ndarray] = []
            for backend in backends:
                count = reference_steps if backend == "scipy" else steps
                solver = TensionSolver(backend, tension_weight=1e-3)
                times, bare, diffs, feasible = [], [], [0.0], 0
                model = _bare_daqp(len(selected), n) if backend == "daqp" else None
                bounds = Bounds(30.0, 2000.0, n)  # made once: the rig's limits
                poses = itertools.islice(pose_sequence(steps), count)  # same poses for all
                for i, (position, rotation) in enumerate(poses):
                    J = structure_matrix(anchors, attachments, list(position), rotation)[selected]
                    w = np.zeros(6)
                    w[2] = mass * 9.81
                    w[0] = 20.0 * math.sin(i / 50.0)
                    start = time.perf_counter()
                    result = solver.solve_within(J, w[selected], bounds)
                    elapsed = time.perf_counter() - start
                    if model is not None:
                        bare.append(model(J, w[selected], bounds.lo, bounds.hi))
                    if i > 0:  # the first call sets the workspace up
                        times.append(elapsed * 1e6)
                    feasible += result.feasible
                    if backend == backends[0]:
                        reference.append(result.tensions)
                    elif i < len(reference):
                        diffs.append(float(np.max(np.abs(result.tensions - reference[i]))))
                t = np.array(times)
                rows.append(QPBenchRow(dof, n, backend, len(t), float(np.percentile(t, 50)),
                                       float(np.percentile(t, 99)), float(t.max()), max(diffs),
                                       feasible / count,
                                       *((float(np.percentile(bare[1:], 50)),
                                          float(np.percentile(bare[1:], 99))) if bare
                                         else (math.nan, math.nan))))
    return rows


@dataclass(frozen=True, slots=True)
class EdgeCheck:
    """The QP's answer against its flag near the edge of the workspace (:func:`edge_check`)."""

    poses: int
    missed: int  # the paper's cost leaves a residual out of tolerance
    exact_exist: int  # of those, poses where bounded tensions that make the wrench exist (LP)
    flag_disagrees: int  # feasible=True with the returned tensions out of tolerance
    wrong_false: int  # feasible=False where the LP finds tensions within tolerance
    solve_p50_us: float  # the whole solve at these poses (the exact fallback included)
    solve_max_us: float


def edge_poses(count: int, seed: int = 11) -> list[tuple[np.ndarray, np.ndarray]]:
    """Poses of the bench's 8-cable box out to the edge of its workspace: 0.5-2.0 m from the
    centre of its 6 m frame, 0.5-3.2 m high, turned by up to 0.3 rad about each axis."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        r, a = rng.uniform(0.5, 2.0), rng.uniform(0.0, 2.0 * math.pi)
        position = np.array([r * math.cos(a), r * math.sin(a), rng.uniform(0.5, 3.2)])
        out.append((position, rpy_to_matrix(tuple(rng.uniform(-0.3, 0.3, 3)))))
    return out


def edge_check(count: int = 400, n: int = 8, mass: float = 120.0, t_min: float = 30.0,
               t_max: float = 2500.0, backend: str = "daqp") -> EdgeCheck:
    """At ``count`` poses near the edge of the 6-DoF box's workspace (:func:`edge_poses`), with
    the default weights: where the paper's cost misses the weight's wrench, whether bounded
    tensions that make it exist (an LP: scipy's HiGHS), and whether the solver's ``feasible``
    agrees with the tensions it returns."""
    from scipy.optimize import linprog

    anchors, attachments = bench_geometry(n, 6)
    solver = TensionSolver(backend, tension_weight=1e-3)
    paper = TensionSolver(backend, tension_weight=1e-3, exact=False)  # the paper's cost alone
    w = np.zeros(6)
    w[2] = mass * 9.81
    lo, hi = np.full(n, t_min), np.full(n, t_max)
    tol = solver.residual_abs + solver.residual_rel * np.abs(w)
    missed = exact = disagree = wrong_false = 0
    times = []
    for position, rotation in edge_poses(count):
        J = structure_matrix(anchors, attachments, list(position), rotation)
        start = time.perf_counter()
        result = solver.solve(J, w, lo, hi)
        times.append((time.perf_counter() - start) * 1e6)
        if paper.solve(J, w, lo, hi).feasible:
            exists = True
        else:
            missed += 1
            lp = linprog(np.zeros(n), A_ub=np.vstack([J, -J]),
                         b_ub=np.concatenate([w + tol, tol - w]),
                         bounds=list(zip(lo, hi, strict=True)), method="highs")
            exists = lp.status == 0
            exact += exists
        within = bool(np.all(np.abs(result.residual) <= tol))
        disagree += result.feasible and not within
        wrong_false += exists and not result.feasible
    return EdgeCheck(count, missed, exact, disagree, wrong_false,
                     float(np.percentile(times, 50)), float(max(times)))


def format_edge(check: EdgeCheck) -> str:
    """One paragraph of :func:`edge_check`'s figures."""
    return (f"edge of the workspace (8-cable 6-DoF box, {check.poses} poses): the paper's cost "
            f"misses at {check.missed}, exact tensions exist at {check.exact_exist} of them; "
            f"feasible=True with tensions out of tolerance: {check.flag_disagrees}; "
            f"feasible=False where tensions within tolerance exist: {check.wrong_false}; "
            f"solve p50 {check.solve_p50_us:.0f} us, max {check.solve_max_us:.0f} us")


def bare_daqp_p50(n: int = 8, dof: int = 6, steps: int = 1000, mass: float = 120.0) -> float:
    """The p50 of DAQP's own update and solve (us) over ``steps`` poses of the bench's rig of
    ``n`` modules: the part of a QP cycle no code of ours is in (the machine's calibration)."""
    selected = [0, 1, 2] if dof == 3 else [0, 1, 2, 3, 4, 5]
    anchors, attachments = bench_geometry(n, dof)
    model = _bare_daqp(len(selected), n)
    w = np.zeros(6)
    w[2] = mass * 9.81
    lo, hi = np.full(n, 30.0), np.full(n, 2000.0)
    times = [model(structure_matrix(anchors, attachments, list(p), r)[selected], w[selected],
                   lo, hi) for p, r in pose_sequence(steps)]
    return float(np.percentile(times[1:], 50))


def _bare_daqp(k: int, n: int):  # type: ignore[no-untyped-def]
    """DAQP alone on the same problem as the solver's (P and q built outside the timing):
    ``model.update`` and ``model.solve``, in microseconds."""
    import daqp

    model = daqp.Model()
    empty = np.zeros((0, n))
    ready = [False]

    def solve(J: np.ndarray, w: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
        P = 2.0 * (J.T @ J) + 2e-3 * np.eye(n)
        q = -2.0 * (J.T @ w)
        start = time.perf_counter()
        if not ready[0]:
            model.setup(P, q, empty, hi, lo)
            ready[0] = True
        else:
            model.update(H=P, f=q, bupper=hi, blower=lo)
        model.solve()
        return (time.perf_counter() - start) * 1e6

    return solve


def format_rows(rows: Sequence[QPBenchRow]) -> str:
    """A Markdown table of benchmark rows, with the solve's p50 and p99 as multiples of the
    bare DAQP solve's (issue 33's target: at most 2)."""
    lines = ["| DoF | modules | backend | calls | p50 us | p99 us | max us | max dT N | feasible "
             "| bare DAQP p50 us | bare p99 us | p50 / bare | p99 / bare |",
             "|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        bare = ["", "", "", ""] if math.isnan(r.bare_p50_us) else [
            f"{r.bare_p50_us:.1f}", f"{r.bare_p99_us:.1f}", f"{r.p50_us / r.bare_p50_us:.1f}",
            f"{r.p99_us / r.bare_p99_us:.1f}"]
        lines.append(f"| {r.dof} | {r.modules} | {r.backend} | {r.calls} | {r.p50_us:.1f} | "
                     f"{r.p99_us:.1f} | {r.max_us:.1f} | {r.max_tension_diff:.2g} | "
                     f"{r.feasible_share:.0%} | {' | '.join(bare)} |")
    return "\n".join(lines)
