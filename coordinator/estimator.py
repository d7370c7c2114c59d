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

from schemas.frames import rotation_vector_to_matrix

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
        lengths, unit vectors toward the anchors); returns ``(position, rotation)``."""
        n = len(lengths)
        if n == 0:
            return self.position, self.rotation
        previous_p, previous_r = self.position.copy(), self.rotation.copy()
        targets = anchors - lengths[:, None] * units
        p, rot = self.position.copy(), self.rotation.copy()
        blocks = np.zeros((n, 3, 6))
        blocks[:, :, :3] = np.eye(3)
        for _ in range(self.iterations):
            levers = attachments @ rot.T
            points = p + levers
            spans = anchors - points
            dist = np.sqrt(np.einsum("ij,ij->i", spans, spans))
            dirs = spans / np.maximum(dist, 1e-9)[:, None]
            # d(point)/d[dp, dphi] = [I, -skew(lever)];  d(dist)/d[dp, dphi] = [-u, -(lever x u)]
            x, y, z = levers[:, 0], levers[:, 1], levers[:, 2]
            blocks[:, 0, 4], blocks[:, 0, 5] = z, -y
            blocks[:, 1, 3], blocks[:, 1, 5] = -z, x
            blocks[:, 2, 3], blocks[:, 2, 4] = y, -x
            turn = np.empty_like(dirs)  # lever x u
            turn[:, 0] = y * dirs[:, 2] - z * dirs[:, 1]
            turn[:, 1] = z * dirs[:, 0] - x * dirs[:, 2]
            turn[:, 2] = x * dirs[:, 1] - y * dirs[:, 0]
            rows = np.vstack([np.hstack([-dirs, -turn]) / LENGTH_SIGMA,
                              blocks.reshape(3 * n, 6) / POINT_SIGMA])[:, self.free]
            resid = np.concatenate([(dist - lengths) / LENGTH_SIGMA,
                                    (points - targets).reshape(-1) / POINT_SIGMA])
            # normal equations, with a little damping for what the cables cannot see (the turn
            # of a payload hung on one cable)
            normal = rows.T @ rows
            normal[np.diag_indices_from(normal)] += DAMPING
            step = np.linalg.solve(normal, -(rows.T @ resid))
            delta = np.zeros(6)
            delta[self.free] = step
            p = p + delta[:3]
            if self.free.max() > 2:
                rot = rotation_vector_to_matrix(delta[3:]) @ rot
            if np.linalg.norm(step) < 1e-4:  # 0.1 mm: warm at 500 Hz, one step is enough
                break
        self.position, self.rotation = p, rot
        if self._t is not None and t > self._t:
            dt = t - self._t
            alpha = min(1.0, dt / 0.02)  # ~20 ms low-pass on the differentiated pose
            self.velocity += alpha * ((p - previous_p) / dt - self.velocity)
            spin = rot @ previous_r.T
            angle = np.array([spin[2, 1] - spin[1, 2], spin[0, 2] - spin[2, 0],
                              spin[1, 0] - spin[0, 1]]) / 2.0
            self.angular_velocity += alpha * (angle / dt - self.angular_velocity)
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
