"""A module's base carried by a crew by hand (issue 31): the ``crew`` vehicle, pure.

A rig whose modules have no vehicle of their own is relocated by its crew: the coordinator's
order is the crew's instruction (where to set the base down, its heading and the tolerance,
in the agent's log and in the relocation's reply), and the module's own IMU says when its
base moves and when it is still again (:class:`Stillness`). The crew's "odometry" is where
the base was set down last, and once it stood still after being carried on an order, the
site it was told: the mark on the ground the crew sets it down on, within
:data:`CREW_TOLERANCE`. The coordinator then finds the new base from the cable as it does for
any vehicle, the told site its prior.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence

from schemas.odometry import Odometry
from schemas.rig import CREW_TOLERANCE, ModuleSpec, Rig

log = logging.getLogger("co3mandr.agent")

MOVED_TILT = math.radians(0.5)  # rad off its mean tilt: the base is being moved (the IMU's
# noise is 0.03 deg a sample: a base carried by hand tips and shakes by degrees)
STILL_FOR = 2.0  # s with no such sample: the base stands still again
TILT_MEAN = 0.5  # s: the low-pass its tilt's mean is taken by


class Stillness:
    """Whether a module's base is being moved, from its IMU's tilt alone, pure: moving from a
    sample :data:`MOVED_TILT` off the tilt's low-passed mean, still again once
    :data:`STILL_FOR` seconds passed without one (on new ground its mean settles anew)."""

    def __init__(self) -> None:
        self.moving = False
        self._mean: tuple[float, float] | None = None
        self._t: float | None = None
        self._moved_at = -math.inf

    def update(self, tilt: tuple[float, float], t: float) -> bool:
        """One IMU sample (roll, pitch, rad) at ``t`` (s); whether the base moves now."""
        if self._mean is None or self._t is None:
            self._mean, self._t = tilt, t
            return self.moving
        a = min(max(t - self._t, 0.0) / TILT_MEAN, 1.0)
        self._t = t
        m = self._mean
        if math.hypot(tilt[0] - m[0], tilt[1] - m[1]) > MOVED_TILT:
            self.moving, self._moved_at = True, t
        elif self.moving and t - self._moved_at >= STILL_FOR:
            self.moving = False
        self._mean = (m[0] + a * (tilt[0] - m[0]), m[1] + a * (tilt[1] - m[1]))
        return self.moving


class CrewVehicle:
    """The ``crew`` vehicle: the crew carries the base where the coordinator orders it, and
    the module's IMU (:meth:`sense`, its :class:`Stillness`) tells when it moves and when it
    was set down. Its odometry is where it was set down last (the rig file's base at first),
    or, once still after it moved on a go order, that order's site and heading. A stop (an
    e-stop, the coordinator's stop) tells the crew to set it down where they are: it then
    stands nowhere the module knows, and its odometry stays where it was set down last."""

    def __init__(self, rig: Rig, spec: ModuleSpec, bridge: object = None) -> None:
        self._id = spec.id
        x, y, z = spec.base_position
        self._at = ((x, y, z), spec.heading)  # where it was set down last, as told
        self._told: tuple[tuple[float, float, float], float] | None = None
        self._moved = False  # since the last order
        self._moving = False
        self._seq = 0

    def open(self) -> None:
        """Nothing to connect: the crew reads its instructions in the log."""

    def drive(self, site: Sequence[float], heading: float) -> None:
        """Tell the crew to carry the base to ``site`` and ``heading``."""
        x, y, z = (float(v) for v in site)
        self._told, self._moved = ((x, y, z), float(heading)), False
        log.warning("module %s: crew, carry its base to (%.2f, %.2f, %.2f) m heading %.1f deg, "
                    "within %.0f cm of the mark, set it down and leave it still", self._id,
                    x, y, z, math.degrees(heading), CREW_TOLERANCE * 100.0)

    def stop(self) -> None:
        """Tell the crew to set the base down where they are, at once."""
        if self._told is not None:
            log.warning("module %s: crew, stop: set its base down where you are", self._id)
        self._told = None

    def sense(self, moving: bool) -> None:
        """What the module's IMU says now: whether its base is being moved."""
        if moving:
            self._moved = True
        elif self._moving and self._moved and self._told is not None:
            self._at, self._told = self._told, None  # set down on its mark
        self._moving = moving

    def odometry(self) -> Odometry:
        """Where the crew set the base down last, moving while its IMU says so."""
        self._seq += 1
        (x, y, z), heading = self._at
        return Odometry(self._id, (x, y, z), heading, self._moving, seq=self._seq)

    def close(self) -> None:
        """Nothing to release."""
