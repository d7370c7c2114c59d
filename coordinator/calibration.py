"""Where the modules stand, from the payload's motion: pure (no zenoh, no asyncio).

The unknowns: each module's base position ``b_i`` (world), heading ``psi_i`` and tilt (its
IMU reads it; an unknown so that its noise averages over the poses), and what its drum's
length reading lacks (``dz_i``, added to its ``length_zero``); and each still pose's payload
position ``p_k`` and a small rotation ``w_k`` about the orientation it was sent to, in the
coordinates the payload moves in. The world frame is the payload's at rest before its lift
(pose 0, known: the payload's ``home_position`` and ``home_rpy``): the rest pose's readings
tie every base to it. Each reading of module ``i`` at pose ``k`` (its cable's length ``l`` at
tension ``T``, its direction ``u`` in its base's frame, its tilt) gives six residuals:

    (|a_i - q_ik| - (l + dz_i (1 + T / EA))) / s_len
    (R_i' (a_i - q_ik) / |a_i - q_ik| - u) / s_dir
    (tilt_i - tilt reading) / s_tilt

with ``a_i = b_i + R_i e_i`` its exit point (``R_i`` its base orientation, ``e_i`` its exit in
that frame) and ``q_ik = p_k + R_k c_i`` its attachment; and each still pose the balance of
its cables' pull ``T_i (a_i - q_ik) / |a_i - q_ik|`` and their moment about the COM against
the payload's weight. The balance is what tells the payload's turn at the poses: the lengths
and directions alone cannot tell a payload turned by ``e`` at every pose from exit points each
moved by ``e x c_i``. Weak priors (a tape measure's: the rig file's values within
:data:`PRIORS`) keep a badly chosen set of poses solvable; the poses
(:func:`coordinator.poses.plan_poses`) are chosen so that the readings alone determine every
unknown (the condition of the problem says how well). Solved by nonlinear least squares
(``scipy.optimize.least_squares``, Levenberg-Marquardt); the covariance of the estimates is
the inverse of the information at the solution, scaled by the residual's variance where that
exceeds the noise model's.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from coordinator.estimator import estimated_dof
from coordinator.sag import LEAST_TENSION
from schemas import catenary
from schemas.frames import base_rotations, exit_point, rpy_to_matrices, rpy_to_matrix
from schemas.rig import GRAVITY, Rig

PRIOR_BASE = 0.5  # m: a tape measure's base position, one sigma (weak on purpose)
PRIOR_HEADING = math.radians(20.0)  # a compass's heading
PRIOR_ZERO = 0.5  # m: a drum's length zero
PRIOR_TILT = math.radians(10.0)  # a base's tilt, before its IMU is read
TILT_SIGMA = 1e-4  # rad: one tilt reading (the agent's low-passed IMU, averaged at a pose)
FORCE_SIGMA = 1.0  # N: a still payload's balance of forces (load cells, friction, its swing)
MOMENT_SIGMA = 0.2  # N m: and of moments about its COM
PRIOR_CABLE = 1.0  # kg/m: a cable's mass per metre, where it is estimated (weak on purpose)
PER_MODULE = 7  # each module's unknowns: base (3), heading, length zero, tilt (2)
PRIORS = (PRIOR_BASE,) * 3 + (PRIOR_HEADING, PRIOR_ZERO, PRIOR_TILT, PRIOR_TILT)
LENGTH_SIGMA = 0.001  # m: a cable's length reading at rest (drum counts, stretch, swing)


def direction_sigma(bits: int) -> float:
    """A still payload's direction reading is off by its encoders' quantisation, which
    differs from pose to pose: a step (rad) over the square root of 12."""
    return 2.0 * math.pi / 2**bits / math.sqrt(12.0)


DIRECTION_SIGMA = direction_sigma(12)  # rad: the paper's module's 12-bit encoders


@dataclass(frozen=True, slots=True)
class CableReading:
    """One module's reading at one pose, averaged while the payload was still: its cable's
    direction ``u`` (unit, toward its exit point, in its base's frame), its length (m, with
    the rig file's ``length_zero``), tension (N) and its base's tilt (roll, pitch, rad)."""

    u: tuple[float, float, float]
    length: float
    tension: float
    tilt: tuple[float, float]


def rest_reading(r: Sequence[float]) -> CableReading:
    """A module's reading at rest from the coordinator's ``(ux, uy, uz, length, tension, roll,
    pitch)`` (:meth:`coordinator.core.CoordinatorCore.rest_readings`)."""
    return CableReading((r[0], r[1], r[2]), r[3], r[4], (r[5], r[6]))


@dataclass(frozen=True, slots=True)
class PoseReadings:
    """The readings at one pose, with the pose the payload was sent to (its orientation is the
    one the solve starts from and turns about)."""

    position: tuple[float, float, float]
    rpy: tuple[float, float, float]
    readings: Mapping[str, CableReading]


@dataclass(frozen=True, slots=True)
class ModuleEstimate:
    """One module's estimate and its 3-sigma bounds (m, rad, m), its residuals' RMS
    (length, m; direction, rad) and, where :func:`calibrate` estimated it, its cable's mass
    per metre (kg/m) with its 3-sigma bound."""

    id: str
    base: tuple[float, float, float]
    heading: float
    length_zero: float
    tilt: tuple[float, float]
    base_3sigma: tuple[float, float, float]
    heading_3sigma: float
    length_zero_3sigma: float
    length_rms: float
    direction_rms: float
    cable_mass: float | None = None  # kg/m, where it was estimated
    cable_mass_3sigma: float | None = None


@dataclass(slots=True)
class Calibration:
    """What :func:`calibrate` found: each module's estimate, the poses used, the problem's
    condition (of its information over the modules' unknowns, each scaled by its prior), the
    residual's scale against the noise model, and the solve's time (s)."""

    modules: dict[str, ModuleEstimate]
    poses: int
    condition: float
    residual_scale: float
    solve_s: float
    iterations: int
    notes: list[str] = field(default_factory=list)

    def settings(self) -> dict[str, dict[str, object]]:
        """The rig file settings of each module (``base``, ``heading``, ``tilt``,
        ``length_zero``; ``exit`` stays)."""
        out: dict[str, dict[str, object]] = {}
        for m in self.modules.values():
            out[m.id] = {
                "base": [round(v, 5) for v in m.base],
                "heading": f"{math.degrees(m.heading):.4f} deg",
                "tilt": [f"{math.degrees(m.tilt[0]):.4f} deg",
                         f"{math.degrees(m.tilt[1]):.4f} deg"],
                "length_zero": f"{m.length_zero * 1000.0:.2f} mm"}
        return out


def condition_of(information: np.ndarray, n_modules: int) -> float:
    """The condition number of the information on the modules' unknowns, each in units of its
    prior (a metre of base and a radian of heading are not alike): large when some
    combination of unknowns is barely seen, infinite when one is not seen at all."""
    units = np.tile(PRIORS, n_modules)
    eig = np.linalg.eigvalsh(information * np.outer(units, units))
    return float(eig[-1] / eig[0]) if eig[0] > 0.0 else math.inf


def _exp(w: np.ndarray) -> np.ndarray:
    """n x 3 x 3 rotations of n rotation vectors (Rodrigues)."""
    angle = np.linalg.norm(w, axis=1)
    safe = np.where(angle > 1e-12, angle, 1.0)
    k = w / safe[:, None]
    kx, ky, kz = k[:, 0], k[:, 1], k[:, 2]
    skew = np.zeros((len(w), 3, 3))
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 0] = -kz, ky, kz
    skew[:, 1, 2], skew[:, 2, 0], skew[:, 2, 1] = -kx, -ky, kx
    s, c = np.sin(angle)[:, None, None], (1.0 - np.cos(angle))[:, None, None]
    small = (angle <= 1e-12)[:, None, None]
    return np.where(small, np.eye(3), np.eye(3) + s * skew + c * skew @ skew)


class ReadingsProblem:
    """The least-squares problem of :func:`calibrate` over a set of readings."""

    def __init__(self, rig: Rig, modules: Sequence[str], poses: Sequence[PoseReadings],
                 rest: PoseReadings, statics: bool = True, cables: bool = False) -> None:
        self.rig = rig
        self.statics = statics
        self.cables = cables
        self.ids = list(modules)
        self.specs = [rig.module(m) for m in self.ids]
        index = {m: i for i, m in enumerate(self.ids)}
        self.n_modules, self.n_poses = len(self.ids), len(poses)
        rows = [(rest, -1)] + [(p, k) for k, p in enumerate(poses)]
        attachments = dict(zip(rig.module_ids, rig.attachments_from_com(), strict=True))
        obs: list[tuple[int, int, CableReading]] = []
        for pose, k in rows:
            obs.extend((index[m], k, r) for m, r in pose.readings.items() if m in index)
        self.module = np.array([o[0] for o in obs], dtype=int)
        self.pose = np.array([o[1] for o in obs], dtype=int)
        self.u = np.array([o[2].u for o in obs], dtype=float)
        self.length = np.array([o[2].length for o in obs], dtype=float)
        self.tension = np.array([o[2].tension for o in obs], dtype=float)
        self.weight = rig.payload.mass * GRAVITY
        self.wrench_sigma = np.array([FORCE_SIGMA] * 3 + [MOMENT_SIGMA] * 3)
        self.ea = np.array([self.specs[o[0]].cable_ea for o in obs])
        self.stretch = 1.0 + np.maximum(self.tension / self.ea, 0.0)
        self.start_mass = np.array([s.cable_mass for s in self.specs])
        self.hangs = cables or bool(np.any(self.start_mass > 0.0))
        tilt = np.array([o[2].tilt for o in obs], dtype=float)
        self.tilt = tilt
        self.exit = np.array([self.specs[i].exit for i in self.module], dtype=float)
        self.attachment = np.array([attachments[self.ids[i]] for i in self.module])
        self.rest_position = np.asarray(rest.position, dtype=float)
        self.rest_rotation = rpy_to_matrix(rest.rpy)
        self.sent_rotation = rpy_to_matrices(np.array([p.rpy for p in poses], dtype=float)) \
            if poses else np.zeros((0, 3, 3))
        self.start_base = np.array([s.base_position for s in self.specs], dtype=float)
        self.start_heading = np.array([s.heading for s in self.specs], dtype=float)
        self.start_tilt = np.array([s.tilt for s in self.specs], dtype=float)
        self.start_positions = np.array([p.position for p in poses], dtype=float).reshape(-1, 3)
        self.s_len = LENGTH_SIGMA
        # each reading's direction noise, from its module's encoders (n x 1)
        self.s_dir = np.array([direction_sigma(self.specs[o[0]].encoder_bits)
                               for o in obs]).reshape(-1, 1)
        self.n_obs = len(obs)
        # a pose's unknowns: the coordinates the payload moves in (a planar rig's stays in
        # its plane: its y and its turns about x and z are no unknowns)
        self.free = list(estimated_dof(rig.dof))

    @property
    def size(self) -> int:
        """The unknowns: the modules' (:data:`PER_MODULE` each), the poses' and, where they
        are estimated, the cables' masses per metre (last)."""
        return PER_MODULE * self.n_modules + len(self.free) * self.n_poses + \
            (self.n_modules if self.cables else 0)

    def x0(self) -> np.ndarray:
        """The unknowns at the rig file's values (the poses at those sent to)."""
        x = np.zeros(self.size)
        m = x[:PER_MODULE * self.n_modules].reshape(self.n_modules, PER_MODULE)
        m[:, :3], m[:, 3], m[:, 5:] = self.start_base, self.start_heading, self.start_tilt
        full = np.zeros((self.n_poses, 6))
        full[:, :3] = self.start_positions
        x[PER_MODULE * self.n_modules:self._cables_at] = full[:, self.free].ravel()
        if self.cables:
            x[self._cables_at:] = self.start_mass
        return x

    @property
    def _cables_at(self) -> int:
        return PER_MODULE * self.n_modules + len(self.free) * self.n_poses

    def masses(self, x: np.ndarray) -> np.ndarray:
        """Each module's cable mass per metre (kg/m): estimated, or its rig file's."""
        return x[self._cables_at:] if self.cables else self.start_mass

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, ...]:
        m = x[:PER_MODULE * self.n_modules].reshape(self.n_modules, PER_MODULE)
        base = m[:, :3]
        full = np.zeros((self.n_poses, 6))
        full[:, :3] = self.start_positions
        full[:, self.free] = x[PER_MODULE * self.n_modules:self._cables_at].reshape(
            self.n_poses, len(self.free))
        return base, m[:, 3], m[:, 4], m[:, 5:], full[:, :3], full[:, 3:]

    @property
    def n_data(self) -> int:
        """The readings' residuals: a length, a direction (3) and a tilt (2) each, and (with
        ``statics``) each still pose's balance of forces on the payload (its free
        coordinates)."""
        return 6 * self.n_obs + (len(self.free) * self.n_poses if self.statics else 0)

    def residuals(self, x: np.ndarray) -> np.ndarray:
        base, heading, zero, tilt, positions, turns = self.unpack(x)
        i, k = self.module, self.pose
        r_base = base_rotations(heading[i], tilt[i])
        exits = exit_point(base[i], r_base, self.exit)
        moved = k >= 0
        kk = np.where(moved, k, 0)
        if self.n_poses:
            r_pose = np.einsum("nij,njk->nik", _exp(turns[kk]), self.sent_rotation[kk])
            p_pose = positions[kk]
        else:
            r_pose = np.zeros((len(k), 3, 3))
            p_pose = np.zeros((len(k), 3))
        r_pose = np.where(moved[:, None, None], r_pose, self.rest_rotation)
        p_pose = np.where(moved[:, None], p_pose, self.rest_position)
        attach = p_pose + np.einsum("nij,nj->ni", r_pose, self.attachment)
        d = exits - attach
        dist = np.linalg.norm(d, axis=1)
        u_pred = np.einsum("nji,nj->ni", r_base, d / dist[:, None])  # R' d / |d|
        if self.hangs:  # the chord each reading means (schemas.catenary), in its base's frame
            weight = GRAVITY * self.masses(x)[i]
            unstretched = self.length / self.stretch + zero[i]
            tangent = np.einsum("nij,nj->ni", r_base, self.u)
            chord = catenary.hang(tangent, np.maximum(self.tension, LEAST_TENSION), unstretched,
                                  weight, self.ea)
            size = np.linalg.norm(chord, axis=1)
            seen = np.einsum("nji,nj->ni", r_base, chord / size[:, None])
            r_len = (dist - size) / self.s_len
            # the pull at the attachment: the geometric chord turned by the sag the reading
            # shows, less the cable's weight
            pull = self.tension[:, None] * (d / dist[:, None] + tangent
                                            - chord / size[:, None])
            pull[:, 2] -= weight * unstretched
        else:
            seen = self.u
            r_len = (dist - (self.length + zero[i] * self.stretch)) / self.s_len
            pull = (self.tension / dist)[:, None] * d
        r_dir = (u_pred - seen) / self.s_dir
        r_tilt = (tilt[i] - self.tilt) / TILT_SIGMA
        # a still payload: its cables' pull and moment about its COM balance its weight
        wrench = np.zeros((self.n_poses, 6))
        np.add.at(wrench, kk[moved], np.hstack([pull, np.cross(attach - p_pose, pull)])[moved])
        wrench[:, 2] -= self.weight
        r_statics = (wrench / self.wrench_sigma)[:, self.free] if self.statics \
            else np.zeros((0,))
        prior = [((base - self.start_base) / PRIOR_BASE).ravel(),
                 (heading - self.start_heading) / PRIOR_HEADING, zero / PRIOR_ZERO,
                 ((tilt - self.start_tilt) / PRIOR_TILT).ravel(),
                 (self.masses(x) - self.start_mass) / PRIOR_CABLE if self.cables
                 else np.zeros(0)]
        return np.concatenate([r_len, r_dir.ravel(), r_tilt.ravel(), r_statics.ravel(),
                               *prior])


def calibrate(rig: Rig, rest: PoseReadings, poses: Sequence[PoseReadings],
              modules: Sequence[str] | None = None, statics: bool = True,
              cables: bool = False) -> Calibration:
    """Every module's base position and heading and its length zero from its readings at rest
    (``rest``: the world frame's pose) and at ``poses`` (see the module's docstring).
    By hand (``statics`` False: a person's hand carries part of the weight, so a still pose's
    cables need not balance it), the balance is left out, and with it what tells a 6-DoF
    rig's turn about the vertical from its poses' (see docs/design.md, "By hand").
    ``cables``: each cable's mass per metre is estimated too (issue 32): it tells in the
    balance of a still pose (the cables' weight at their attachments) and in the turn of
    each cable's end off its chord, both more for a long, lightly loaded cable."""
    ids = list(modules or rig.module_ids)
    seen = set(rest.readings)
    for p in poses:
        seen |= set(p.readings)
    missing = [m for m in ids if m not in seen]
    if missing:
        raise ValueError(f"no readings of module(s) {', '.join(missing)}")
    problem = ReadingsProblem(rig, ids, poses, rest, statics, cables)
    started = time.process_time()
    result = least_squares(problem.residuals, problem.x0(), method="lm", x_scale="jac",
                           xtol=1e-10, ftol=1e-10, max_nfev=100 * problem.size)
    solve_s = time.process_time() - started
    jac = result.jac.toarray() if hasattr(result.jac, "toarray") else np.asarray(result.jac)
    info = jac.T @ jac
    n_data = problem.n_data
    dof = max(n_data - problem.size, 1)
    data = result.fun[:n_data]
    scale = max(float(data @ data) / dof, 1.0)
    cov = np.linalg.pinv(info) * scale
    base, heading, zero, tilt, _, _ = problem.unpack(result.x)
    deviation = np.sqrt(np.maximum(np.diag(cov), 0.0))
    sigma = deviation[:PER_MODULE * problem.n_modules].reshape(-1, PER_MODULE)
    masses = problem.masses(result.x)
    mass_sigma = deviation[problem._cables_at:] if cables else None
    # the condition of what the readings alone say of the modules (the poses taken out)
    m = PER_MODULE * problem.n_modules
    data_jac = jac[:n_data]
    full = data_jac.T @ data_jac
    a, b, c = full[:m, :m], full[:m, m:], full[m:, m:]
    condition = condition_of(a - b @ np.linalg.solve(c + 1e-9 * np.eye(c.shape[0]), b.T)
                           if c.size else a, problem.n_modules)
    n = problem.n_obs
    out: dict[str, ModuleEstimate] = {}
    for i, module_id in enumerate(ids):
        mine = problem.module == i
        lengths = data[:n][mine] * problem.s_len
        directions = (data[n:4 * n].reshape(-1, 3) * problem.s_dir)[mine]
        out[module_id] = ModuleEstimate(
            module_id, tuple(float(v) for v in base[i]), float(heading[i]),  # type: ignore[arg-type]
            rig.module(module_id).length_zero + float(zero[i]),
            (float(tilt[i, 0]), float(tilt[i, 1])),
            tuple(float(3.0 * v) for v in sigma[i, :3]),  # type: ignore[arg-type]
            float(3.0 * sigma[i, 3]), float(3.0 * sigma[i, 4]),
            float(np.sqrt(np.mean(lengths**2))) if lengths.size else math.nan,
            float(np.sqrt(np.mean(np.sum(directions**2, axis=1)))) if directions.size
            else math.nan,
            float(masses[i]) if cables else None,
            float(3.0 * mass_sigma[i]) if mass_sigma is not None else None)
    return Calibration(out, len(poses), condition, math.sqrt(scale), solve_s, result.nfev)
