"""The poses a calibration visits, planned from the rig file: pure.

:func:`plan_poses` chooses them one by one from a grid through the workspace where the modules
hold the payload with room to spare, each the one that adds the most information on the
modules' unknowns (D-optimal) to what the rest pose and the poses before it give
(:mod:`coordinator.calibration`'s problem, linearised at the rig file's values).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from coordinator.calibration import (
    PER_MODULE,
    PRIORS,
    CableReading,
    PoseReadings,
    ReadingsProblem,
    condition_of,
)
from schemas.frames import rpy_to_matrix
from schemas.profiles import trapezoid_time
from schemas.rig import Rig

SPARE = 0.6  # of the tension ceiling: the most a planned pose asks of a module


@dataclass(frozen=True, slots=True)
class Plan:
    """The poses :func:`plan_poses` chose, in the order to visit them, with the condition of
    the problem they make (as :class:`Calibration`'s) and the motion's estimated time (s)."""

    poses: list[tuple[tuple[float, float, float], tuple[float, float, float]]]
    condition: float
    motion_s: float


def ideal_readings(rig: Rig, position: Sequence[float], rpy: Sequence[float],
                   modules: Sequence[str] | None = None, rest: bool = False) -> PoseReadings:
    """The readings the rig file's modules would give at a pose, without noise, with the
    QP's tensions (at ``rest``: each its floor): what the planner judges a pose by."""
    from coordinator.statics import solve_at_pose  # the QP's solver: only for planning

    rotation = rpy_to_matrix(rpy)
    ids = list(modules or rig.module_ids)
    tensions = [rig.module(m).t_min for m in ids] if rest else \
        solve_at_pose(rig, position, rotation, modules=ids).result.tensions.tolist()
    out = {}
    attachments = dict(zip(rig.module_ids, rig.attachments_from_com(), strict=True))
    for module_id, tension in zip(ids, tensions, strict=True):
        spec = rig.module(module_id)
        d = np.asarray(spec.anchor) - (np.asarray(position) + rotation @ attachments[module_id])
        length = float(np.linalg.norm(d))
        u = spec.rotation().T @ (d / length)
        out[module_id] = CableReading((float(u[0]), float(u[1]), float(u[2])),
                                      length, float(tension), spec.tilt)
    return PoseReadings(tuple(float(v) for v in position),  # type: ignore[arg-type]
                        tuple(float(v) for v in rpy), out)  # type: ignore[arg-type]


def _numeric_jacobian(problem: ReadingsProblem) -> np.ndarray:
    x = problem.x0()
    f0 = problem.residuals(x)[:problem.n_data]
    jac = np.empty((f0.size, x.size))
    for j in range(x.size):
        step = 1e-6
        x[j] += step
        jac[:, j] = (problem.residuals(x)[:problem.n_data] - f0) / step
        x[j] -= step
    return jac


def _module_information(rig: Rig, rest: PoseReadings, pose: PoseReadings | None,
                        ids: Sequence[str]) -> np.ndarray:
    """The information one pose's readings give on the modules' unknowns, its own pose's
    unknowns taken out (their Schur complement); ``pose`` None: the rest pose's."""
    problem = ReadingsProblem(rig, ids, [] if pose is None else [pose],
                       rest if pose is None else PoseReadings(rest.position, rest.rpy, {}))
    jac = _numeric_jacobian(problem)
    info = jac.T @ jac
    m = PER_MODULE * len(ids)
    if pose is None:
        return info
    a, b, c = info[:m, :m], info[:m, m:], info[m:, m:]
    return a - b @ np.linalg.solve(c + 1e-9 * np.eye(c.shape[0]), b.T)


def _candidates(rig: Rig, lift: float, per_axis: int = 5) -> list[np.ndarray]:
    """Poses on a grid through the workspace box (its middle 60 %, from ``lift`` m above the
    rest pose) where the rig file's modules hold the payload with room to spare (their
    tensions within :data:`SPARE` of their ceilings: the rig as believed is off by a tape
    measure's error, and its payload swings more near the edges)."""
    from coordinator.statics import solve_at_pose  # the QP's solver: only for planning

    lo, hi = np.asarray(rig.workspace.lo, float), np.asarray(rig.workspace.hi, float)
    rest = np.asarray(rig.payload.home_position, dtype=float)
    lo[2] = max(lo[2], rest[2] + lift)
    span = hi - lo
    lo, hi = lo + 0.2 * span, hi - 0.2 * span
    axes = [np.linspace(lo[a], hi[a], per_axis) if a in rig.dof and span[a] > 0 else
            np.array([rig.control.hold_position[a]]) for a in range(3)]
    rotation = rpy_to_matrix(rig.control.hold_rpy)
    out = []
    for x in axes[0]:
        for y in axes[1]:
            for z in axes[2]:
                p = np.array([x, y, z])
                result = solve_at_pose(rig, p.tolist(), rotation).result
                spare = min(m.t_max for m in rig.modules) * SPARE
                if result.feasible and float(np.max(result.tensions)) < spare:
                    out.append(p)
    return out


def plan_poses(rig: Rig, n: int = 12, lift: float = 0.05,
               modules: Sequence[str] | None = None) -> Plan:
    """``n`` poses that make every unknown of :func:`calibrate` observable: chosen one by one
    from a grid through the workspace (:func:`_candidates`), each the one that adds the most
    information (the largest log-determinant, D-optimal) to what the rest pose and the poses
    before it give; then ordered nearest first from the rest pose, lifted by ``lift`` m."""
    ids = list(modules or rig.module_ids)
    rpy = rig.control.hold_rpy
    rest_p = rig.payload.home_position
    rest = ideal_readings(rig, rest_p, rig.payload.home_rpy, ids, rest=True)
    units = np.tile(PRIORS, len(ids))
    prior = np.diag(1.0 / units**2)
    total = _module_information(rig, rest, None, ids) + prior
    candidates = _candidates(rig, lift)
    if not candidates:
        raise ValueError(f"rig {rig.name}: no pose in its workspace where its modules hold "
                         f"the payload with room to spare")
    infos = [_module_information(rig, rest, ideal_readings(rig, c.tolist(), rpy, ids), ids)
             for c in candidates]
    chosen: list[int] = []
    for _ in range(min(n, len(candidates))):
        best, best_value = -1, -math.inf
        for j, info in enumerate(infos):
            if j in chosen:
                continue
            sign, value = np.linalg.slogdet(total + info)
            if sign > 0 and value > best_value:
                best, best_value = j, value
        chosen.append(best)
        total = total + infos[best]
    condition = condition_of(total - prior, len(ids))
    # nearest first, from the rest pose lifted
    here = np.asarray(rest_p, dtype=float) + np.array([0.0, 0.0, lift])
    order, left = [], list(chosen)
    while left:
        j = min(left, key=lambda c: float(np.linalg.norm(candidates[c] - here)))
        order.append(j)
        left.remove(j)
        here = candidates[j]
    c = rig.control
    motion, here = 0.0, np.asarray(rest_p, dtype=float)
    for j in order:
        motion += trapezoid_time(float(np.linalg.norm(candidates[j] - here)), c.max_speed,
                           c.max_acceleration)
        here = candidates[j]
    poses = [(tuple(float(v) for v in candidates[j]), tuple(float(v) for v in rpy))
             for j in order]
    return Plan(poses, condition, motion)  # type: ignore[arg-type]
