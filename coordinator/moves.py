"""What a relocation and a glide share (issue 31), pure: the phases, events and acts of a base
that moves, its orders, its odometry's count, the table-driven base of both, and their
timings."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from schemas.machine import Edge, Machine
from schemas.odometry import Odometry


class Phase(StrEnum):
    """Where a relocation stands: the moving module's mode (:data:`RELOCATION`)."""

    RAMP_OUT = "ramp-out"  # the module's share goes down to its floor
    DRIVE = "drive"  # its base drives to its new site (its odometry followed)
    HELD = "held"  # the rig stopped while it drove: its base stands where it was stopped
    SETTLE = "settle"  # its base stands: its cable read against the payload's pose
    RAMP_IN = "ramp-in"  # its new base placed: its share ramps back in
    DONE = "done"
    STUCK = "stuck"  # its base did not arrive, or was not found, in time: it stays at its
    # floor, out of the QP


class Event(StrEnum):
    """What a relocation's cycle knows."""

    FLOOR = "its share is at its floor"
    STANDS = "its base stands again"
    LATE = "not arrived in its time"
    READ = "its cable read"  # its new base found within its bound
    LOOSE = "not found in its time"  # the bound never tight
    RAMPED = "ramped back in"
    STOP = "the rig stops"  # an e-stop, or the others cannot carry (the coordinator SAFE)
    RELEASE = "the rig resumes"


class Act(StrEnum):
    """What an edge orders besides changing the phase."""

    DRIVE = "order its base to its site"
    STOP_BASE = "order its base to stop"
    PLACE = "place its new base, ramp it in"
    PLACE_GLIDED = "place the glided bases"
    FORGET = "read its cable anew"


SETTLE_TIME = 2.0  # s of readings averaged for the new base's estimate (the payload's free
# pitch swings, and its estimate with it, by a few hundredths of a radian at about 2 Hz)
SETTLE_LIMIT = 10.0  # s a standing base is read at most for a bound within those below
BASE_BOUND = 0.010  # m: a new base's 3-sigma bound before it ramps back in (issue 31)
HEADING_BOUND = math.radians(0.5)  # rad: its heading's
ODOMETRY_PRIOR = 0.05  # of the distance driven: the odometry's position, one sigma
ODOMETRY_HEADING_PRIOR = 2.0  # deg: its heading, one sigma
ARRIVAL_SLACK = 5.0  # s a drive may take beyond its planned time before it is given up


@dataclass(frozen=True, slots=True)
class Order:
    """What a relocation or a glide orders a module's base: to ``site`` and ``heading``, or
    (``go`` False) to stop."""

    module: str
    site: tuple[float, float, float]
    heading: float
    go: bool = True


class Count:
    """Where a base's odometry puts it, pure: its way since it stood (its first odometry,
    :meth:`on_odometry`) added to where the coordinator had it then (an odometry counts from
    where it was set down, drifting all along: its own position after earlier drives is
    further off than this drive's way), carried on to the cycle's time at the speed of its
    last two odometries while it moves (an odometry comes 20 times a second: a base at
    0.25 m/s drives 12 mm between two)."""

    def __init__(self, base: np.ndarray, heading: float) -> None:
        self.start, self.start_heading = base.copy(), float(heading)
        self.origin: Odometry | None = None
        self.newest: Odometry | None = None
        self._seen: tuple[Odometry, float] | None = None  # the newest and when it was seen
        self._velocity = np.zeros(3)

    def on_odometry(self, odometry: Odometry) -> None:
        """The base's newest odometry."""
        if self.origin is None:
            self.origin = odometry
        self.newest = odometry

    def counted(self, now: float | None = None) -> tuple[np.ndarray, float] | None:
        """Its base and heading by its newest odometry (None before the first), carried on
        to ``now`` (a cycle's time) while it moves."""
        o, origin = self.newest, self.origin
        if o is None or origin is None:
            return None
        base = self.start + np.subtract(o.position, origin.position)
        if now is not None:
            seen = self._seen
            if seen is None or seen[0] is not o:
                if seen is not None and now > seen[1] and o.moving:
                    self._velocity = np.subtract(o.position, seen[0].position) / (now - seen[1])
                elif not o.moving:
                    self._velocity = np.zeros(3)
                self._seen = seen = (o, now)
            if o.moving:
                base = base + self._velocity * (now - seen[1])
        return base, self.start_heading + (o.heading - origin.heading)


class BaseMove:
    """What a relocation and a glide share, pure: a phase moved only by its table's edges
    (:attr:`machine`, :meth:`_take`, which does an edge's act by :meth:`_act`), the edges
    taken in order, the time its bases have driven, and the rig's stops and releases."""

    machine: Machine
    phase: Phase
    taken: list[Edge]
    _since: float
    _driven_for: float
    _estimates: int

    @property
    def over(self) -> bool:
        """Done, or stuck."""
        return self.phase in (Phase.DONE, Phase.STUCK)

    def stop(self, now: float) -> None:
        """The rig stopped (the coordinator went SAFE)."""
        self._take(Event.STOP, now)

    def release(self, now: float) -> None:
        """The rig resumed (the coordinator ACTIVE again)."""
        self._take(Event.RELEASE, now)

    def _take(self, event: Event, now: float) -> None:
        """Take the table's edge for ``event`` in this phase, if there is one: the one place
        the phase changes."""
        edge = self.machine.next(self.phase, event)
        if edge is None:
            return
        if self.phase is Phase.DRIVE:
            self._driven_for += now - self._since
        self.taken.append(edge)
        self.phase, self._since = Phase(edge.target), now
        self._act(edge, now)

    def _act(self, edge: Edge, now: float) -> None:
        """What ``edge`` orders besides changing the phase."""
        raise NotImplementedError

    def _estimate_due(self, now: float) -> bool:
        """Whether the new bases' estimate is due: one every :data:`SETTLE_TIME` of readings
        at the new site, from all of them (:attr:`_estimates` counts those made)."""
        if now - self._since < SETTLE_TIME * (1 + self._estimates):
            return False
        self._estimates += 1
        return True

    def _judge(self, tight: bool, now: float) -> None:
        """Placed once the estimate's bound is ``tight``; stuck once :data:`SETTLE_LIMIT` of
        readings have not made it so."""
        if tight:
            self._take(Event.READ, now)
        elif now - self._since >= SETTLE_LIMIT:
            self._take(Event.LOOSE, now)
