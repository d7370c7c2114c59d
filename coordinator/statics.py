"""Tensions that make a wanted wrench at a given pose of a rig (``co3mandr solve``)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from coordinator.geometry import structure_matrix
from coordinator.qp import TensionResult, TensionSolver
from schemas.rig import Rig


@dataclass(frozen=True, slots=True)
class PoseSolution:
    """The QP's answer at one pose: the modules used (in order), the full 6 x n structure
    matrix, the desired 6-wrench and the result on the controlled rows."""

    modules: tuple[str, ...]
    structure: np.ndarray
    wrench_des: np.ndarray
    result: TensionResult


SWING_ROWS = [0, 2, 4]
"""A planar x-z rig's rows with its pitch's swing damped (``[control] swing_damping``)."""
SWING_WEIGHT = 1.0  # 1/(N m)^2: the swing row's weight, beside the forces' (1/N^2)


def rig_solver(rig: Rig, backend: str | None = None, swing: bool = False) -> TensionSolver:
    """A warm TensionSolver with the rig's QP settings (weights of its controlled rows; with
    ``swing``, of :data:`SWING_ROWS`, the moment's :data:`SWING_WEIGHT`)."""
    q = rig.qp
    weights = np.asarray(q.wrench_weights)[list(rig.dof)]
    if swing:  # its moment is a wish, not a must: no exact step for it
        return TensionSolver(backend or q.backend, np.array([*weights, SWING_WEIGHT]),
                             q.tension_weight, q.residual_abs, q.residual_rel, exact=False)
    return TensionSolver(backend or q.backend, weights, q.tension_weight, q.residual_abs,
                         q.residual_rel)


def solve_at_pose(rig: Rig, position: Sequence[float], rotation: np.ndarray,
                  wrench_des: Sequence[float] | None = None,
                  modules: Sequence[str] | None = None,
                  solver: TensionSolver | None = None) -> PoseSolution:
    """Solve the rig's QP at a pose of its COM. ``wrench_des`` (6 values) defaults to gravity
    compensation; ``modules`` to all of the rig's modules (KeyError for an unknown id)."""
    ids = tuple(modules) if modules else rig.module_ids
    specs = [rig.module(i) for i in ids]
    if len(set(ids)) != len(ids):
        raise ValueError(f"a module is named twice in {', '.join(ids)}")
    index = [rig.module_ids.index(i) for i in ids]
    J = structure_matrix(rig.anchors()[index], rig.attachments_from_com()[index], position,
                         rotation)
    w = rig.payload.gravity_wrench() if wrench_des is None else np.asarray(wrench_des, float)
    if w.shape != (6,):
        raise ValueError(f"the desired wrench must have 6 values, got {w.shape}")
    rows = list(rig.dof)
    result = (solver or rig_solver(rig)).solve(
        J[rows], w[rows], [s.t_min for s in specs], [s.t_max for s in specs], members=ids)
    return PoseSolution(ids, J, w, result)
