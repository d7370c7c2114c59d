"""Reference motions for the Cartesian PID: pure, no I/O.

A :class:`Reference` is where the payload should be now and how fast it should move there.
:class:`Profile` is one straight move between two poses, from rest to rest, with a trapezoidal
speed profile under speed and acceleration limits (position and rotation share one time
scaling, so the payload turns while it travels and both arrive together).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schemas.frames import matrix_to_rotation_vector, rotation_vector_to_matrix
from schemas.profiles import ramp_fraction, trapezoid, trapezoid_time


@dataclass(frozen=True, slots=True)
class Limits:
    """Speed and acceleration limits of a reference (m/s, m/s^2, rad/s, rad/s^2)."""

    speed: float
    acceleration: float
    angular_speed: float
    angular_acceleration: float

    def with_speed(self, speed: float | None) -> Limits:
        """These limits with a lower top speed (an operator's ``speed`` argument); the
        angular speed scales with it."""
        if speed is None or speed >= self.speed:
            return self
        return Limits(speed, self.acceleration, self.angular_speed * speed / self.speed,
                      self.angular_acceleration)


@dataclass(frozen=True, slots=True)
class Reference:
    """The pose the payload should have now, and its velocity (world frame)."""

    position: np.ndarray
    rotation: np.ndarray
    velocity: np.ndarray
    angular_velocity: np.ndarray

    @staticmethod
    def at_rest(position: np.ndarray, rotation: np.ndarray) -> Reference:
        """A reference that does not move."""
        return Reference(np.array(position, dtype=float), np.array(rotation, dtype=float),
                         np.zeros(3), np.zeros(3))


class Profile:
    """A straight move from ``(start, start_rotation)`` to ``(goal, goal_rotation)`` that
    starts at ``t0`` from rest and ends at rest, under ``limits``."""

    def __init__(self, start: np.ndarray, start_rotation: np.ndarray, goal: np.ndarray,
                 goal_rotation: np.ndarray, limits: Limits, t0: float) -> None:
        self.start = np.asarray(start, dtype=float).copy()
        self.goal = np.asarray(goal, dtype=float).copy()
        self.start_rotation = np.asarray(start_rotation, dtype=float).copy()
        self.goal_rotation = np.asarray(goal_rotation, dtype=float).copy()
        self.t0 = t0
        self._delta = self.goal - self.start
        self._turn = matrix_to_rotation_vector(self.goal_rotation @ self.start_rotation.T)
        distance = float(np.linalg.norm(self._delta))
        angle = float(np.linalg.norm(self._turn))
        linear = trapezoid_time(distance, limits.speed, limits.acceleration)
        angular = trapezoid_time(angle, limits.angular_speed, limits.angular_acceleration)
        self.duration = max(linear, angular)
        # the slower of the two sets the shape; the other follows the same time scaling
        speed, accel, length = ((limits.speed, limits.acceleration, distance)
                                if linear >= angular else
                                (limits.angular_speed, limits.angular_acceleration, angle))
        self._ramp = ramp_fraction(length, speed, accel) if self.duration > 0.0 else 0.0

    @property
    def end(self) -> float:
        """When the move is over."""
        return self.t0 + self.duration

    def at(self, t: float) -> Reference:
        """The reference at time ``t`` (before ``t0``: the start; after the end: the goal)."""
        s, rate = trapezoid(t - self.t0, self.duration, self._ramp)
        rotation = self.goal_rotation if s >= 1.0 else \
            rotation_vector_to_matrix(s * self._turn) @ self.start_rotation
        return Reference(self.start + s * self._delta, rotation, rate * self._delta,
                         rate * self._turn)


def blend(old: Reference, new: Reference, w: float) -> Reference:
    """``(1 - w) old + w new``: a smooth hand-over between two references (``w`` from 0 to 1;
    the rotation turns along the shortest arc from the old to the new)."""
    if w >= 1.0:
        return new
    turn = matrix_to_rotation_vector(new.rotation @ old.rotation.T)
    return Reference(old.position + w * (new.position - old.position),
                     rotation_vector_to_matrix(w * turn) @ old.rotation,
                     old.velocity + w * (new.velocity - old.velocity),
                     old.angular_velocity + w * (new.angular_velocity - old.angular_velocity))


def smoothstep(x: float) -> float:
    """0 below 0, 1 above 1, ``3x^2 - 2x^3`` between (zero slope at both ends)."""
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)
