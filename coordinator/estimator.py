"""The payload pose from the modules' cables (forward kinematics by least squares): pure.

Each module measures its cable's length ``L_i`` (drum encoder) and its direction ``u_i``
(yaw/pitch encoders), so the attachment point sits near ``q_i = a_i - L_i u_i``. The pose
``(p, R)`` minimises, over the controlled degrees of freedom,

    sum_i  (|a_i - p - R b_i| - L_i)^2 / s_L^2  +  |p + R b_i - q_i|^2 / s_q^2

by a few Gauss-Newton steps from the last estimate: lengths are precise, directions (12-bit
encoders) make the problem well posed when lengths alone are not.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from schemas.frames import cross, rotation_vector_to_matrix

LENGTH_SIGMA = 0.002  # m, drum encoder plus cable stretch
POINT_SIGMA = 0.01  # m, a 12-bit direction over a few metres
DAMPING = 1e-3  # Levenberg damping of the normal equations (their scale is 1 / sigma^2 ~ 1e4)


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
        tr(L'L) I - L'L]]`` (a few small numpy operations per iteration, not one per cable).
        """
        n = len(lengths)
        if n == 0:
            return self.position, self.rotation
        previous_p, previous_r = self.position, self.rotation
        targets = anchors - lengths[:, None] * units
        p, rot = self.position, self.rotation
        free = self.free
        wl, wq = 1.0 / LENGTH_SIGMA**2, 1.0 / POINT_SIGMA**2
        turns = free.max() > 2
        for _ in range(self.iterations):
            levers = attachments @ rot.T
            points = levers + p
            spans = anchors - points
            dist = np.sqrt(np.einsum("ij,ij->i", spans, spans))
            dirs = spans / dist[:, None]
            rows = np.hstack([dirs, cross(levers, dirs)])  # minus the length rows
            normal = (rows.T @ rows) * wl
            errors = points - targets
            (l00, l01, l02), (l10, l11, l12), (l20, l21, l22) = (levers.T @ levers).tolist()
            sx, sy, sz = levers.sum(axis=0).tolist()
            tr = l00 + l11 + l22
            normal += wq * np.array([
                [n, 0.0, 0.0, 0.0, sz, -sy],
                [0.0, n, 0.0, -sz, 0.0, sx],
                [0.0, 0.0, n, sy, -sx, 0.0],
                [0.0, -sz, sy, tr - l00, -l01, -l02],
                [sz, 0.0, -sx, -l10, tr - l11, -l12],
                [-sy, sx, 0.0, -l20, -l21, tr - l22],
            ])
            ex, ey, ez = errors.sum(axis=0).tolist()
            m = (levers.T @ errors).tolist()  # sum of l x e is its antisymmetric part
            gradient = wq * np.array([ex, ey, ez, m[1][2] - m[2][1], m[2][0] - m[0][2],
                                      m[0][1] - m[1][0]])
            gradient -= wl * (rows.T @ (dist - lengths))
            # a little damping for what the cables cannot see (a payload hung on one cable)
            reduced = normal[np.ix_(free, free)]
            reduced.flat[:: len(free) + 1] += DAMPING
            step = np.linalg.solve(reduced, -gradient[free])
            delta = np.zeros(6)
            delta[free] = step
            p = p + delta[:3]
            if turns:
                rot = rotation_vector_to_matrix(delta[3:]) @ rot
            if float(step @ step) < 1e-8:  # 0.1 mm: warm at 500 Hz, one step is enough
                break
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

    def set_measured(self, position: Sequence[float], rotation: np.ndarray,
                     velocity: Sequence[float], angular_velocity: Sequence[float],
                     t: float) -> None:
        """Take a pose from motion capture instead of the cables."""
        self.position = np.asarray(position, dtype=float).copy()
        self.rotation = np.asarray(rotation, dtype=float).copy()
        self.velocity = np.asarray(velocity, dtype=float).copy()
        self.angular_velocity = np.asarray(angular_velocity, dtype=float).copy()
        self._t = t
