"""Modules that drive while they carry (issue 31), pure: a glide.

The bases of a stack of modules drive to their next sites together while every module stays
in the balance, the coordinator's geometry following each base's odometry as it drives, and
the payload goes with them: its move to its goal begins once the first base moves, on the
bases' own trapezoid scaled to its way, so that both arrive together. Once every base stands
and the payload is at its goal, every cable is read with the payload held still, and the
glided bases are found anew together with the payload's pose (:func:`estimate_bases`, their
odometry the prior): an odometry a few per cent off would otherwise be kept, and add up over
glides. The phases are :data:`GLIDE`'s, in the words of a relocation's.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from coordinator.base_estimate import BaseEstimate, Reading, estimate_bases
from coordinator.calibration import DIRECTION_SIGMA, LENGTH_SIGMA
from coordinator.director import MotionDirector
from coordinator.estimator import PoseEstimator
from coordinator.membership import Membership
from coordinator.motion import Limits
from coordinator.moves import (
    ARRIVAL_SLACK,
    HEADING_BOUND,
    ODOMETRY_HEADING_PRIOR,
    ODOMETRY_PRIOR,
    SETTLE_LIMIT,
    Act,
    BaseMove,
    Count,
    Event,
    Order,
    Phase,
)
from coordinator.placement import Placement
from schemas.machine import Edge, Machine
from schemas.odometry import Odometry
from schemas.profiles import trapezoid_time
from schemas.rig import Rig

GLIDE_BOUND = 0.020  # m: a glided base's 3-sigma bound before the glide is done (the 2 cm a
# glide keeps the payload to its path: its cables are read under load, not at their floor)
GLIDE_FLOOR = 2.0  # of its floor: every module's least tension while a glide lasts (the
# planner's margin keeps every tension 40 N over its floor through a glide; at the floor, a
# far cable paying out touched 0 N in the harness, and over the wire one read broken)
FOLLOW_TIME = 0.05  # s: how fast a glided base's odometry is drawn to where its cable puts it
LANE_SIGMA = 0.005  # m: a glided base's height, its lane's (one cable and the payload's pose
# do not tell both a base's height and its way along the lane once every base has moved)

GLIDE = Machine("glide", (
    Edge(Phase.DRIVE, Event.STANDS, Phase.SETTLE),
    Edge(Phase.DRIVE, Event.LATE, Phase.STUCK, Act.STOP_BASE),
    Edge(Phase.DRIVE, Event.STOP, Phase.HELD, Act.STOP_BASE),
    Edge(Phase.HELD, Event.RELEASE, Phase.DRIVE, Act.DRIVE),
    Edge(Phase.SETTLE, Event.RELEASE, Phase.SETTLE, Act.FORGET),
    Edge(Phase.SETTLE, Event.READ, Phase.DONE, Act.PLACE_GLIDED),
    Edge(Phase.SETTLE, Event.LOOSE, Phase.STUCK),
))
"""A glide's phases (docs/design.md draws them from this table): its bases drive, the payload
with them (``drive``; ``held`` while the rig is stopped, every base stopped where it is and
the payload held where it stopped, both going on once released), then every cable is read
(``settle``) and the glided bases placed anew. A base that does not arrive in its time is
``stuck``: every base stops, the payload held where it is, the bases kept where their
odometry has them."""


def glide_limits(rig: Rig, modules: Sequence[str], way: float, payload_way: float,
                 turning: Limits) -> tuple[Limits, float]:
    """The payload's limits for a glide whose bases drive ``way`` (m) while it goes
    ``payload_way``: the slowest base's speed and acceleration scaled by their ratio, so
    that both trapezoids keep one shape (``turning``'s angular limits kept); and the bases'
    drive time (s)."""
    mobilities = [m for m in (rig.module(i).mobility for i in modules) if m is not None]
    speed = min(m.speed for m in mobilities)
    acceleration = min(m.acceleration for m in mobilities)
    ratio = payload_way / way if way > 0.0 else 1.0
    return (Limits(max(speed * ratio, 1e-6), max(acceleration * ratio, 1e-6),
                   turning.angular_speed, turning.angular_acceleration),
            trapezoid_time(way, speed, acceleration))


class Glide(BaseMove):
    """One glide, pure (issue 31), by the table :data:`GLIDE`: order each of ``modules``'
    bases to its site of ``sites`` (:meth:`take_orders`, each once), follow their odometry in
    the coordinator's geometry while they drive, begin the payload's move to ``goal`` with the
    first, and once all stand and the payload arrived, read every cable and place the glided
    bases anew. ``membership``, ``placement``, ``estimator`` and ``director`` are the
    coordinator's parts."""

    machine = GLIDE

    def __init__(self, rig: Rig, modules: Sequence[str], sites: Sequence[Sequence[float]],
                 goal: Sequence[float], now: float, membership: Membership,
                 placement: Placement, estimator: PoseEstimator,
                 director: MotionDirector) -> None:
        self.rig = rig
        self.modules = tuple(modules)
        self.sites: dict[str, tuple[float, float, float]] = {
            m: (float(s[0]), float(s[1]), float(s[2])) for m, s in zip(modules, sites, strict=True)}
        self.goal = tuple(float(v) for v in goal)
        self.membership, self.placement = membership, placement
        self.estimator, self.director = estimator, director
        self.phase = Phase.DRIVE
        self.taken: list[Edge] = []
        self.found: dict[str, BaseEstimate] = {}
        self._counts = {m: Count(placement.bases[placement.index[m]],
                                 float(placement.headings[placement.index[m]]))
                        for m in self.modules}
        self._headings = {m: float(placement.headings[placement.index[m]]) for m in modules}
        self.way = max(math.dist(self._counts[m].start, self.sites[m]) for m in modules)
        self.drive_time = glide_limits(rig, modules, self.way, 0.0, director.limits)[1]
        self._orders = [Order(m, self.sites[m], self._headings[m]) for m in modules]
        for spec in rig.modules:  # a cable at its floor dipped to 0 N while the payload glided
            membership.floors[spec.id] = GLIDE_FLOOR * spec.t_min
        self._since = now
        self._driven_for = 0.0
        self._moving_seen: set[str] = set()
        self._gliding = False  # the payload's move begun on this drive
        self._lanes = {m: _unit(np.subtract(self.sites[m], self._counts[m].start))
                       for m in self.modules}
        self._offsets = {m: np.zeros(3) for m in self.modules}  # its cable's correction
        self._followed: float | None = None
        self._readings: list[dict[str, tuple[np.ndarray, float]]] = []
        self._positions: list[np.ndarray] = []
        self._estimates = 0

    def why(self) -> str:
        """Why it is stuck, in words ("" if it is not)."""
        if self.phase is not Phase.STUCK or not self.taken:
            return ""
        if self.taken[-1].event is Event.LATE:
            return "a base did not arrive in its time"
        return f"its bases not found within {GLIDE_BOUND * 1e3:.0f} mm and " \
               f"{math.degrees(HEADING_BOUND):.1f} deg in {SETTLE_LIMIT:.0f} s"

    def on_odometry(self, odometry: Odometry) -> None:
        """A glided base's newest odometry."""
        count = self._counts.get(odometry.id)
        if count is not None:
            count.on_odometry(odometry)

    def take_orders(self) -> list[Order]:
        """Its orders to its bases not yet handed on (each once)."""
        out, self._orders = self._orders, []
        return out

    def bounds(self) -> dict[str, float]:
        """Each glided base's 3-sigma bound (m), once found."""
        return {m: f.base_3sigma for m, f in self.found.items()}

    def step(self, now: float) -> Phase:
        """One coordinator cycle of the glide while the rig runs; its phase after it."""
        if self.phase is Phase.DRIVE:
            self._follow(now)
        elif self.phase is Phase.SETTLE:
            self._settle(now)
        return self.phase

    def stop(self, now: float) -> None:
        """The rig stopped (the coordinator went SAFE): the payload is held where it is."""
        if self.phase is Phase.DRIVE and self.director.reference is not None:
            self.director.goal = self.director.reference.position.copy()
        super().stop(now)

    def _act(self, edge: Edge, now: float) -> None:
        if self.over:  # the floors back to the modules' own
            self.membership.floors.clear()
        if edge.action is Act.DRIVE:
            self._orders = [Order(m, self.sites[m], self._headings[m]) for m in self.modules]
            self._moving_seen.clear()
            self._gliding = False  # the payload goes on with its bases, from where it is
        elif edge.action is Act.STOP_BASE:
            self._orders = [Order(m, o.position if (o := self._counts[m].newest) else
                                  self.sites[m], self._headings[m], go=False)
                            for m in self.modules]
        elif edge.action is Act.FORGET:
            self._readings.clear()
            self._positions.clear()
            self._estimates = 0
        elif edge.action is Act.PLACE_GLIDED:
            for m, found in self.found.items():
                self.placement.set_base(m, np.asarray(found.base), found.heading)

    def _follow(self, now: float) -> None:
        moving = False
        dt = 0.0 if self._followed is None else max(now - self._followed, 0.0)
        self._followed = now
        for m, count in self._counts.items():
            o, counted = count.newest, count.counted(now)
            if o is None or counted is None:
                continue
            if o.moving:
                self._moving_seen.add(m)
                moving = True
            if o.moving or m in self._moving_seen:
                base = counted[0] + self._offsets[m]
                self._offsets[m] += min(dt / FOLLOW_TIME, 1.0) * self._along(m, base) * \
                    self._lanes[m]
                self.placement.set_base(m, counted[0] + self._offsets[m], counted[1])
        if moving and not self._gliding:
            self._begin_payload(now)
        stood = self._gliding and not moving and self._moving_seen == set(self.modules)
        if stood and self.director.arrived(now):
            self._take(Event.STANDS, now)
        elif self._driven_for + now - self._since > self.drive_time + ARRIVAL_SLACK:
            self._take(Event.LATE, now)

    def _along(self, m: str, base: np.ndarray) -> float:
        """How far (m) along its lane its cable, against the payload's pose now, puts a
        glided base from ``base``: where its measured line crosses the lane and where its
        length reaches it, weighted by how well each tells (a steep cable's direction, a
        flat one's length); 0 without a reading."""
        state = self.membership.members[m].state
        if state is None:
            return 0.0
        p = self.placement
        i = p.index[m]
        lane = self._lanes[m]
        q = self.estimator.position + self.estimator.rotation @ p.attachments[i]
        u, length = p.chord_of(state)
        w = p.rotations[i] @ u  # toward its exit, world
        e = p.rotations[i] @ p.exits[i] + base - q  # its exit from the attachment point
        # the line q + t w nearest e + s lane: [w.w, -w.l; w.l, -l.l] [t, s] = [w.e, l.e]
        wl = float(w @ lane)
        det = wl * wl - float(w @ w)
        by_line = (float(w @ w) * float(lane @ e) - wl * float(w @ e)) / det \
            if abs(det) > 1e-6 else 0.0
        b = float(e @ lane)
        root = b * b - float(e @ e) + length * length
        by_length = (-b + math.copysign(math.sqrt(root), b) if root >= 0.0 else -b)
        across = max(math.sqrt(max(1.0 - wl * wl, 0.0)), 0.05)
        var_line = (length * DIRECTION_SIGMA / across) ** 2
        var_length = (LENGTH_SIGMA / max(abs(wl), 0.05)) ** 2
        return (by_line / var_line + by_length / var_length) / (1 / var_line + 1 / var_length)

    def _begin_payload(self, now: float) -> None:
        """The payload's move to its goal, from where it is held, on the bases' trapezoid."""
        self._gliding = True
        here = self.director.current_reference().position
        left = max((math.dist(self.placement.bases[self.placement.index[m]], self.sites[m])
                    for m in self.modules), default=0.0)
        limits, _ = glide_limits(self.rig, self.modules, left,
                                 math.dist(here, self.goal), self.director.limits)
        self.director.move_to(self.goal, now, limits=limits)

    def _settle(self, now: float) -> None:
        members = self.membership.members
        states = {m: members[m].state for m in self.placement.index}
        readings = {m: self.placement.chord_of(s) for m, s in states.items() if s is not None}
        self._readings.append(readings)
        self._positions.append(self.estimator.position.copy())
        if not self._estimate_due(now):
            return
        ids = [m for m in readings if all(m in r for r in self._readings)]
        mean = {}
        for m in ids:
            u = np.mean([r[m][0] for r in self._readings], axis=0)
            x, y, z = (float(v) for v in u / np.linalg.norm(u))
            mean[m] = Reading((x, y, z), float(np.mean([r[m][1] for r in self._readings])))
        p = self.placement
        known = {m: (p.bases[p.index[m]].copy(), float(p.headings[p.index[m]]))
                 for m in ids if m not in self.modules}
        priors = {}
        for m in self.modules:
            counted = self._counts[m].counted()
            base, heading = counted if counted is not None else \
                (p.bases[p.index[m]].copy(), float(p.headings[p.index[m]]))
            sigma = max(ODOMETRY_PRIOR * math.dist(self._counts[m].start, self.sites[m]), 0.01)
            priors[m] = (base, heading, np.array([sigma, sigma, LANE_SIGMA]),
                         math.radians(ODOMETRY_HEADING_PRIOR))
        tilts = {m: states[m].tilt for m in ids if states[m] is not None}  # type: ignore[union-attr]
        self.found = estimate_bases(self.rig, mean, tilts, known, priors,
                                    np.mean(self._positions, axis=0),
                                    self.estimator.rotation.copy())
        self._judge(all(f.tight(GLIDE_BOUND, HEADING_BOUND) for f in self.found.values()), now)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-12)
