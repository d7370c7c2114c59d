"""A scripted hand that carries the payload through poses: a person calibrating a rig by hand
(``co3mandr calibrate --by-hand``), pure.

The modules hold their cables at their floors; the hand carries the rest of the weight and
holds the payload where it wants it, as a stiff spring and damper on its pose (a person's two
arms braced on a load) with the weight fed forward. It walks from where the payload is to
each of its poses in turn (a smooth cosine move), holds each for a while, and sets the payload
down where it started at the end. Neither the hand's poses nor their turns are told to the
calibration: it finds the still poses in the modules' readings alone.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from schemas.frames import matrix_to_rotation_vector, rotation_vector_to_matrix, rpy_to_matrix
from schemas.rig import GRAVITY

HAND_STIFFNESS = 3000.0  # N/m per 20 kg of payload: its pose's spring (a braced grip)
HAND_TURN_STIFFNESS = 300.0  # N m/rad per 20 kg
DAMPING_RATIO = 0.8


@dataclass(frozen=True, slots=True)
class HandPose:
    """A pose the hand carries the payload to (COM, m; roll, pitch, yaw, rad), in
    ``seconds``, and holds for ``hold`` seconds."""

    position: tuple[float, float, float]
    rpy: tuple[float, float, float]
    seconds: float
    hold: float


def script_seconds(poses: Sequence[HandPose]) -> float:
    """How long a hand's script takes, from its start to the payload set down again (the
    last move's time back)."""
    return sum(p.seconds + p.hold for p in poses) + (poses[-1].seconds if poses else 1.0)


class ScriptedHand:
    """A hand that carries a payload of ``mass`` kg (and ``inertia``, kg m^2, its largest)
    from ``start`` (position, rotation) through ``poses`` beginning at ``t0``, then back."""

    def __init__(self, mass: float, inertia: float, start: Sequence[float] | np.ndarray,
                 start_rotation: np.ndarray, poses: Sequence[HandPose], t0: float) -> None:
        scale = max(mass, 1.0) / 20.0
        self.weight = mass * GRAVITY
        self.k = HAND_STIFFNESS * scale
        self.d = 2.0 * DAMPING_RATIO * math.sqrt(self.k * mass)
        self.k_turn = HAND_TURN_STIFFNESS * scale
        self.d_turn = 2.0 * DAMPING_RATIO * math.sqrt(self.k_turn * max(inertia, 1e-3))
        home = (np.asarray(start, dtype=float), np.asarray(start_rotation, dtype=float))
        stops = [(np.asarray(p.position, dtype=float), rpy_to_matrix(p.rpy), p.seconds, p.hold)
                 for p in poses]
        stops.append((*home, poses[-1].seconds if poses else 1.0, 0.0))  # set down again
        self.legs: list[tuple[float, float, tuple[np.ndarray, np.ndarray],
                              tuple[np.ndarray, np.ndarray]]] = []
        t, here = t0, home
        for position, rotation, seconds, hold in stops:
            self.legs.append((t, seconds, here, (position, rotation)))
            t += seconds + hold
            here = (position, rotation)
        self.t0, self.end = t0, t
        self.start = home

    def target(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Where the hand wants the payload at ``t``: position, rotation, velocity, angular
        velocity (a smooth cosine move per leg)."""
        position, rotation = self.start
        velocity, spin = np.zeros(3), np.zeros(3)
        for begin, seconds, (p0, r0), (p1, r1) in self.legs:
            if t < begin:
                break
            x = min((t - begin) / seconds, 1.0)
            s = 0.5 - 0.5 * math.cos(math.pi * x)
            rate = 0.5 * math.pi / seconds * math.sin(math.pi * x) if x < 1.0 else 0.0
            turn = matrix_to_rotation_vector(r1 @ r0.T)
            position, velocity = p0 + s * (p1 - p0), rate * (p1 - p0)
            rotation, spin = rotation_vector_to_matrix(s * turn) @ r0, rate * turn
        return position, rotation, velocity, spin

    def wrench(self, t: float, position: np.ndarray, rotation: np.ndarray,
               velocity: np.ndarray, angular_velocity: np.ndarray) -> np.ndarray:
        """The wrench the hand puts on the payload at ``t`` (N, N m, world frame, about its
        COM)."""
        p, r, v, w = self.target(t)
        force = self.k * (p - position) + self.d * (v - velocity)
        force[2] += self.weight
        torque = self.k_turn * matrix_to_rotation_vector(r @ rotation.T) + \
            self.d_turn * (w - angular_velocity)
        return np.concatenate([force, torque])

    def done(self, t: float) -> bool:
        """True once the payload is set down where it started."""
        return t >= self.end
