"""Wrench sources: what the payload should do, as a reference the Cartesian PID tracks.

Every source is a small pure class with one interface, :class:`Source`: each QP cycle the
coordinator asks it for its :class:`~coordinator.motion.Reference` and the PID turns the error
to that reference into ``Wdes`` (gravity compensation included). The paper's sources:

- :class:`Hold`: keep a pose;
- :class:`Stop`: decelerate at the acceleration limit from the current motion, then hold;
- :class:`Goto`: one straight move to a pose (trapezoidal speed profile);
- :class:`Path`: a list of poses, one straight move after the other, once or looped;
- :class:`Jog`: teleoperation by velocity, each command valid for ``ttl`` (a dead man's switch);
- :class:`Amplify`: force amplification: the payload follows the external force estimated from
  the tensions through an admittance (virtual mass and damping).

A new source starts from the reference the last one gave, so that a switch never jumps; the
coordinator also blends the two over a short hand-over (:func:`coordinator.motion.blend`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from coordinator.motion import Limits, Profile, Reference
from schemas.frames import Vector, rotation_vector_to_matrix
from schemas.rig import Rig


@dataclass(frozen=True, slots=True)
class Box:
    """The workspace bounds of the payload's COM on the controlled axes (m)."""

    lo: np.ndarray
    hi: np.ndarray
    axes: np.ndarray  # bool (3,): the translations the rig controls

    @staticmethod
    def of(rig: Rig) -> Box:
        """The rig file's ``[workspace]`` box on the axes the rig controls."""
        return Box(np.asarray(rig.workspace.lo, dtype=float),
                   np.asarray(rig.workspace.hi, dtype=float), np.isin(np.arange(3), rig.dof))

    def clamp(self, position: np.ndarray, velocity: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
        """The position held inside the box, and the velocity without its outward part."""
        inside = np.minimum(np.maximum(position, self.lo), self.hi)
        inside = np.where(self.axes, inside, position)
        out_low = (position < self.lo) & self.axes & (velocity < 0.0)
        out_high = (position > self.hi) & self.axes & (velocity > 0.0)
        return inside, np.where(out_low | out_high, 0.0, velocity)

    def contains(self, position: Vector, margin: float = 1e-9) -> bool:
        """Whether ``position`` is inside on every controlled axis."""
        p = np.asarray(position, dtype=float)
        return bool(np.all(~self.axes | ((p >= self.lo - margin) & (p <= self.hi + margin))))


class Source(Protocol):
    """A wrench source: the reference it wants the payload to track."""

    name: str

    def reference(self, now: float, dt: float, external: np.ndarray) -> Reference:
        """The reference at ``now`` (``dt`` since the last call; ``external`` the estimated
        external wrench on the payload, world frame, about the COM)."""
        ...

    def done(self, now: float) -> bool:
        """True once the motion is over and the reference rests."""
        ...

    @property
    def duration(self) -> float:
        """The time the motion takes from its start, s (``math.inf`` when open-ended)."""
        ...


class Hold:
    """Keep one pose."""

    name = "hold"

    def __init__(self, position: np.ndarray, rotation: np.ndarray) -> None:
        self._ref = Reference.at_rest(position, rotation)

    def reference(self, now: float, dt: float, external: np.ndarray) -> Reference:
        """The held pose."""
        return self._ref

    def done(self, now: float) -> bool:
        """Always at rest."""
        return True

    @property
    def duration(self) -> float:
        """Nothing to do."""
        return 0.0


class Stop:
    """Decelerate along the current motion at the acceleration limits, then hold."""

    name = "stop"

    def __init__(self, start: Reference, limits: Limits, t0: float) -> None:
        self.start = start
        self.t0 = t0
        speed = float(np.linalg.norm(start.velocity))
        spin = float(np.linalg.norm(start.angular_velocity))
        self._linear = (speed, speed / limits.acceleration, limits.acceleration)
        self._angular = (spin, spin / limits.angular_acceleration,
                         limits.angular_acceleration)

    @staticmethod
    def _braked(x0: np.ndarray, v0: np.ndarray, profile: tuple[float, float, float],
                t: float) -> tuple[np.ndarray, np.ndarray]:
        speed, stop_time, accel = profile
        if speed <= 0.0:
            return x0, np.zeros(3)
        t = min(t, stop_time)
        direction = v0 / speed
        return (x0 + direction * (speed * t - 0.5 * accel * t * t),
                direction * (speed - accel * t))

    def reference(self, now: float, dt: float, external: np.ndarray) -> Reference:
        """Where the braking reference is at ``now``."""
        t = max(now - self.t0, 0.0)
        position, velocity = self._braked(self.start.position, self.start.velocity,
                                          self._linear, t)
        turned, spin = self._braked(np.zeros(3), self.start.angular_velocity, self._angular, t)
        return Reference(position, rotation_vector_to_matrix(turned) @ self.start.rotation,
                         velocity, spin)

    def done(self, now: float) -> bool:
        """True once both the motion and the turn have stopped."""
        return now - self.t0 >= self.duration

    @property
    def duration(self) -> float:
        """The braking time."""
        return max(self._linear[1], self._angular[1])


class Goto:
    """One straight move to a pose."""

    name = "goto"

    def __init__(self, start: Reference, goal: np.ndarray, goal_rotation: np.ndarray,
                 limits: Limits, t0: float) -> None:
        self.profile = Profile(start.position, start.rotation, goal, goal_rotation, limits, t0)

    def reference(self, now: float, dt: float, external: np.ndarray) -> Reference:
        """The profile's reference at ``now``."""
        return self.profile.at(now)

    def done(self, now: float) -> bool:
        """True once the profile has ended."""
        return now >= self.profile.end

    @property
    def duration(self) -> float:
        """The profile's duration."""
        return self.profile.duration


class Path:
    """Straight moves through ``waypoints`` (positions and rotations), stopping at each;
    ``loops`` times round (a loop returns to the first waypoint only if the list does)."""

    name = "path"

    def __init__(self, start: Reference, waypoints: Sequence[tuple[np.ndarray, np.ndarray]],
                 limits: Limits, t0: float, loops: int = 1) -> None:
        if not waypoints:
            raise ValueError("a path needs at least one waypoint")
        poses = list(waypoints) * max(loops, 1)
        self.segments: list[Profile] = []
        position, rotation, t = start.position, start.rotation, t0
        for goal, goal_rotation in poses:
            segment = Profile(position, rotation, goal, goal_rotation, limits, t)
            self.segments.append(segment)
            position, rotation, t = segment.goal, segment.goal_rotation, segment.end
        self.t0 = t0
        self._index = 0

    def reference(self, now: float, dt: float, external: np.ndarray) -> Reference:
        """The reference of the segment under way at ``now``."""
        segments = self.segments
        while self._index < len(segments) - 1 and now >= segments[self._index].end:
            self._index += 1
        while self._index > 0 and now < segments[self._index].t0:
            self._index -= 1
        return segments[self._index].at(now)

    def done(self, now: float) -> bool:
        """True once the last segment has ended."""
        return now >= self.segments[-1].end

    @property
    def duration(self) -> float:
        """The whole path's duration."""
        return self.segments[-1].end - self.t0


def _toward(current: np.ndarray, wanted: np.ndarray, step: float) -> np.ndarray:
    """``current`` moved toward ``wanted`` by at most ``step`` (Euclidean)."""
    delta = wanted - current
    size = float(np.linalg.norm(delta))
    return wanted.copy() if size <= step else current + delta * (step / size)


def _limited(vector: np.ndarray, size: float) -> np.ndarray:
    norm = float(np.linalg.norm(vector))
    return vector * (size / norm) if norm > size else vector


class _Integrated:
    """A reference that integrates its own velocity inside the workspace box."""

    def __init__(self, start: Reference, limits: Limits, box: Box, rotation_axes: np.ndarray
                 ) -> None:
        self.position = start.position.copy()
        self.rotation = start.rotation.copy()
        self.velocity = start.velocity.copy()
        self.angular_velocity = start.angular_velocity * rotation_axes
        self.limits = limits
        self.box = box
        self.rotation_axes = rotation_axes

    def _advance(self, dt: float, velocity: np.ndarray, angular_velocity: np.ndarray
                 ) -> Reference:
        lim = self.limits
        dt = min(max(dt, 0.0), 0.05)
        self.velocity = _toward(self.velocity, _limited(velocity, lim.speed),
                                lim.acceleration * dt)
        self.angular_velocity = _toward(
            self.angular_velocity, _limited(angular_velocity * self.rotation_axes,
                                            lim.angular_speed), lim.angular_acceleration * dt)
        self.position, self.velocity = self.box.clamp(self.position + self.velocity * dt,
                                                      self.velocity)
        if self.angular_velocity.any():
            self.rotation = rotation_vector_to_matrix(self.angular_velocity * dt) @ self.rotation
        return Reference(self.position.copy(), self.rotation.copy(), self.velocity.copy(),
                         self.angular_velocity.copy())

    def at_rest(self) -> bool:
        return not (self.velocity.any() or self.angular_velocity.any())


class Jog(_Integrated):
    """Teleoperation by velocity: the reference moves at the commanded linear and angular
    velocity (reached at the acceleration limits, capped at the speed limits, stopped at the
    workspace bounds) until the command's ``ttl`` runs out unless renewed; then it
    decelerates and holds. A client that dies stops the payload within its ttl."""

    name = "jog"

    def __init__(self, start: Reference, limits: Limits, box: Box, rotation_axes: np.ndarray,
                 ) -> None:
        super().__init__(start, limits, box, rotation_axes)
        self.command = np.zeros(3)
        self.angular_command = np.zeros(3)
        self.expires = -math.inf

    def renew(self, velocity: np.ndarray, angular_velocity: np.ndarray, ttl: float,
              now: float) -> None:
        """A new jog command: these velocities until ``now + ttl``."""
        self.command = np.asarray(velocity, dtype=float).copy()
        self.angular_command = np.asarray(angular_velocity, dtype=float).copy()
        self.expires = now + ttl

    def reference(self, now: float, dt: float, external: np.ndarray) -> Reference:
        """The jogged reference (decelerating once the command has expired)."""
        if now >= self.expires:
            self.command[:] = 0.0
            self.angular_command[:] = 0.0
        return self._advance(dt, self.command, self.angular_command)

    def done(self, now: float) -> bool:
        """True once the command has expired and the reference has stopped."""
        return now >= self.expires and self.at_rest()

    @property
    def duration(self) -> float:
        """Open-ended."""
        return math.inf


@dataclass(frozen=True, slots=True)
class Admittance:
    """Force amplification's virtual dynamics: ``mass dv/dt + damping v = F`` (kg, N s/m),
    with forces under ``deadband`` (N) ignored (the estimate's noise must not drift it)."""

    mass: float
    damping: float
    deadband: float


class Amplify(_Integrated):
    """Force amplification: the reference follows the external force on the payload through
    an admittance; the coordinator carries the weight. Rotation is held (the operator's push
    moves the payload, it does not turn it)."""

    name = "amplify"

    def __init__(self, start: Reference, limits: Limits, box: Box, admittance: Admittance
                 ) -> None:
        super().__init__(start, limits, box, np.zeros(3))
        self.admittance = admittance
        self.velocity = self.velocity * box.axes

    def reference(self, now: float, dt: float, external: np.ndarray) -> Reference:
        """One step of the admittance on the estimated external force."""
        a = self.admittance
        force = np.asarray(external[:3], dtype=float) * self.box.axes
        size = float(np.linalg.norm(force))
        push = force * (max(size - a.deadband, 0.0) / size) if size > 0.0 else force
        dt = min(max(dt, 0.0), 0.05)
        # exact step of the first-order dynamics: stable for any dt, even a slow cycle
        decay = math.exp(-a.damping / a.mass * dt)
        wanted = push / a.damping + (self.velocity - push / a.damping) * decay
        return self._advance(dt, wanted, np.zeros(3))

    def done(self, now: float) -> bool:
        """Open-ended: amplification runs until another source takes over."""
        return False

    @property
    def duration(self) -> float:
        """Open-ended."""
        return math.inf
