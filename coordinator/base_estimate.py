"""Where a moved module's base stands (issue 31), pure: its odometry the prior, its cable
against the payload's pose the measurement, by least squares with a bound."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from coordinator.calibration import DIRECTION_SIGMA, LENGTH_SIGMA
from coordinator.estimator import estimated_dof
from schemas.frames import base_rotation, exit_point, rotation_vector_to_matrix
from schemas.rig import Rig

PLANE_SIGMA = 0.001  # m: how far a planar rig's base may stand out of its plane (its lanes are
# laid in the plane to the mm: further out, its cables would pull the payload out of it)


@dataclass(frozen=True, slots=True)
class Pointing:
    """One averaged reading of a moved module with the payload held still: where its cable's
    attachment point stands (world, m: the payload's pose as the others estimate it, averaged
    with the pose, since the payload's free pitch swings), and the module's cable direction
    (in its base's frame) and length (m, its length zero applied)."""

    point: tuple[float, float, float]
    u: tuple[float, float, float]
    length: float


@dataclass(frozen=True, slots=True)
class BaseEstimate:
    """Where a moved base stands: its position (world, m) and heading (rad), each with its
    3-sigma bound (m, rad) from the readings and the odometry's prior (the position's in the
    rig's plane, on a planar rig: its base's y is nothing the rig controls or sees)."""

    base: tuple[float, float, float]
    heading: float
    base_3sigma: float
    heading_3sigma: float

    def tight(self, base_bound: float, heading_bound: float) -> bool:
        """Whether both bounds are within those given (the module may ramp back in)."""
        return self.base_3sigma <= base_bound and self.heading_3sigma <= heading_bound


def estimate_base(rig: Rig, module_id: str, tilt: tuple[float, float],
                  prior_base: Sequence[float], prior_heading: float, prior_sigma: float,
                  prior_heading_sigma: float, pointings: Sequence[Pointing]) -> BaseEstimate:
    """A moved module's base from its odometry (the prior: ``prior_base``, ``prior_heading``
    with one-sigma ``prior_sigma`` m and ``prior_heading_sigma`` rad) and its cable against
    the payload's pose at each of ``pointings``, by least squares (its exit point where its
    cable says, its heading where its direction encoders say; the length zero and the IMU's
    ``tilt`` are known). One still pose fixes the exit point only up to a turn about the
    payload: the heading needs a second pose (the payload moved a little), the odometry's,
    or a plane: a planar rig's bases stand in its plane (what makes it planar), so the base
    is held there (:data:`PLANE_SIGMA`) and its direction encoders' reading across the plane
    is the heading's.
    """
    spec = rig.module(module_id)
    prior = np.array([*np.asarray(prior_base, dtype=float), float(prior_heading)])
    sigmas = np.array([prior_sigma] * 3 + [prior_heading_sigma])
    q = np.array([p.point for p in pointings], dtype=float)
    u = np.array([p.u for p in pointings], dtype=float)
    lengths = np.array([p.length for p in pointings])
    across = [a for a in range(3) if a not in rig.dof]  # a planar rig's axis out of its plane
    plane = np.asarray(rig.control.hold_position, dtype=float)[across]

    def residuals(x: np.ndarray) -> np.ndarray:
        rotation = base_rotation(float(x[3]), tilt)
        d = exit_point(x[:3], rotation, spec.exit) - q
        dist = np.linalg.norm(d, axis=1)
        r_len = (dist - lengths) / LENGTH_SIGMA
        r_dir = ((d / dist[:, None]) @ rotation - u) / DIRECTION_SIGMA  # R' d / |d|
        r_plane = (x[across] - plane) / PLANE_SIGMA
        return np.concatenate([r_len, r_dir.ravel(), r_plane, (x - prior) / sigmas])

    found = least_squares(residuals, prior, method="lm", xtol=1e-12, ftol=1e-12)
    jac = found.jac
    cov = np.linalg.pinv(jac.T @ jac)
    n = len(pointings)
    rows = 4 * n + len(across)
    data = found.fun[:rows]
    scale = max(float(data @ data) / max(rows - 4, 1), 1.0)
    sigma = np.sqrt(np.maximum(np.diag(cov) * scale, 0.0))
    x = found.x
    axes = [a for a in range(3) if a in rig.dof] or [0, 1, 2]  # a planar rig's plane only
    return BaseEstimate((float(x[0]), float(x[1]), float(x[2])),
                        float(math.remainder(x[3], math.tau)),
                        3.0 * float(np.linalg.norm(sigma[axes])), 3.0 * float(sigma[3]))


@dataclass(frozen=True, slots=True)
class Reading:
    """One module's cable, averaged with the payload held still: its direction (in its
    base's frame) and length (m, its length zero applied)."""

    u: tuple[float, float, float]
    length: float


def estimate_bases(rig: Rig, readings: Mapping[str, Reading],
                   tilts: Mapping[str, tuple[float, float]],
                   known: Mapping[str, tuple[np.ndarray, float]],
                   priors: Mapping[str, tuple[np.ndarray, float, np.ndarray, float]],
                   position: np.ndarray, rotation: np.ndarray) -> dict[str, BaseEstimate]:
    """The bases of modules that moved while they carried (a glide), found together with the
    payload's pose from every module's cable: ``known`` bases (module: base, heading) stand
    where the coordinator has them; each of ``priors`` (module: its odometry's base, heading,
    and their one-sigma, m per axis and rad) is found, on a planar rig held in its plane
    (:data:`PLANE_SIGMA`); the payload's pose (its estimated dofs, from ``position`` and
    ``rotation``) with them. Returns each found base with its 3-sigma bound."""
    free = list(estimated_dof(rig.dof))
    moves = [a for a in free if a < 3]
    turns = [a - 3 for a in free if a >= 3]
    ids = [m for m in rig.module_ids if m in readings]
    found_ids = [m for m in ids if m in priors]
    specs = {m: rig.module(m) for m in ids}
    attachments = dict(zip(rig.module_ids, rig.attachments_from_com(), strict=True))
    across = [a for a in range(3) if a not in rig.dof]
    plane = np.asarray(rig.control.hold_position, dtype=float)[across]
    n_pose = len(moves) + len(turns)
    x0 = np.concatenate([position[moves], np.zeros(len(turns))] +
                        [np.array([*priors[m][0], priors[m][1]]) for m in found_ids])
    sigmas = np.concatenate([[*priors[m][2], priors[m][3]] for m in found_ids]) \
        if found_ids else np.zeros(0)

    def pose(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = position.copy()
        p[moves] = x[:len(moves)]
        turn = np.zeros(3)
        turn[turns] = x[len(moves):n_pose]
        return p, rotation_vector_to_matrix(turn) @ rotation

    def residuals(x: np.ndarray) -> np.ndarray:
        p, R = pose(x)
        out = []
        for m in ids:
            if m in priors:
                k = n_pose + 4 * found_ids.index(m)
                base, heading = x[k:k + 3], float(x[k + 3])
                out.append((base[across] - plane) / PLANE_SIGMA)
            else:
                base, heading = known[m]
            r = base_rotation(heading, tilts[m])
            d = exit_point(base, r, specs[m].exit) - (p + R @ attachments[m])
            dist = float(np.linalg.norm(d))
            out.append(np.array([(dist - readings[m].length) / LENGTH_SIGMA]))
            out.append((r.T @ d / dist - np.asarray(readings[m].u)) / DIRECTION_SIGMA)
        out.append((x[n_pose:] - x0[n_pose:]) / sigmas)
        return np.concatenate(out)

    found = least_squares(residuals, x0, method="lm", xtol=1e-12, ftol=1e-12)
    cov = np.linalg.pinv(found.jac.T @ found.jac)
    sigma = np.sqrt(np.maximum(np.diag(cov), 0.0))
    axes = [a for a in range(3) if a in rig.dof] or [0, 1, 2]
    out = {}
    for j, m in enumerate(found_ids):
        k = n_pose + 4 * j
        x = found.x
        out[m] = BaseEstimate((float(x[k]), float(x[k + 1]), float(x[k + 2])),
                              float(math.remainder(x[k + 3], math.tau)),
                              3.0 * float(np.linalg.norm(sigma[k:k + 3][axes])),
                              3.0 * float(sigma[k + 3]))
    return out
