"""Mobile bases in the simulated world, pure (issue 31): a module whose base drives.

A base drives from where it stands to one of its sites in a straight line, at its
``[modules.mobile]`` limits (the trapezoid of :mod:`schemas.profiles`), turning to its new
heading on the way, both arriving together. Its odometry counts the way as a wheeled base's
does: each step's displacement scaled by its own error and turned by a heading drift that grows
with the distance driven, so that it drifts from the truth by a few per cent of the distance
(seeded; the truth is the world's).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from schemas.odometry import Odometry
from schemas.profiles import ramp_fraction, trapezoid, trapezoid_time
from schemas.rig import Mobility


@dataclass(frozen=True, slots=True)
class _Drive:
    start: np.ndarray
    goal: np.ndarray
    start_heading: float
    turn: float
    t0: float
    duration: float
    ramp: float
    site: int  # the site it drives to (a crew sets it down near its mark)


CREW_SET_DOWN = 0.02  # m: how far off its mark a simulated crew sets a base down, at most
CREW_TURN = math.radians(1.0)  # rad: and off its heading
CREW_SHAKE = 1.5  # m/s^2: the IMU's shake of a base carried by hand (one sigma, each axis)


class MobileBase:
    """One module's mobile base: its true pose and its odometry's. ``scale_error``: the
    odometry's distance error (a fraction); ``drift``: its heading drift (rad per metre).
    ``crew``: a base a crew carries by hand (its vehicle ``crew``), set down off its mark by
    up to :data:`CREW_SET_DOWN` along ``crew_axes`` and :data:`CREW_TURN` (these seeded)."""

    def __init__(self, mobility: Mobility, base: Sequence[float], heading: float,
                 scale_error: float = 0.0, drift: float = 0.0,
                 crew: np.random.Generator | None = None,
                 crew_axes: Sequence[int] = (0, 1)) -> None:
        self.mobility = mobility
        self.crew, self.crew_axes = crew, tuple(crew_axes)
        self.position = np.asarray(base, dtype=float).copy()
        self.heading = float(heading)
        self.scale_error, self.drift = scale_error, drift
        self.odometry_position = self.position.copy()
        self.odometry_heading = self.heading
        self.driven = 0.0  # m, since it was set down
        self.site = mobility.site_of(self.position)  # the site it stands at (None: none)
        self._drive: _Drive | None = None

    @property
    def moving(self) -> bool:
        """Whether it is driving."""
        return self._drive is not None

    def drive_to(self, site: Sequence[float], heading: float, t: float) -> float:
        """Start driving at ``t`` to ``site`` (one of its sites, world m) and ``heading``
        (rad); returns the drive's duration (s). ValueError for a place that is not one of
        its sites, or while it drives."""
        goal = np.asarray(site, dtype=float)
        k = self.mobility.site_of(goal)
        if k is None:
            raise ValueError(f"({', '.join(f'{v:g}' for v in goal)}) is not one of the base's "
                             f"sites ({len(self.mobility.sites)} of them)")
        if self._drive is not None:
            raise ValueError("the base is driving already")
        goal = np.asarray(self.mobility.sites[k], dtype=float)
        if self.crew is not None:  # set down near its mark, not on it
            e = self.crew.uniform(-1.0, 1.0, 4)
            goal[list(self.crew_axes)] += CREW_SET_DOWN * e[:len(self.crew_axes)]
            heading = float(heading) + CREW_TURN * float(e[3])
        distance = float(np.linalg.norm(goal - self.position))
        m = self.mobility
        duration = trapezoid_time(distance, m.speed, m.acceleration)
        turn = math.remainder(float(heading) - self.heading, math.tau)
        self._drive = _Drive(self.position.copy(), goal, self.heading, turn, t, duration,
                             ramp_fraction(distance, m.speed, m.acceleration), k)
        self.site = None
        return duration

    def stop(self, t: float) -> None:
        """Stop where it is at ``t`` (a vehicle's e-stop: it brakes at once); a later
        :meth:`drive_to` goes on from there."""
        if self._drive is not None:
            self.step(t)
            self._drive = None
            self.site = self.mobility.site_of(self.position)

    def step(self, t: float) -> bool:
        """Advance to ``t``: the true pose along the drive and the odometry after it; True
        when the drive ended in this step (the base stands at its site)."""
        d = self._drive
        if d is None:
            return False
        s, _ = trapezoid(t - d.t0, d.duration, d.ramp) if d.duration > 0.0 else (1.0, 0.0)
        position = d.start + s * (d.goal - d.start)
        heading = d.start_heading + s * d.turn
        self._count(position - self.position, heading - self.heading, heading)
        self.position, self.heading = position, heading
        if s < 1.0:
            return False
        self.position, self._drive = d.goal.copy(), None
        self.site = d.site
        return True

    def _count(self, moved: np.ndarray, turned: float, heading: float) -> None:
        """The odometry's count of one step (``moved`` and ``turned`` truly, to ``heading``):
        the distance scaled by its error, turned by its drift so far."""
        distance = float(np.linalg.norm(moved[:2]))
        self.driven += distance
        self.odometry_heading += turned + self.drift * distance
        error = self.odometry_heading - heading  # how far its heading has drifted
        c, s = math.cos(error), math.sin(error)
        dx, dy = moved[0] * (1.0 + self.scale_error), moved[1] * (1.0 + self.scale_error)
        self.odometry_position += (c * dx - s * dy, s * dx + c * dy,
                                   moved[2] * (1.0 + self.scale_error))

    def odometry(self, module_id: str) -> Odometry:
        """What its odometry says now (the base of module ``module_id``)."""
        p = self.odometry_position
        return Odometry(module_id, (float(p[0]), float(p[1]), float(p[2])),
                        self.odometry_heading, self.moving)
