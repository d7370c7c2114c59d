"""What a module's mobile base reports of itself (issue 31): its odometry, pure data. The sim's
bases give it (:mod:`sim.bases`); the coordinator follows a moving base by it."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Odometry:
    """What a base's odometry says: where it is (world, m), its heading (rad), and whether
    it moves."""

    position: tuple[float, float, float]
    heading: float
    moving: bool
