"""A module's tension loop and setpoint guard: pure, no I/O.

The tension loop is the paper's: a PID on the load-cell error plus a current feed-forward of the
commanded tension, in force units at the cable, turned into motor current by the drive's
newtons per amp. The guard clamps every setpoint to the module's ``[Tmin, Tmax]`` and its tension
rate limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from schemas.rig import Drive


@dataclass(frozen=True, slots=True)
class TensionGains:
    """PID gains in force units: ``kp`` (N/N), ``ki`` (1/s), ``kd`` (s), and the cut-off of the
    low-pass filter on the measured tension that the derivative acts on (Hz)."""

    kp: float
    ki: float
    kd: float
    filter_hz: float


class TensionController:
    """PID plus feed-forward: ``current = (T_cmd + kp e + ki integral(e) - kd dT/dt) / (N/A)``.

    The derivative acts on the filtered measurement (no kick on setpoint steps); the integral is
    clamped so that the command stays within the current limit (no wind-up).
    """

    def __init__(self, gains: TensionGains, newtons_per_amp: float, current_limit: float) -> None:
        if newtons_per_amp <= 0.0 or current_limit <= 0.0:
            raise ValueError("newtons_per_amp and current_limit must be > 0")
        self.gains = gains
        self.newtons_per_amp = newtons_per_amp
        self.current_limit = current_limit
        self._integral = 0.0
        self._filtered: float | None = None
        self._rate = 0.0

    def reset(self) -> None:
        """Forget the integral and the filter (after the drum was locked)."""
        self._integral = 0.0
        self._filtered = None
        self._rate = 0.0

    def step(self, tension_cmd: float, tension: float, dt: float) -> float:
        """One loop period: the motor current (A) for the commanded and measured tension (N)."""
        g = self.gains
        dt = min(max(dt, 1e-5), 0.05)  # a late frame must not blow up the derivative
        if self._filtered is None:
            self._filtered = tension
        alpha = 1.0 - math.exp(-2.0 * math.pi * g.filter_hz * dt)
        previous = self._filtered
        self._filtered += alpha * (tension - self._filtered)
        self._rate = (self._filtered - previous) / dt
        error = tension_cmd - tension
        limit = self.current_limit * self.newtons_per_amp
        if g.ki > 0.0:
            self._integral = min(max(self._integral + g.ki * error * dt, -limit), limit)
        force = tension_cmd + g.kp * error + self._integral - g.kd * self._rate
        current = force / self.newtons_per_amp
        return min(max(current, -self.current_limit), self.current_limit)


def tension_from_current(drive: Drive, current: float, cable_speed: float) -> float:
    """A proprioceptive tension estimate (N) from the motor current (A) and the cable's speed
    (m/s, positive paying out), for a module without a load cell: the drum's balance
    ``T = F_motor + friction``, the motor's pull ``kt i ratio / r`` plus the friction that
    opposes the drum's motion (viscous, and Coulomb once it slides; inside the stiction band
    the friction is anywhere within +-Coulomb, so the estimate is off by up to that)."""
    force = current * drive.newtons_per_amp()
    if abs(cable_speed) > drive.stiction_band:
        force += math.copysign(drive.friction_coulomb, cable_speed)
    return force + drive.friction_viscous * cable_speed


class SetpointGuard:
    """What a module does to a setpoint's tension before tracking it: clamp to
    ``[t_min, t_max]``, and limit the tension rate (``rate_max`` N/s) from what it tracks."""

    def __init__(self, t_min: float, t_max: float, rate_max: float) -> None:
        if not 0.0 <= t_min <= t_max:
            raise ValueError(f"need 0 <= t_min <= t_max, got {t_min}, {t_max}")
        self.t_min, self.t_max, self.rate_max = t_min, t_max, rate_max
        self.tracked = t_min

    def start_from(self, tension: float) -> None:
        """Rate-limit from ``tension`` on (bumpless: from what the module holds now)."""
        self.tracked = min(max(tension, self.t_min), self.t_max)

    def track(self, wanted: float, dt: float) -> float:
        """The tension to track this period, moving toward ``wanted`` within the limits."""
        target = min(max(wanted, self.t_min), self.t_max)
        step = self.rate_max * max(dt, 0.0)
        self.tracked += min(max(target - self.tracked, -step), step)
        return self.tracked
