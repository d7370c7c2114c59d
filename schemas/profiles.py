"""Rest-to-rest moves under a speed and an acceleration limit, pure: the one trapezoid every
process moves by (the coordinator's reference, a module's mobile base in the sim)."""

from __future__ import annotations

import math


def trapezoid_time(distance: float, speed: float, acceleration: float) -> float:
    """Duration of a rest-to-rest move of ``distance`` under the two limits."""
    if distance <= 0.0:
        return 0.0
    ramp = speed / acceleration
    if distance <= speed * ramp:  # a triangle: the top speed is never reached
        return 2.0 * math.sqrt(distance / acceleration)
    return distance / speed + ramp


def ramp_fraction(distance: float, speed: float, acceleration: float) -> float:
    """The share of a rest-to-rest move's time that its acceleration (and so its
    deceleration) takes: at most a half (a triangle)."""
    duration = trapezoid_time(distance, speed, acceleration)
    if duration <= 0.0:
        return 0.0
    if distance <= speed * speed / acceleration:
        return 0.5
    return min(speed / acceleration, duration / 2.0) / duration


def trapezoid(t: float, duration: float, ramp_fraction: float) -> tuple[float, float]:
    """Normalised trapezoid: progress ``s`` in [0, 1] and ``ds/dt`` at time ``t`` of a move
    of ``duration`` whose acceleration and deceleration each take ``ramp_fraction`` of it."""
    if duration <= 0.0:
        return 1.0, 0.0
    t = min(max(t, 0.0), duration)
    ramp = ramp_fraction * duration
    top = 1.0 / (duration - ramp)  # the peak ds/dt: the area under the trapezoid is one
    if ramp <= 0.0:
        return t / duration, 1.0 / duration
    if t < ramp:
        return 0.5 * top * t * t / ramp, top * t / ramp
    if t <= duration - ramp:
        return top * (t - 0.5 * ramp), top
    left = duration - t
    return 1.0 - 0.5 * top * left * left / ramp, top * left / ramp
