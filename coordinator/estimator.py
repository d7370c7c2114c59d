"""The payload pose from the modules' cables (forward kinematics by least squares): pure.

Each module measures its cable's length ``L_i`` (drum encoder) and its direction ``u_i``
(yaw/pitch encoders), so the attachment point sits near ``q_i = a_i - L_i u_i``. The pose
``(p, R)`` minimises, over the controlled degrees of freedom,

    sum_i  (|a_i - p - R b_i| - L_i)^2 / s_L^2  +  |p + R b_i - q_i|^2 / s_q^2

by a few Gauss-Newton steps from the last estimate: lengths are precise, directions (12-bit
encoders) make the problem well posed when lengths alone are not.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from typing import Any, cast

import numpy as np

from schemas.frames import rotation_vector_to_matrix

LENGTH_SIGMA = 0.002  # m, drum encoder plus cable stretch
POINT_SIGMA = 0.01  # m, a 12-bit direction over a few metres
VECTOR_FROM = 24  # cables from which the steps run over arrays, not plain floats
DAMPING = 1e-3  # Levenberg damping of the normal equations (their scale is 1 / sigma^2 ~ 1e4)


def estimated_dof(dof: tuple[int, ...]) -> tuple[int, ...]:
    """The pose coordinates the estimator solves for: the controlled ones, plus the rotation
    in the plane of a planar x-z rig (uncontrolled, but the payload still turns in it)."""
    return tuple(sorted(set(dof) | {4})) if set(dof) == {0, 2} else dof


class PoseEstimator:
    """Forward kinematics by weighted least squares, warm-started from the last pose.

    ``dof`` are the controlled rows (0-2 position, 3-5 rotation); the others stay at the
    initial pose (the planar rig keeps y and its rotations about x and z).
    """

    def __init__(self, dof: Sequence[int], position: Sequence[float],
                 rotation: np.ndarray | None = None, iterations: int = 3) -> None:
        self.free = np.array(sorted(set(dof)), dtype=int)
        self.position = np.asarray(position, dtype=float).copy()
        self.rotation = np.eye(3) if rotation is None else np.asarray(rotation, float).copy()
        self.iterations = iterations
        self.velocity = np.zeros(3)
        self.angular_velocity = np.zeros(3)
        self._t: float | None = None

    def update(self, anchors: np.ndarray, attachments: np.ndarray, lengths: np.ndarray,
               units: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Refine the pose from n measured cables (n x 3 anchors, payload-frame attachments,
        lengths, unit vectors toward the anchors); returns ``(position, rotation)``.

        The normal equations are summed in closed form: a cable's length row is
        ``[-d, -(l x d)]`` (``d`` its direction, ``l`` its lever arm ``R b``), its point rows
        ``[I, -skew(l)]``, whose sum over the cables is ``[[n I, -skew(sum l)], [skew(sum l),
        tr(L'L) I - L'L]]``; only the rows of the free coordinates are solved for (in plain floats
        below :data:`VECTOR_FROM` cables, over arrays from it).
        """
        n = len(lengths)
        if n == 0:
            return self.position, self.rotation
        previous_p, previous_r = self.position, self.rotation
        free = self.free.tolist()
        turns = max(free) > 2
        if n >= VECTOR_FROM:
            p, rot = self._refine_arrays(anchors, attachments, lengths, units, free, turns)
        else:
            p, rot = self._refine_floats(anchors, attachments, lengths, units, free, turns)
        self.position, self.rotation = p, rot
        if self._t is not None and t > self._t:
            dt = t - self._t
            alpha = min(1.0, dt / 0.02)  # ~20 ms low-pass on the differentiated pose
            self.velocity = self.velocity + alpha * ((p - previous_p) / dt - self.velocity)
            if turns:
                spin = (rot @ previous_r.T).tolist()
                angle = np.array([spin[2][1] - spin[1][2], spin[0][2] - spin[2][0],
                                  spin[1][0] - spin[0][1]]) / 2.0
                self.angular_velocity = self.angular_velocity + \
                    alpha * (angle / dt - self.angular_velocity)
        self._t = t
        return p, rot

    def _refine_floats(self, anchors: np.ndarray, attachments: np.ndarray, lengths: np.ndarray,
                       units: np.ndarray, free: list[int], turns: bool
                       ) -> tuple[np.ndarray, np.ndarray]:
        """The Gauss-Newton steps in plain floats (a handful of cables: numpy's call overhead
        dominated this step)."""
        n = len(lengths)
        a_rows, b_rows = anchors.tolist(), attachments.tolist()
        lens, u_rows = lengths.tolist(), units.tolist()
        targets = [(a[0] - ln * u[0], a[1] - ln * u[1], a[2] - ln * u[2])
                   for a, ln, u in zip(a_rows, lens, u_rows, strict=True)]
        px, py, pz = self.position.tolist()
        rot = self.rotation.tolist()
        wl, wq = 1.0 / LENGTH_SIGMA**2, 1.0 / POINT_SIGMA**2
        sums = _sums_of(tuple(free))
        for _ in range(self.iterations):
            normal, gradient, (sx, sy, sz, ex, ey, ez), ll, le = sums(
                a_rows, b_rows, lens, targets, rot, px, py, pz, wl)
            tr = ll[0] + ll[4] + ll[8]
            points = (
                (n, 0.0, 0.0, 0.0, sz, -sy),
                (0.0, n, 0.0, -sz, 0.0, sx),
                (0.0, 0.0, n, sy, -sx, 0.0),
                (0.0, -sz, sy, tr - ll[0], -ll[1], -ll[2]),
                (sz, 0.0, -sx, -ll[3], tr - ll[4], -ll[5]),
                (-sy, sx, 0.0, -ll[6], -ll[7], tr - ll[8]),
            )
            # the point rows' gradient: sum of e, and sum of l x e (the antisymmetric part)
            point_gradient = (ex, ey, ez, le[5] - le[7], le[6] - le[2], le[1] - le[3])
            reduced = [[normal[min(j, k)][max(j, k)] + wq * points[j][k]
                        + (DAMPING if j == k else 0.0) for k in free] for j in free]
            rhs = [-(gradient[j] + wq * point_gradient[j]) for j in free]
            step = _solve(reduced, rhs)
            delta = [0.0] * 6
            for j, value in zip(free, step, strict=True):
                delta[j] = value
            px, py, pz = px + delta[0], py + delta[1], pz + delta[2]
            if turns:
                rot = (rotation_vector_to_matrix(delta[3:]) @ np.array(rot)).tolist()
            if sum(v * v for v in step) < 1e-8:  # 0.1 mm: warm at 500 Hz, one step is enough
                break
        return np.array([px, py, pz]), np.array(rot)

    def _refine_arrays(self, anchors: np.ndarray, attachments: np.ndarray,
                       lengths: np.ndarray, units: np.ndarray, free: list[int], turns: bool
                       ) -> tuple[np.ndarray, np.ndarray]:
        """The same steps over arrays (many cables: its cost barely grows with them)."""
        targets = anchors - lengths[:, None] * units
        p, rot = self.position.copy(), self.rotation.copy()
        wl, wq = 1.0 / LENGTH_SIGMA**2, 1.0 / POINT_SIGMA**2
        n = len(lengths)
        idx = np.asarray(free)
        everything = len(free) == 6
        points = np.zeros((6, 6))
        points[:3, :3] = n * np.eye(3)
        for _ in range(self.iterations):
            levers = attachments @ rot.T
            q = levers + p
            d = anchors - q
            dist = np.sqrt(np.einsum("ij,ij->i", d, d))
            d /= dist[:, None]
            rows = np.concatenate([d, np.cross(levers, d)], axis=1)
            gradient = rows.T @ (-wl * (dist - lengths))
            normal = (wl * rows.T) @ rows
            sx, sy, sz = levers.sum(axis=0).tolist()
            ll = levers.T @ levers
            f = q - targets
            le = (levers.T @ f).tolist()  # sum of l f'
            sk = np.array([[0.0, -sz, sy], [sz, 0.0, -sx], [-sy, sx, 0.0]])
            points[:3, 3:], points[3:, :3] = -sk, sk
            points[3:, 3:] = np.trace(ll) * np.eye(3) - ll
            f_sum = f.sum(axis=0).tolist()
            point_gradient = np.array([*f_sum, le[1][2] - le[2][1], le[2][0] - le[0][2],
                                       le[0][1] - le[1][0]])
            full = normal + wq * points
            rhs = -(gradient + wq * point_gradient)
            if not everything:
                full, rhs = full[np.ix_(idx, idx)], rhs[idx]
            full[np.diag_indices_from(full)] += DAMPING
            step = np.linalg.solve(full, rhs)
            delta = np.zeros(6)
            delta[idx] = step
            p = p + delta[:3]
            if turns:
                rot = rotation_vector_to_matrix(delta[3:]) @ rot
            if float(step @ step) < 1e-8:
                break
        return p, rot

    def set_measured(self, position: Sequence[float], rotation: np.ndarray,
                     velocity: Sequence[float], angular_velocity: Sequence[float],
                     t: float) -> None:
        """Take a pose from motion capture instead of the cables."""
        self.position = np.asarray(position, dtype=float).copy()
        self.rotation = np.asarray(rotation, dtype=float).copy()
        self.velocity = np.asarray(velocity, dtype=float).copy()
        self.angular_velocity = np.asarray(angular_velocity, dtype=float).copy()
        self._t = t


Sums = tuple[list[list[float]], list[float], tuple[float, ...], list[float], list[float]]


@functools.cache
def _sums_of(free: tuple[int, ...]) -> Callable[..., Sums]:
    """The sums one Gauss-Newton step over plain floats needs, for the free coordinates
    ``free``, as straight-line code made once per ``free`` (a loop over the free pairs per
    cable was most of the estimator's time): over the cables, the length rows' normal
    matrix (its upper triangle over ``free``) and gradient, the sums of the lever arms
    ``l`` and the point errors ``e``, and of ``l l'`` and ``l e'``. Each sum is taken in the
    cables' order, product by product, as the loop did."""
    pairs = [(j, k) for pos, j in enumerate(free) for k in free[pos:]]
    body = [f"        w{j} = wl * r{j}" for j in free]
    body += [f"        g{j} -= r{j} * residual" for j in free]
    body += [f"        n{j}{k} += w{j} * r{k}" for j, k in pairs]
    body += ["        sx, sy, sz = sx + lx, sy + ly, sz + lz",
             "        fx, fy, fz = qx - tx, qy - ty, qz - tz",
             "        ex, ey, ez = ex + fx, ey + fy, ez + fz"]
    axes = "xyz"
    for i in range(3):
        body += [f"        ll{i}{k} += l{axes[i]} * l{axes[k]}" for k in range(3)]
        body += [f"        le{i}{k} += l{axes[i]} * f{axes[k]}" for k in range(3)]
    zeros = [f"g{j}" for j in free] + [f"n{j}{k}" for j, k in pairs] + \
        [f"{m}{i}{k}" for m in ("ll", "le") for i in range(3) for k in range(3)]
    normal = ", ".join(f"({j}, {k}, n{j}{k})" for j, k in pairs)
    source = "\n".join([
        "def sums(a_rows, b_rows, lens, targets, rot, px, py, pz, wl):",
        "    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = rot",
        f"    {' = '.join(zeros)} = 0.0",
        "    sx = sy = sz = ex = ey = ez = 0.0",
        "    for (ax, ay, az), (bx, by, bz), ln, (tx, ty, tz) in zip(",
        "            a_rows, b_rows, lens, targets, strict=True):",
        "        lx = r00 * bx + r01 * by + r02 * bz",
        "        ly = r10 * bx + r11 * by + r12 * bz",
        "        lz = r20 * bx + r21 * by + r22 * bz",
        "        qx, qy, qz = lx + px, ly + py, lz + pz",
        "        dx, dy, dz = ax - qx, ay - qy, az - qz",
        "        dist = sqrt(dx * dx + dy * dy + dz * dz)",
        "        r0, r1, r2 = dx / dist, dy / dist, dz / dist",
        "        r3, r4, r5 = ly * r2 - lz * r1, lz * r0 - lx * r2, lx * r1 - ly * r0",
        "        residual = wl * (dist - ln)",
        *body,
        "    normal = [[0.0] * 6 for _ in range(6)]",
        f"    for j, k, v in ({normal},):",
        "        normal[j][k] = v",
        "    gradient = [0.0] * 6",
        *[f"    gradient[{j}] = g{j}" for j in free],
        "    return (normal, gradient, (sx, sy, sz, ex, ey, ez),",
        "            [" + ", ".join(f"ll{i}{k}" for i in range(3) for k in range(3)) + "],",
        "            [" + ", ".join(f"le{i}{k}" for i in range(3) for k in range(3)) + "])",
    ])
    env: dict[str, Any] = {"sqrt": math.sqrt}
    exec(compile(source, f"<estimator sums {free}>", "exec"), env)
    return cast(Callable[..., Sums], env["sums"])


def _solve(a: list[list[float]], b: list[float]) -> list[float]:
    """``x`` with ``a x = b`` for a small symmetric positive definite ``a`` (Gaussian
    elimination with partial pivoting; ``a`` and ``b`` are consumed)."""
    k = len(b)
    for col in range(k):
        pivot = max(range(col, k), key=lambda r: abs(a[r][col]))
        if pivot != col:
            a[col], a[pivot] = a[pivot], a[col]
            b[col], b[pivot] = b[pivot], b[col]
        head = a[col]
        inv = 1.0 / head[col]
        for r in range(col + 1, k):
            row = a[r]
            f = row[col] * inv
            if f:
                for c in range(col, k):
                    row[c] -= f * head[c]
                b[r] -= f * b[col]
    x = [0.0] * k
    for r in range(k - 1, -1, -1):
        row = a[r]
        x[r] = (b[r] - sum(row[c] * x[c] for c in range(r + 1, k))) / row[r]
    return x
