"""Where a rig can work: the wrench-feasible workspace, pure.

A pose is in the workspace when it is inside the rig file's ``[workspace]`` box and the
modules can hold the payload there with every tension inside its limits (the tension QP's
answer is feasible for gravity compensation). ``co3mandr workspace`` maps it over a grid, also
with any one module lost; the coordinator refuses goto and path targets outside it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from coordinator.geometry import GeometryError, structure_matrix
from coordinator.qp import TensionSolver
from coordinator.sources import Box
from coordinator.statics import rig_solver
from schemas.frames import (
    Vector,
    matrix_to_rotation_vector,
    rotation_vector_to_matrix,
    rpy_to_matrix,
)
from schemas.rig import Rig

CHECK_STEP = 0.1  # m between two checked poses along a move


class Reach:
    """The wrench-feasibility test of one rig (a warm solver, the rig's geometry): its
    modules' exit points ``anchors`` (n x 3, the rig's order; default the rig file's), which
    it reads anew at each test (the coordinator's own array, where bases move)."""

    def __init__(self, rig: Rig, solver: TensionSolver | None = None,
                 anchors: np.ndarray | None = None) -> None:
        self.rig = rig
        self.solver = solver or rig_solver(rig)
        self._anchors = rig.anchors() if anchors is None else anchors
        self._attachments = rig.attachments_from_com()
        self._t_min = np.array([m.t_min for m in rig.modules])
        self._t_max = np.array([m.t_max for m in rig.modules])
        self._rows = list(rig.dof)
        self._gravity = rig.payload.gravity_wrench()[self._rows]
        self.box = Box.of(rig)

    def in_box(self, position: Vector) -> bool:
        """Inside the rig file's workspace box on the controlled axes."""
        return self.box.contains(position)

    def holds(self, position: Vector, rotation: np.ndarray,
              modules: Sequence[str] | None = None) -> bool:
        """Whether ``modules`` (default: all) can hold the payload at this pose."""
        ids = tuple(modules) if modules is not None else self.rig.module_ids
        if not ids:
            return False
        idx = [self.rig.module_ids.index(i) for i in ids]
        try:
            J = structure_matrix(self._anchors[idx], self._attachments[idx], position, rotation)
        except GeometryError:
            return False
        return self.solver.solve(J[self._rows], self._gravity, self._t_min[idx],
                                 self._t_max[idx], members=ids).feasible

    def problem(self, position: Vector, rotation: np.ndarray,
                modules: Sequence[str] | None = None) -> str:
        """Why the payload cannot be at this pose ("" when it can): "(x, y, z) m, outside
        ...")."""
        p = np.asarray(position, dtype=float)
        if not self.in_box(p):
            lo, hi = self.rig.workspace.lo, self.rig.workspace.hi
            return (f"({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m, outside the workspace box "
                    f"[{lo[0]}, {hi[0]}] x [{lo[1]}, {hi[1]}] x [{lo[2]}, {hi[2]}] m")
        if not self.holds(p, rotation, modules):
            who = f"the {len(modules)} members" if modules is not None else "the modules"
            return (f"({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m, outside the wrench-feasible "
                    f"workspace: {who} cannot hold the payload there within their tension "
                    "limits")
        return ""

    def move_problem(self, start: np.ndarray, start_rotation: np.ndarray, goal: np.ndarray,
                     goal_rotation: np.ndarray, modules: Sequence[str] | None = None) -> str:
        """Why a straight move cannot be made ("" when every pose along it, every
        ``CHECK_STEP``, is in the workspace)."""
        turn = matrix_to_rotation_vector(goal_rotation @ start_rotation.T)
        steps = max(1, int(np.ceil(max(float(np.linalg.norm(goal - start)),
                                       float(np.linalg.norm(turn))) / CHECK_STEP)))
        for k in range(1, steps + 1):
            s = k / steps
            problem = self.problem(start + s * (goal - start),
                                   rotation_vector_to_matrix(s * turn) @ start_rotation,
                                   modules)
            if problem:
                return problem
        return ""


@dataclass(frozen=True, slots=True)
class WorkspaceMap:
    """The feasible workspace over a grid of one plane: ``full[i, j]`` with every module,
    ``spare[i, j]`` with any one module lost, at ``(a[j], b[i])`` on ``axes``."""

    axes: tuple[int, int]
    fixed: tuple[int, float]  # the third axis and its value
    a: np.ndarray
    b: np.ndarray
    full: np.ndarray
    spare: np.ndarray
    in_box: np.ndarray

    @property
    def full_fraction(self) -> float:
        """Fraction of the grid's poses inside the box where all modules can hold it."""
        return float(self.full.sum() / max(self.in_box.sum(), 1))

    @property
    def spare_fraction(self) -> float:
        """The same with any one module lost."""
        return float(self.spare.sum() / max(self.in_box.sum(), 1))


def workspace_map(rig: Rig, resolution: float = 0.05, mass: float | None = None,
                  level: float | None = None) -> WorkspaceMap:
    """Map the wrench-feasible workspace of ``rig`` (its payload, or one of ``mass`` kg) in
    the x-z plane of a planar rig, or the horizontal slice at height ``level`` (default: the
    hold pose's) of a spatial one; the payload keeps its hold orientation."""
    if mass is not None:
        rig = dataclasses.replace(rig, payload=dataclasses.replace(rig.payload, mass=mass))
    reach = Reach(rig)
    planar = 1 not in rig.dof
    axes = (0, 2) if planar else (0, 1)
    third = 1 if planar else 2
    value = (rig.control.hold_position[third] if level is None or planar else level)
    lo, hi = np.asarray(rig.workspace.lo), np.asarray(rig.workspace.hi)
    a = np.arange(lo[axes[0]], hi[axes[0]] + 1e-9, resolution)
    b = np.arange(lo[axes[1]], hi[axes[1]] + 1e-9, resolution)
    rotation = rpy_to_matrix(rig.control.hold_rpy)
    ids = rig.module_ids
    full = np.zeros((len(b), len(a)), dtype=bool)
    spare = np.zeros_like(full)
    box = np.zeros_like(full)
    for i, vb in enumerate(b):
        for j, va in enumerate(a):
            p = np.zeros(3)
            p[axes[0]], p[axes[1]], p[third] = va, vb, value
            box[i, j] = reach.in_box(p)
            if not box[i, j] or not reach.holds(p, rotation):
                continue
            full[i, j] = True
            spare[i, j] = len(ids) > 1 and all(
                reach.holds(p, rotation, ids[:k] + ids[k + 1:]) for k in range(len(ids)))
    return WorkspaceMap(axes, (third, float(value)), a, b, full, spare, box)
