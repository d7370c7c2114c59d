"""Wrench sources: gravity compensation plus the Cartesian pose PID, and the lift trajectory.

Pure: no I/O. The pose PID turns the pose error into ``Wdes`` around the tension QP, the outer
of the paper's three nested loops.
"""

from __future__ import annotations

import math

import numpy as np

from schemas.frames import Vector, matrix_to_rotation_vector
from schemas.rig import Rig


class Trajectory:
    """A target that moves in a straight line toward its goal at ``speed`` (m/s) and stays
    there: lifting the payload to its hold pose, or moving it on an operator's command."""

    def __init__(self, start: Vector, goal: Vector, speed: float,
                 t0: float) -> None:
        self.start = np.asarray(start, dtype=float).copy()
        self.goal = np.asarray(goal, dtype=float).copy()
        self.speed = speed
        self.t0 = t0
        self.duration = float(np.linalg.norm(self.goal - self.start)) / speed

    def at(self, t: float) -> np.ndarray:
        """The target position at time ``t``."""
        if self.duration <= 0.0:
            return self.goal.copy()
        f = min(max((t - self.t0) / self.duration, 0.0), 1.0)
        return self.start + f * (self.goal - self.start)

    def done(self, t: float) -> bool:
        """True once the target has reached its goal."""
        return t - self.t0 >= self.duration


class PosePID:
    """``Wdes = -m g + Kp e + Ki integral(e) - Kd v`` on the controlled rows (others zero).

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
               angular_velocity: np.ndarray, dt: float, integrate: bool = True) -> np.ndarray:
        """The desired wrench (6, world frame, about the COM) for one cycle; ``integrate``
        False holds the integral (while the target moves: no wind-up, no overshoot)."""
        error = np.concatenate([target_position - position,
                                matrix_to_rotation_vector(target_rotation @ rotation.T)])
        rate = np.concatenate([velocity, angular_velocity])
        self.error = np.where(self.mask, error, 0.0)
        if integrate and math.isfinite(dt) and dt > 0.0:
            self.integral = np.clip(self.integral + self.ki * self.error * min(dt, 0.05),
                                    -self.limit, self.limit)
        w = self.gravity + self.kp * self.error + self.integral - self.kd * rate
        return np.where(self.mask, w, 0.0)
