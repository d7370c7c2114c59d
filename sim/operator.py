"""A scripted operator for force amplification (the paper's E4), pure.

The operator's hand walks a script of moves; a handle joins hand and payload through the
operator's arm, a spring and damper with a load cell in it. The force the load cell measures
is what the operator pushes the payload with: the experiment reports it against the weight.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

ARM_STIFFNESS = 400.0  # N/m, a relaxed human arm holding a handle
ARM_DAMPING = 60.0  # N s/m


@dataclass(frozen=True, slots=True)
class Move:
    """The hand goes to ``offset`` (m, from where it started) in ``seconds``, then waits
    ``pause`` seconds."""

    offset: tuple[float, float, float]
    seconds: float
    pause: float = 1.0


def walk(distance: float, height: float, seconds: float) -> list[Move]:
    """The paper's walk: +X, back, -X, back, +Z, back, -Z, back."""
    out = []
    for offset in ((distance, 0.0, 0.0), (-distance, 0.0, 0.0), (0.0, 0.0, height),
                   (0.0, 0.0, -height)):
        out += [Move(offset, seconds), Move((0.0, 0.0, 0.0), seconds)]
    return out


class ScriptedOperator:
    """A hand that follows ``moves`` from ``start`` (m, world frame) beginning at ``t0``,
    pulling the payload's handle (at its COM) through a spring-damper arm."""

    def __init__(self, start: Sequence[float] | np.ndarray, moves: Sequence[Move], t0: float,
                 stiffness: float = ARM_STIFFNESS, damping: float = ARM_DAMPING) -> None:
        self.start = np.asarray(start, dtype=float).copy()
        self.stiffness = stiffness
        self.damping = damping
        self.legs: list[tuple[float, float, np.ndarray, np.ndarray]] = []
        t, here = t0, self.start.copy()
        for move in moves:
            there = self.start + np.asarray(move.offset, dtype=float)
            self.legs.append((t, move.seconds, here, there))
            t += move.seconds + move.pause
            here = there
        self.t0 = t0
        self.end = t

    def hand(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The hand's position and velocity at ``t`` (a smooth cosine move per leg)."""
        position, velocity = self.start.copy(), np.zeros(3)
        for begin, seconds, here, there in self.legs:
            if t < begin:
                break
            x = min((t - begin) / seconds, 1.0)
            s = 0.5 - 0.5 * math.cos(math.pi * x)
            position = here + s * (there - here)
            rate = 0.5 * math.pi / seconds * math.sin(math.pi * x) if x < 1.0 else 0.0
            velocity = rate * (there - here)
        return position, velocity

    def force(self, t: float, position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """The force on the payload's handle (N, world frame): what the load cell reads."""
        hand, hand_velocity = self.hand(t)
        return self.stiffness * (hand - position) + self.damping * (hand_velocity - velocity)

    def done(self, t: float) -> bool:
        """True once the script is over."""
        return t >= self.end
