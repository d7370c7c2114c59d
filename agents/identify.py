"""Identify a module's winch on the module, over its hardware backend: the fits (pure) and
the procedures that make the data for them (:func:`identify`, over any
:class:`agents.hardware.Hardware`).

With the cable **tied** to a fixed point the drum all but stalls: a slow triangle of pull
moves it only by the cable's stretch, and the load cell against the motor's current gives the
newtons per amp (the slope), the Coulomb friction (half the gap between the rising and the
falling branch) and the breakaway force (the most the stuck drum held at a turn). With the
cable **slack** (unhooked) the load cell reads nothing and the drum turns freely: held at
steady speeds in both directions, the current it takes is its friction, Coulomb plus viscous
(in newtons through the newtons per amp). Both give the current lag: the drive's measured
current against the commanded one, a first-order lag after a dead time of whole periods.

The stiction band (the speed under which a stuck drum stays stuck) shows only where the
breakaway force exceeds the Coulomb force: a drum that needs no more to start than to keep
moving slides steadily at any speed it is driven at, and the band decides nothing. The slack
procedure drives the drum ever slower (bisection) and reports the band where the drum sticks,
or that it did not stick down to the slowest speed tried (nothing to write).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from agents.hardware import Command, Frame, Hardware
from schemas.rig import ModuleSpec

CABLES = ("tied", "slack")
SETTLE = 0.15  # s of each plateau not judged (the speed loop settling)


@dataclass(frozen=True, slots=True)
class Estimate:
    """One identified parameter: its value and one standard deviation, in SI, and the rig
    file's setting it is written to (empty: reported only)."""

    name: str
    value: float
    sigma: float
    unit: str
    setting: str = ""

    def line(self) -> str:
        """``name: value +- sigma unit``."""
        return f"{self.name}: {self.value:.4g} +- {self.sigma:.2g} {self.unit}"


@dataclass
class Identified:
    """What a procedure found: the estimates, each fit's RMS residual, and what it says."""

    cable: str
    estimates: dict[str, Estimate] = field(default_factory=dict)
    residuals: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def add(self, estimate: Estimate) -> None:
        self.estimates[estimate.name] = estimate


@dataclass
class Record:
    """What a procedure drove and saw, one row a frame: the hardware's time (s), the
    commanded current (A, the one in force when the frame came), and the frame."""

    t: list[float] = field(default_factory=list)
    commanded: list[float] = field(default_factory=list)
    frames: list[Frame] = field(default_factory=list)

    def arrays(self) -> tuple[np.ndarray, ...]:
        """t, commanded, measured current, tension reading, drum speed (rad/s)."""
        f = self.frames
        return (np.array(self.t), np.array(self.commanded), np.array([x.current for x in f]),
                np.array([x.load_cell for x in f]), np.array([x.drum_speed for x in f]))


# ---------------------------------------------------------------- fits (pure)


def _lstsq(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Least squares: the solution, its standard deviations and the RMS residual."""
    x, *_ = np.linalg.lstsq(a, b, rcond=None)
    residual = b - a @ x
    dof = max(len(b) - a.shape[1], 1)
    s2 = float(residual @ residual) / dof
    cov = s2 * np.linalg.pinv(a.T @ a)
    return x, np.sqrt(np.maximum(np.diag(cov), 0.0)), math.sqrt(s2)


def fit_tied(current: np.ndarray, tension: np.ndarray, cable_speed: np.ndarray,
             sliding: float) -> tuple[Estimate, Estimate, Estimate, float]:
    """Newtons per amp, Coulomb friction and breakaway force from a tied cable's load cell
    against the current: where the drum slides (``|speed| > sliding`` m/s) ``T = npa i -
    F_c sign(-v) + c`` (reeling in, ``v < 0``, the motor pulls through the friction); where it
    is stuck, ``|T - npa i - c|`` is what the static friction holds, the breakaway its most.
    The RMS residual of the sliding fit last."""
    moving = np.abs(cable_speed) > sliding
    if moving.sum() < 20 or len(set(np.sign(cable_speed[moving]))) < 2:
        raise ValueError("the drum hardly moved in one direction or both: is the cable tied "
                         "to a fixed point, and the pull large enough?")
    a = np.column_stack([current[moving], np.sign(cable_speed[moving]),
                         np.ones(int(moving.sum()))])
    (npa, coulomb, offset), (s_npa, s_c, _), rms = _lstsq(a, tension[moving])
    if npa <= 0.0:
        raise ValueError(f"the load cell falls as the motor pulls (slope {npa:.3g} N/A): "
                         "check the motor's direction and the load cell's sign (hw check)")
    held = np.abs(tension[~moving] - npa * current[~moving] - offset)
    breakaway = max(float(np.percentile(held, 99.5)) if held.size else coulomb, coulomb)
    return (Estimate("newtons per amp", float(npa), float(s_npa), "N/A"),
            Estimate("Coulomb friction", float(coulomb), float(s_c), "N", "friction_coulomb"),
            Estimate("breakaway force", breakaway, rms, "N", "friction_breakaway"), rms)


def fit_slack(speeds: np.ndarray, forces: np.ndarray) -> tuple[Estimate, Estimate, float]:
    """Coulomb and viscous friction from a free drum's steady plateaus: the force the motor
    gives (N at the cable, against the motion) at each steady cable speed (m/s),
    ``F = F_c sign(v) + b v``. The RMS residual last."""
    if len(speeds) < 4 or len(set(np.sign(speeds))) < 2:
        raise ValueError("need steady speeds in both directions")
    a = np.column_stack([np.sign(speeds), speeds])
    (coulomb, viscous), (s_c, s_b), rms = _lstsq(a, forces)
    return (Estimate("Coulomb friction", float(coulomb), float(s_c), "N", "friction_coulomb"),
            Estimate("viscous friction", float(viscous), float(s_b), "N*s/m",
                     "friction_viscous"), rms)


def fit_lag(t: np.ndarray, commanded: np.ndarray, measured: np.ndarray,
            max_delay: int = 8) -> tuple[Estimate, int, float]:
    """The current loop's first-order lag (s) after a dead time of whole frames: for each
    dead time ``d``, ``i[k+1] - i[k] = alpha (c[k-d] - i[k])`` by least squares; the dead
    time with the least residual wins. The lag, the dead time (frames) and the RMS residual."""
    h = float(np.median(np.diff(t)))
    best: tuple[float, int, float, float] | None = None
    for d in range(max_delay + 1):
        n = len(measured) - 1
        k = np.arange(d, n)
        drive = commanded[k - d] - measured[k]
        step = measured[k + 1] - measured[k]
        if not np.any(np.abs(drive) > 1e-6):
            continue
        (alpha,), (s_alpha,), rms = _lstsq(drive[:, None], step)
        if 0.0 < alpha < 1.0 and (best is None or rms < best[3]):
            best = (float(alpha), d, float(s_alpha), rms)
    if best is None:
        raise ValueError("the measured current does not follow the command")
    alpha, d, s_alpha, rms = best
    lag = -h / math.log(1.0 - alpha)
    s_lag = h * s_alpha / ((1.0 - alpha) * math.log(1.0 - alpha) ** 2)
    return Estimate("current lag", lag, s_lag, "s", "current_lag"), d, rms


# ---------------------------------------------------------------- procedures


def _run(hw: Hardware, seconds: float, policy: Callable[[Frame, float], float],
         record: Record, brake: bool = False) -> None:
    """Drive the hardware for ``seconds`` of its own clock: each frame, ``policy(frame,
    t)`` gives the current (A); every frame is recorded (bounded: a silent backend ends it
    after 1 s without frames)."""
    start: float | None = None
    current = 0.0
    silent_since = time.monotonic()
    for _ in range(int(seconds * 20_000) + 1000):
        frame = hw.read(0.1)
        if frame is None:
            if time.monotonic() - silent_since > 1.0:
                raise RuntimeError("the module's hardware sends no frames")
            continue
        silent_since = time.monotonic()
        if frame.fault:
            raise RuntimeError(f"the module reports a fault: {frame.fault}")
        start = frame.t if start is None else start
        t = frame.t - start
        if t >= seconds:
            return
        record.t.append(frame.t)
        record.commanded.append(current)
        record.frames.append(frame)
        current = policy(frame, t)
        hw.write(Command(current, brake))


def _triangle(lo: float, hi: float, rate: float) -> Callable[[float], float]:
    """A triangle between ``lo`` and ``hi`` at ``rate`` per second, starting at ``lo``."""
    half = (hi - lo) / rate

    def at(t: float) -> float:
        phase = t % (2.0 * half)
        return lo + rate * (phase if phase < half else 2.0 * half - phase)
    return at


def identify_tied(hw: Hardware, spec: ModuleSpec, cycles: int = 4,
                  rate: float = 800.0) -> Identified:
    """The tied procedure: a triangle of pull between twice the friction and 40 % of
    ``t_max`` (by the rig file's newtons per amp) at ``rate`` N/s, ``cycles`` times."""
    d = spec.drive
    npa0 = d.newtons_per_amp()
    lo = max(2.0 * d.friction_coulomb, spec.t_min)
    hi = max(0.4 * spec.t_max, lo + 4.0 * d.friction_coulomb)
    out = Identified("tied")
    record = Record()
    _run(hw, 0.3, lambda f, t: lo / npa0, record)  # take up and settle at the low pull
    check = Record()
    wave = _triangle(lo, hi, rate)
    _run(hw, cycles * 2.0 * (hi - lo) / rate, lambda f, t: wave(t) / npa0, check)
    t, commanded, current, reading, speed = check.arrays()
    tension = np.array([spec.tension_of(r) for r in reading])
    cable_speed = speed * d.drum_radius
    travel = float(np.ptp(np.cumsum(cable_speed) * np.median(np.diff(t))))
    stretch = (hi - lo) / spec.cable_ea * 5.0  # five metres of cable at the most
    if travel > max(10.0 * stretch, 0.05):
        raise ValueError(f"the drum paid out and in {travel * 100:.0f} cm under the pull: "
                         "the cable is not tied to a fixed point")
    sliding = 2.0 * d.stiction_band
    npa, coulomb, breakaway, rms = fit_tied(current, tension, cable_speed, sliding)
    for e in (npa, coulomb, breakaway):
        out.add(e)
    out.residuals["load cell against current (sliding)"] = rms
    lag, dead, lag_rms = fit_lag(t, commanded, current)
    out.add(lag)
    out.residuals["current loop"] = lag_rms
    out.notes.append(f"pull {lo:.0f}-{hi:.0f} N at {rate:.0f} N/s, {cycles} cycles; the drum "
                     f"moved {travel * 1000:.1f} mm at most; the drive answers "
                     f"{dead} frame(s) after a command")
    return out


def _speed_policy(target: float, spec: ModuleSpec, npa: float, coulomb: float,
                  viscous: float) -> Callable[[Frame, float], float]:
    """A PI speed loop on the free drum (cable speed ``target`` m/s, positive paying out)
    with the friction as feed-forward; the current (A)."""
    d = spec.drive
    mass = d.reflected_mass()
    kp, ki = mass / 0.01, mass / 0.01 / 0.03
    state = {"integral": 0.0}

    def policy(frame: Frame, t: float) -> float:
        v = frame.drum_speed * d.drum_radius
        error = target - v
        state["integral"] += ki * error * 0.001
        # the motor pulls in with a positive current: paying out needs a negative one
        force = -(math.copysign(coulomb, target) + viscous * target) - kp * error - \
            state["integral"]
        return min(max(force / npa, -d.current_limit), d.current_limit)
    return policy


def identify_slack(hw: Hardware, spec: ModuleSpec, npa: float | None = None,
                   speeds: tuple[float, ...] = (0.05, 0.1, 0.2, 0.3),
                   hold: float = 0.5) -> Identified:
    """The slack procedure: the free drum held at each of ``speeds`` (m/s) both ways for
    ``hold`` s; the friction from the current it takes (through ``npa``, the tied
    procedure's newtons per amp, else the rig file's), then the stiction band by bisection on
    the slowest speed the drum keeps steadily."""
    d = spec.drive
    npa = npa or d.newtons_per_amp()
    out = Identified("slack")
    record = Record()
    _run(hw, 0.2, lambda f, t: 0.0, record)
    zero = float(np.mean([spec.tension_of(f.load_cell) for f in record.frames]))
    if abs(zero) > max(5.0, 0.05 * spec.t_max):
        raise ValueError(f"the load cell reads {zero:+.1f} N with no pull: the cable is not "
                         "slack (unhook it), or the load cell's zero is off (hw "
                         "calibrate-load-cell)")
    plateau_v, plateau_f = [], []
    everything = Record()
    for v in [s * sign for s in speeds for sign in (1.0, -1.0)]:
        rec = Record()
        _run(hw, hold, _speed_policy(v, spec, npa, d.friction_coulomb, d.friction_viscous),
             rec)
        t, commanded, current, _, speed = rec.arrays()
        keep = (t - t[0]) > SETTLE
        measured = speed[keep] * d.drum_radius
        if np.any(np.sign(measured) != np.sign(v)):
            raise ValueError(f"the drum did not keep {v:+.2f} m/s (it read "
                             f"{measured.min():+.3f}..{measured.max():+.3f}): is the cable "
                             "slack, and the drum free?")
        plateau_v.append(float(measured.mean()))
        plateau_f.append(float(-npa * current[keep].mean()))
        everything.t += rec.t
        everything.commanded += rec.commanded
        everything.frames += rec.frames
    coulomb, viscous, rms = fit_slack(np.array(plateau_v), np.array(plateau_f))
    out.add(coulomb)
    out.add(viscous)
    out.residuals["friction against speed (plateaus)"] = rms
    t, commanded, current, _, _ = everything.arrays()
    segments = np.flatnonzero(np.diff(t) > 0.5 * max(np.median(np.diff(t)), 1e-6) * 10)
    first = slice(0, int(segments[0]) + 1 if segments.size else len(t))
    lag, _, lag_rms = fit_lag(t[first], commanded[first], current[first])
    out.add(lag)
    out.residuals["current loop"] = lag_rms
    band = _stiction_band(hw, spec, npa, coulomb.value, viscous.value)
    if band is None:
        out.notes.append(
            "stiction band: the drum slid steadily down to 1 mm/s: its breakaway force is "
            "its Coulomb force, and the band decides nothing (the rig file's is kept)")
    else:
        out.add(band)
    out.notes.append("plateaus " + ", ".join(f"{v * 1000:+.0f} mm/s: {f:+.1f} N" for v, f in
                                             zip(plateau_v, plateau_f, strict=True)))
    return out


def _sticks(hw: Hardware, spec: ModuleSpec, target: float, npa: float, coulomb: float,
            viscous: float) -> bool:
    """Whether the free drum, driven at ``target`` m/s, stops on the way (a frame at rest
    after the speed loop's settling)."""
    rec = Record()
    _run(hw, 0.4, _speed_policy(target, spec, npa, coulomb, viscous), rec)
    t, _, _, _, speed = rec.arrays()
    keep = (t - t[0]) > SETTLE
    return bool(np.any(np.abs(speed[keep] * spec.drive.drum_radius) < 0.1 * abs(target)))


def _stiction_band(hw: Hardware, spec: ModuleSpec, npa: float, coulomb: float,
                   viscous: float, lo: float = 0.001, hi: float = 0.05,
                   iterations: int = 7) -> Estimate | None:
    """The stiction band by bisection (geometric) between ``lo`` and ``hi`` m/s on whether
    the drum sticks; None if it does not stick even at ``lo``."""
    if not _sticks(hw, spec, lo, npa, coulomb, viscous):
        return None
    if _sticks(hw, spec, hi, npa, coulomb, viscous):
        raise ValueError(f"the drum sticks even at {hi * 1000:.0f} mm/s: is it free?")
    for _ in range(iterations):
        mid = math.sqrt(lo * hi)
        if _sticks(hw, spec, mid, npa, coulomb, viscous):
            lo = mid
        else:
            hi = mid
    value = math.sqrt(lo * hi)
    return Estimate("stiction band", value, (hi - lo) / 2.0, "m/s", "stiction_band")


def torque_constant(spec: ModuleSpec, newtons_per_amp: float) -> float:
    """The torque constant (N m/A) that gives ``newtons_per_amp`` with the module's drum
    radius and belt ratio (what the rig file holds)."""
    d = spec.drive
    return newtons_per_amp * d.drum_radius / d.belt_ratio
