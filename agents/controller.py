"""A module's tension loop and setpoint guard: pure, no I/O.

The tension loop is the paper's: a PID on the load-cell error plus a current feed-forward of the
commanded tension, in force units at the cable, turned into motor current by the drive's
newtons per amp. The guard clamps every setpoint to the module's ``[Tmin, Tmax]`` and its tension
rate limit.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from schemas.rig import Drive

FRICTION_ARRIVED = 0.5  # N: a move's tension this close to its reference has arrived
RATE_FILTER = 0.05  # s: the low-pass on the reference's rate that the friction follows
MOVE = 2.0  # a setpoint further than this many times the Coulomb friction is a move
MOVE_MIN = 5.0  # N: and than this (a winch without friction): nearer ones are the QP's wobble
CARRIED_SPEED = 0.002  # m/s: a base slower than this asks nothing of the drum's friction
ARRIVAL_ACCEL = 10.0  # the most change of rate an arrival reports, in accel_max


@dataclass(frozen=True, slots=True)
class TensionGains:
    """PID gains in force units: ``kp`` (N/N), ``ki`` (1/s), ``kd`` (s), and the cut-off of the
    low-pass filter on the measured tension that the derivative acts on (Hz)."""

    kp: float
    ki: float
    kd: float
    filter_hz: float


@dataclass(frozen=True, slots=True)
class Winch:
    """What the tension loop knows of its winch, at the cable: Coulomb friction (N), viscous
    friction (N s/m), the reflected mass of drum and rotor (kg), and the loop's latency (s,
    from a frame to the current that answers it). ``move_rate`` (N/s): the reference's
    low-passed rate at which the whole Coulomb friction is fed forward, a share of it below
    (a move, told by how far its setpoint is, gets the whole of it until it arrives)."""

    coulomb: float = 0.0
    viscous: float = 0.0
    mass: float = 0.0
    latency: float = 0.0
    move_rate: float = 300.0


class TensionController:
    """PID plus feed-forward: ``current = (T_ref + F_winch + kp e + ki integral(e)
    - kd dT/dt) / (N/A)``, with ``T_ref`` the shaped reference (:class:`SetpointGuard`), its
    rate ``r`` and its change ``a``.

    ``F_winch``, the winch's feed-forward (:class:`Winch`): the force that moves the drum at
    the cable's stretch rate ``r / k`` (``k`` the cable's stiffness), ``(viscous r + mass a)
    / k``, and the Coulomb friction that opposes it: ``coulomb sat(r_f / move_rate)`` while
    the reference moves (``r_f``: its rate through a low-pass of :data:`RATE_FILTER`), and
    for a move (the reference more than twice the Coulomb friction short of its setpoint and
    heading there), ``coulomb`` in its direction until the tension arrives (the drum would
    otherwise stick short of it). At rest it is zero and stays zero until the
    reference moves again: the static friction holds, nothing chatters. The error ``e`` is
    taken against the reference of ``latency`` ago, so that the PI does not fight the loop's
    own delay. The derivative acts on the filtered measurement; the integral is clamped so
    that the command stays within the current limit (no wind-up).
    """

    def __init__(self, gains: TensionGains, newtons_per_amp: float, current_limit: float,
                 winch: Winch | None = None, rate_hz: float = 1000.0) -> None:
        if newtons_per_amp <= 0.0 or current_limit <= 0.0:
            raise ValueError("newtons_per_amp and current_limit must be > 0")
        self.gains = gains
        self.newtons_per_amp = newtons_per_amp
        self.current_limit = current_limit
        self.winch = winch or Winch()
        self._delay = max(round(self.winch.latency * rate_hz), 0)
        self.reset()

    def reset(self) -> None:
        """Forget the integral, the filter and the reference's history (after the drum was
        locked)."""
        self._integral = 0.0
        self._filtered: float | None = None
        self._rate = 0.0
        self._history: deque[float] = deque(maxlen=self._delay + 1)
        self._moving = 0.0  # the direction of the move whose friction is pushed through
        self._rate_ff = 0.0  # the reference's rate as the friction follows it

    def feed_forward(self, error: float, rate: float, accel: float, stiffness: float,
                     dt: float, to_go: float = 0.0) -> float:
        """The winch's feed-forward force (N) for the reference's rate and change, the
        tension's error and what the reference has still ``to_go`` to its setpoint (N),
        ``dt`` s after the last period."""
        w = self.winch
        # the friction follows the reference's rate through a low-pass of RATE_FILTER: the
        # QP's setpoint-to-setpoint wobble, a few ms each way, would otherwise flip it every
        # cycle and chatter the drum (the friction is what damps the drum on its cable)
        self._rate_ff += (rate - self._rate_ff) * dt / (RATE_FILTER + dt)
        if w.coulomb > 0.0 and abs(to_go) > MOVE * w.coulomb and to_go * rate > 0.0:
            # a move, not a wobble
            direction = math.copysign(1.0, to_go)
            if direction != self._moving:
                # a move starts: what the integral held against the static friction at rest
                # is the move's friction's job now
                self._integral = 0.0
            self._moving = direction
        elif self._moving and error * self._moving <= FRICTION_ARRIVED:
            self._moving = 0.0  # arrived: the static friction holds it
        friction = w.coulomb * (self._moving if self._moving else
                                min(max(self._rate_ff / w.move_rate, -1.0), 1.0))
        drum = (w.viscous * rate + w.mass * accel) / stiffness if stiffness > 0.0 else 0.0
        return friction + drum

    def carried(self, cable_speed: float) -> float:
        """The force (N) that turns the drum at ``cable_speed`` (m/s, + paying out) against
        its friction: what a cable whose exit point moves (its base driving) needs beyond its
        tension, so that the tension holds instead of the cable going slack or snatching
        (issue 31: a 2.6 m cable of 5e5 N stiffness, shortened at 0.25 m/s, lost its 30 N in
        under 1 ms)."""
        w = self.winch
        if abs(cable_speed) < CARRIED_SPEED:
            return 0.0
        return -math.copysign(w.coulomb, cable_speed) - w.viscous * cable_speed

    def step(self, reference: float, tension: float, dt: float, rate: float = 0.0,
             accel: float = 0.0, stiffness: float = 0.0, to_go: float = 0.0,
             cable_speed: float = 0.0) -> float:
        """One loop period: the motor current (A) for the reference tension (N), its rate
        (N/s) and change (N/s^2), the measured tension (N), the cable's stiffness (N/m;
        0: no drum feed-forward) and the speed its exit point's motion asks of the drum
        (m/s, + paying out; :meth:`carried`)."""
        g = self.gains
        dt = min(max(dt, 1e-5), 0.05)  # a late frame must not blow up the derivative
        if self._filtered is None:
            self._filtered = tension
        alpha = 1.0 - math.exp(-2.0 * math.pi * g.filter_hz * dt)
        previous = self._filtered
        self._filtered += alpha * (tension - self._filtered)
        self._rate = (self._filtered - previous) / dt
        self._history.append(reference)
        error = self._history[0] - tension
        limit = self.current_limit * self.newtons_per_amp
        if g.ki > 0.0:
            self._integral = min(max(self._integral + g.ki * error * dt, -limit), limit)
        force = reference + self.feed_forward(error, rate, accel, stiffness, dt, to_go) + \
            g.kp * error + self._integral - g.kd * self._rate + self.carried(cable_speed)
        current = force / self.newtons_per_amp
        return min(max(current, -self.current_limit), self.current_limit)


def tension_from_current(drive: Drive, current: float, cable_speed: float,
                         cable_accel: float = 0.0) -> float:
    """A proprioceptive tension estimate (N) from the motor current (A), the cable's speed
    (m/s, positive paying out) and its acceleration (m/s^2), for a module without a load
    cell: the drum's balance ``T = F_motor + friction + m_eff s''``, the motor's pull
    ``kt i ratio / r`` plus the friction that opposes the drum's motion (viscous, and Coulomb
    once it slides; inside the stiction band the friction is anywhere within +-Coulomb, so the
    estimate is off by up to that) plus what accelerates the drum's reflected mass."""
    force = current * drive.newtons_per_amp()
    if abs(cable_speed) > drive.stiction_band:
        force += math.copysign(drive.friction_coulomb, cable_speed)
    return force + drive.friction_viscous * cable_speed + drive.reflected_mass() * cable_accel


class TensionFromCurrent:
    """:func:`tension_from_current` over a module's frames, the cable's acceleration the
    backward difference of its speed between frames. Unfiltered on purpose: a filter's lag
    of even 1 ms costs more than the noise (the drum's speed changes within a few frames at
    every stick and slip); a 12-bit MIT speed step (about 1 mm/s of cable) is 0.6 N of
    ``m_eff s''`` at 1 kHz."""

    def __init__(self, drive: Drive) -> None:
        self.drive = drive
        self.accel = 0.0
        self._speed: float | None = None

    def update(self, current: float, cable_speed: float, dt: float) -> float:
        """The tension estimate (N) for one frame, ``dt`` s after the one before."""
        if self._speed is not None and dt > 0.0:
            self.accel = (cable_speed - self._speed) / dt
        self._speed = cable_speed
        return tension_from_current(self.drive, current, cable_speed, self.accel)


class SetpointGuard:
    """What a module does to a setpoint's tension before tracking it: clamp to
    ``[t_min, t_max]``, and shape it: its rate within ``rate_max`` (N/s) and, for a move (a
    setpoint that jumps more than ``move`` N from the one before), the rate's change within
    ``accel_max`` (N/s^2; 0: no limit), slowing down in time to arrive without overshoot
    (``moving`` until it arrives). The QP's stream of small changes passes within the rate
    limit only: an S-curve on each would lag the coordinator's pose loop by several of its
    cycles (6 ms for 1 N at 1e5 N/s^2), which set the 8-cable spatial rig's payload
    swinging and its cables slack. The shaped reference is ``tracked``, its rate ``rate``,
    its change ``accel``."""

    def __init__(self, t_min: float, t_max: float, rate_max: float,
                 accel_max: float = 0.0, move: float = 0.0) -> None:
        if not 0.0 <= t_min <= t_max:
            raise ValueError(f"need 0 <= t_min <= t_max, got {t_min}, {t_max}")
        self.t_min, self.t_max, self.rate_max = t_min, t_max, rate_max
        self.accel_max = accel_max
        self.move = move
        self.tracked = t_min
        self.rate = 0.0
        self.accel = 0.0
        self.moving = False  # a move is under way: shaped until it arrives
        self._wanted = t_min  # the setpoint before

    def start_from(self, tension: float) -> None:
        """Shape from ``tension`` at rest on (bumpless: from what the module holds now)."""
        self.tracked = self._wanted = min(max(tension, self.t_min), self.t_max)
        self.rate = self.accel = 0.0
        self.moving = False

    def track(self, wanted: float, dt: float) -> float:
        """The reference to track this period, moving toward ``wanted`` within the limits."""
        dt = max(dt, 0.0)
        target = min(max(wanted, self.t_min), self.t_max)
        left = target - self.tracked
        if abs(target - self._wanted) > self.move:
            self.moving = True
        self._wanted = target
        shaped = self.accel_max > 0.0 and dt > 0.0 and self.moving
        if not shaped:
            step = min(max(left, -self.rate_max * dt), self.rate_max * dt)
            rate = step / dt if dt else 0.0
        else:
            # the fastest rate from which the reference still stops at the target
            stopping = math.sqrt(2.0 * self.accel_max * abs(left))
            wanted_rate = math.copysign(min(self.rate_max, stopping), left)
            dv = self.accel_max * dt
            rate = self.rate + min(max(wanted_rate - self.rate, -dv), dv)
            step = rate * dt
            if step * left >= 0.0 and abs(step) >= abs(left):
                step, rate = left, 0.0  # arrives within this period
        # an arrival stops the rate within one period: as a change, the rate over that
        # period, which the drum's feed-forward turns into the kick that stops the drum. A
        # setpoint that wobbles toward the reference makes such arrivals of millions of
        # N/s^2 (seen over CAN at 500 Hz: kicks of 200 N, the drum set ringing); the change
        # reported stays within ARRIVAL_ACCEL times accel_max
        if shaped:
            most = ARRIVAL_ACCEL * self.accel_max
            self.accel = min(max((rate - self.rate) / dt, -most), most)
        else:
            self.accel = 0.0  # unshaped: its changes are steps, not a change to feed forward
        self.rate = rate
        self.tracked += step
        if self.tracked == target:
            self.moving = False
        return self.tracked
