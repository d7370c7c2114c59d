"""The Cartesian pose PID: gravity compensation plus the error to the wrench source's
reference, as ``Wdes`` for the tension QP (the outer of the paper's three nested loops).

Pure: no I/O. The references come from :mod:`coordinator.sources`.
"""

from __future__ import annotations

import math

import numpy as np

from schemas.frames import matrix_to_rotation_vector
from schemas.rig import Rig


class PosePID:
    """``Wdes = -m g + Kp e + Ki integral(e) + Kd (v_ref - v)`` on the controlled rows (others
    zero).

    ``e`` is the position error and the rotation vector of ``R_target R'``; the integral is
    clamped to ``integral_limit`` (N, N m) per row.
    """

    def __init__(self, rig: Rig) -> None:
        c = rig.control
        self.gravity = rig.payload.gravity_wrench()
        self.kp = np.asarray(c.pose_kp, dtype=float)
        self.ki = np.asarray(c.pose_ki, dtype=float)
        self.kd = np.asarray(c.pose_kd, dtype=float)
        self.limit = c.pose_integral_limit
        self.mask = np.zeros(6, dtype=bool)
        self.mask[list(rig.dof)] = True
        self.integral = np.zeros(6)
        self.error = np.zeros(6)

    def reset(self) -> None:
        """Forget the integral (a new coordinator, or after SAFE)."""
        self.integral[:] = 0.0

    def wrench(self, target_position: np.ndarray, target_rotation: np.ndarray,
               position: np.ndarray, rotation: np.ndarray, velocity: np.ndarray,
               angular_velocity: np.ndarray, dt: float, integrate: bool = True,
               target_velocity: np.ndarray | None = None,
               target_angular_velocity: np.ndarray | None = None) -> np.ndarray:
        """The desired wrench (6, world frame, about the COM) for one cycle; ``integrate``
        False holds the integral (while the target moves: no wind-up, no overshoot). The
        target's velocity is fed forward: a moving target is tracked without lag."""
        error = np.concatenate([target_position - position,
                                matrix_to_rotation_vector(target_rotation @ rotation.T)])
        rate = np.concatenate([velocity, angular_velocity])
        if target_velocity is not None:
            rate[:3] -= target_velocity
        if target_angular_velocity is not None:
            rate[3:] -= target_angular_velocity
        self.error = np.where(self.mask, error, 0.0)
        if integrate and math.isfinite(dt) and dt > 0.0:
            self.integral = np.clip(self.integral + self.ki * self.error * min(dt, 0.05),
                                    -self.limit, self.limit)
        w = self.gravity + self.kp * self.error + self.integral - self.kd * rate
        return np.where(self.mask, w, 0.0)
