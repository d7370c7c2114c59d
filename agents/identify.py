"""Identify a module's winch on the module, over its hardware backend: the fits (pure) and
the procedures that make the data for them (:func:`identify_tied`, :func:`identify_slack`,
:func:`load_cell_zero` and :func:`load_cell_scale`, over any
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
procedure slows the turning drum to a stop under a speed loop, a few times, and reports the
speed at which it stuck, or that it never stuck before the loop's own stop (nothing to write);
its breakaway comes from a slow ramp of force on the still drum.

The load cell's zero is its reading with the cable slack and the drum braked; its scale, with
a weighed mass hanging from the cable, held still by the motor and then lifted and lowered:
the current says the tension too, and the two must agree (:func:`load_cell_scale`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from agents.hardware import Command, Frame, Hardware
from schemas.rig import GRAVITY, ModuleSpec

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
    against the current: where the drum slides (``|speed| > sliding`` m/s) ``T = npa i +
    F_c sign(v) + c`` (reeling in, ``v < 0``, the motor pulls through the friction); where it
    is stuck, ``|T - npa i - c|`` is what the static friction holds, and the breakaway is
    what it held in its last frame at rest each time it broke away (sliding within five
    frames). The RMS residual of the sliding fit last."""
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
    held = np.abs(tension - npa * current - offset)
    stuck = np.abs(cable_speed) < 0.25 * sliding
    ahead = np.lib.stride_tricks.sliding_window_view(np.append(moving, [False] * 5), 5)
    starts = np.flatnonzero(stuck[:-1] & ~stuck[1:] & ahead[1:len(stuck)].any(axis=1))
    if starts.size >= 2:
        held_at = held[starts]
        breakaway = Estimate("breakaway force", max(float(np.median(held_at)), float(coulomb)),
                             float(np.std(held_at) / math.sqrt(starts.size)) + rms, "N",
                             "friction_breakaway")
    else:
        breakaway = Estimate("breakaway force", float(coulomb), float(s_c), "N",
                             "friction_breakaway")
    return (Estimate("newtons per amp", float(npa), float(s_npa), "N/A"),
            Estimate("Coulomb friction", float(coulomb), float(s_c), "N", "friction_coulomb"),
            breakaway, rms)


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
            limit: float = math.inf, max_delay: int = 8) -> tuple[Estimate, int, float]:
    """The current loop's first-order lag (s) after a dead time of whole frames: for each
    dead time ``d``, ``i[k+1] - i[k] = alpha (c[k-d] - i[k])`` by least squares over the
    commands within the drive's current ``limit``; the dead time with the least residual
    wins. The lag, the dead time (frames) and the RMS residual. Steps of current tell the
    lag from the dead time; a ramp does not."""
    h = float(np.median(np.diff(t)))
    best: tuple[float, int, float, float] | None = None
    for d in range(max_delay + 1):
        n = len(measured) - 1
        k = np.arange(d, n)
        k = k[np.abs(commanded[k - d]) < limit]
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
    edges = _edge_fractions(commanded, measured, limit, max_delay)
    if len(edges) >= 3:  # each step on its own: a bus's jitter of a frame spoils only its own
        alpha = float(np.median(edges))
        s_alpha = float(np.std(edges) / math.sqrt(len(edges)))
    if not 0.0 < alpha < 1.0:
        raise ValueError("the measured current does not follow the command")
    lag = -h / math.log(1.0 - alpha)
    s_lag = h * s_alpha / ((1.0 - alpha) * math.log(1.0 - alpha) ** 2)
    return Estimate("current lag", lag, s_lag, "s", "current_lag"), d, rms


def _edge_fractions(commanded: np.ndarray, measured: np.ndarray, limit: float,
                    max_delay: int) -> list[float]:
    """For each step of the command (within ``limit``): the fraction of the way to it that
    the measured current moves in its first frame of moving, which for a first-order lag is
    ``alpha`` whatever the dead time before it."""
    out = []
    for k in (np.flatnonzero(np.abs(np.diff(commanded)) > 1e-6) + 1).tolist():
        target, size = commanded[k], commanded[k] - commanded[k - 1]
        if abs(target) >= limit:
            continue
        for j in range(k, min(k + max_delay + 1, len(measured) - 1)):
            moved = measured[j + 1] - measured[j]
            if moved * size > 0.1 * size * size:  # moving toward it (each frame of a first-
                # order lag moves the same fraction of what is left: any frame will do)
                gap = target - measured[j]
                if gap * size > 0.0:
                    out.append(float(moved / gap))
                break
    return out


# ---------------------------------------------------------------- procedures


def _run(hw: Hardware, seconds: float, policy: Callable[[Frame, float], float],
         brake: bool = False) -> Record:
    """Drive the hardware for ``seconds`` of its own clock: each frame, ``policy(frame,
    t)`` gives the current (A); every frame is recorded (bounded: a silent backend ends it
    after 1 s without frames)."""
    record = Record()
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
            break
        record.t.append(frame.t)
        record.commanded.append(current)
        record.frames.append(frame)
        current = policy(frame, t)
        hw.write(Command(current, brake))
    return record


def _triangle(lo: float, hi: float, rate: float) -> Callable[[float], float]:
    """A triangle between ``lo`` and ``hi`` at ``rate`` per second, starting at ``lo``."""
    half = (hi - lo) / rate

    def at(t: float) -> float:
        phase = t % (2.0 * half)
        return lo + rate * (phase if phase < half else 2.0 * half - phase)
    return at


def _current_steps(hw: Hardware, spec: ModuleSpec, base: float, step: float,
                   out: Identified, period: float = 0.02, seconds: float = 0.3) -> int:
    """Steps of current between ``base`` and ``base + step`` (A), ``period`` s each: the
    current lag fitted into ``out``; the dead time (frames) returned."""
    rec = _run(hw, seconds, lambda f, t: base + (step if int(t / period) % 2 else 0.0))
    # the first frames may still answer the command before these
    t, commanded, current, _, _ = (a[10:] for a in rec.arrays())
    lag, dead, rms = fit_lag(t, commanded, current, spec.drive.current_limit)
    out.add(lag)
    out.residuals["current loop"] = rms
    return dead


def identify_tied(hw: Hardware, spec: ModuleSpec, cycles: int = 4,
                  rate: float = 800.0) -> Identified:
    """The tied procedure: a triangle of pull between twice the friction and 40 % of
    ``t_max`` (by the rig file's newtons per amp) at ``rate`` N/s, ``cycles`` times, then
    steps of current on the low pull for the current lag."""
    d = spec.drive
    npa0 = d.newtons_per_amp()
    lo = max(2.0 * d.friction_coulomb, spec.t_min)
    hi = max(0.4 * spec.t_max, lo + 4.0 * d.friction_coulomb)
    out = Identified("tied")
    _run(hw, 0.3, lambda f, t: lo / npa0)  # take up and settle at the low pull
    wave = _triangle(lo, hi, rate)
    rec = _run(hw, cycles * 2.0 * (hi - lo) / rate, lambda f, t: wave(t) / npa0)
    t, _, current, reading, speed = rec.arrays()
    tension = np.array([spec.tension_of(r) for r in reading])
    cable_speed = speed * d.drum_radius
    travel = float(np.ptp(np.cumsum(cable_speed) * np.median(np.diff(t))))
    stretch = (hi - lo) / spec.cable_ea * 5.0  # five metres of cable at the most
    if travel > max(10.0 * stretch, 0.05):
        raise ValueError(f"the drum paid out and in {travel * 100:.0f} cm under the pull: "
                         "the cable is not tied to a fixed point")
    npa, coulomb, breakaway, rms = fit_tied(current, tension, cable_speed,
                                            2.0 * d.stiction_band)
    for e in (npa, coulomb, breakaway):
        out.add(e)
    out.residuals["load cell against current (sliding)"] = rms
    dead = _current_steps(hw, spec, lo / npa0, d.friction_coulomb / npa0, out)
    out.notes.append(f"pull {lo:.0f}-{hi:.0f} N at {rate:.0f} N/s, {cycles} cycles; the drum "
                     f"moved {travel * 1000:.1f} mm at most; the drive answers "
                     f"{dead} frame(s) after a command")
    return out


class _SpeedLoop:
    """A PI speed loop on the drum (cable speed ``target`` m/s, positive paying out) with
    the friction (``coulomb`` N and ``viscous`` N s/m) and, with ``load``, the load cell's
    tension as feed-forward: called with a frame, the current (A)."""

    def __init__(self, target: float, spec: ModuleSpec, npa: float, coulomb: float,
                 viscous: float, load: bool = True) -> None:
        self.target, self.spec, self.npa = target, spec, npa
        self.coulomb, self.viscous, self.load = coulomb, viscous, load
        mass = spec.drive.reflected_mass()
        self.kp, self.ki = mass / 0.005, mass / 0.005 / 0.02
        self.integral = 0.0
        self.t = math.nan

    def __call__(self, frame: Frame, t: float) -> float:
        d = self.spec.drive
        error = self.target - frame.drum_speed * d.drum_radius
        if self.t == self.t:  # not the first frame
            self.integral += self.ki * error * (frame.t - self.t)
        self.t = frame.t
        # m s'' = T - F_motor - friction: the motor's force (positive reels in)
        tension = self.spec.tension_of(frame.load_cell) if self.load else 0.0
        force = tension - math.copysign(self.coulomb, self.target) - \
            self.viscous * self.target - self.kp * error - self.integral
        return min(max(force / self.npa, -d.current_limit), d.current_limit)



def _plateau(hw: Hardware, spec: ModuleSpec, target: float, npa: float, coulomb: float,
             viscous: float, seconds: float, steady: bool = True) -> tuple[float, float]:
    """The free drum held at ``target`` m/s for ``seconds``: its mean cable speed and the
    mean force against the motion (``-npa i``, N: the slack cable pulls nothing, and the load
    cell's noise is left out) over the plateau's second half (``steady``: a ValueError if the
    drum stopped or turned back in it)."""
    rec = _run(hw, seconds, _SpeedLoop(target, spec, npa, coulomb, viscous, load=False))
    t, _, current, _, speed = rec.arrays()
    keep = (t - t[0]) > 0.5 * seconds
    measured = speed[keep] * spec.drive.drum_radius
    if steady and np.any(np.sign(measured) != np.sign(target)):
        raise ValueError(f"the drum did not keep {target * 1000:+.0f} mm/s (it read "
                         f"{measured.min() * 1000:+.1f}..{measured.max() * 1000:+.1f}): is "
                         "the cable slack, and the drum free?")
    return float(measured.mean()), float(np.mean(-npa * current[keep]))


def identify_slack(hw: Hardware, spec: ModuleSpec, npa: float | None = None,
                   speeds: tuple[float, ...] = (0.05, 0.1, 0.2, 0.3),
                   hold: float = 0.5) -> Identified:
    """The slack procedure: the free drum held at each of ``speeds`` (m/s) both ways for
    ``hold`` s: the Coulomb and viscous friction from the force it takes (through ``npa``,
    the tied procedure's newtons per amp, else the rig file's); a slow rise of pull from
    rest, each way twice: the breakaway force; four coast-downs: the stiction band (the
    speed at which the drum stops short); steps of current with the drum stuck: the
    current lag."""
    d = spec.drive
    npa = npa or d.newtons_per_amp()
    out = Identified("slack")
    rest = _run(hw, 0.2, lambda f, t: 0.0, brake=True)
    zero = float(np.mean([spec.tension_of(f.load_cell) for f in rest.frames]))
    if abs(zero) > max(5.0, 0.05 * spec.t_max):
        raise ValueError(f"the load cell reads {zero:+.1f} N with no pull: the cable is not "
                         "slack (unhook it), or the load cell's zero is off (hw "
                         "calibrate-load-cell)")
    plateaus = [_plateau(hw, spec, v, npa, d.friction_coulomb, d.friction_viscous, hold)
                for v in (s * sign for s in speeds for sign in (1.0, -1.0))]
    plateau_v = np.array([p[0] for p in plateaus])
    plateau_f = np.array([p[1] for p in plateaus])
    coulomb, viscous, rms = fit_slack(plateau_v, plateau_f)
    out.add(coulomb)
    out.add(viscous)
    out.residuals["friction against speed (plateaus)"] = rms
    fc, b = coulomb.value, viscous.value
    breaks = [_breakaway(hw, spec, npa, fc, sign) for sign in (1.0, -1.0, 1.0, -1.0)]
    held = float(np.mean(breaks))
    spread = float(np.std(breaks)) + rms
    out.add(Estimate("breakaway force", max(held, fc), spread, "N", "friction_breakaway"))
    band = _stiction_band(hw, spec, npa, fc, b)
    if band is not None:
        out.add(band)
    else:
        out.notes.append(f"stiction band: the drum slowed down to a standstill without "
                         f"stopping short (its breakaway {held:.1f} N against {fc:.1f} N "
                         "sliding): the band decides nothing here (not written)")
    dead = _current_steps(hw, spec, 0.0, 0.5 * fc / npa, out)
    out.notes.append("plateaus " + ", ".join(f"{v * 1000:+.0f} mm/s: {f:+.1f} N" for v, f in
                                             zip(plateau_v, plateau_f, strict=True)) +
                     f"; the drive answers {dead} frame(s) after a command")
    return out


def _breakaway(hw: Hardware, spec: ModuleSpec, npa: float, coulomb: float, sign: float,
               rate: float = 20.0) -> float:
    """The free drum's breakaway force (N), one way: from rest, a push (``sign`` > 0 pays
    out) rising from half its Coulomb force at ``rate`` N/s until the drum turns; what it
    held the frame before. The drum is let go as soon as it turns."""
    band = spec.drive.stiction_band
    _run(hw, 0.3, lambda f, t: 0.0)  # to rest
    state = {"force": 0.0, "moved": False}

    def policy(frame: Frame, t: float) -> float:
        if state["moved"] or abs(frame.drum_speed * spec.drive.drum_radius) > 2.0 * band:
            state["moved"] = True
            return 0.0
        state["force"] = abs(npa * frame.current)  # the slack cable pulls nothing
        return -sign * (0.5 * coulomb + rate * t) / npa

    _run(hw, 3.0 * coulomb / rate + 0.5, policy)
    if not state["moved"]:
        raise ValueError(f"the drum did not turn under {3.5 * coulomb:.0f} N: is it free?")
    return state["force"]


def _slow_down(hw: Hardware, spec: ModuleSpec, npa: float, coulomb: float, viscous: float,
               sign: float, start: float = 0.02, seconds: float = 1.0) -> float | None:
    """The speed (m/s) at which the free drum, held at ``start`` m/s (``sign`` > 0 paying
    out) and then slowed to a standstill over ``seconds`` by its speed loop, stops short (its
    speed falls in one frame by ten frames' slowing down and at least 0.2 mm/s, and under a
    third of what it was within three frames: the static friction took hold); None if it
    follows the slowing down to the end (no band to find)."""
    speed_loop = _SpeedLoop(sign * start, spec, npa, coulomb, viscous, load=False)
    state = {"last": 0.0, "band": math.nan, "before": 0.0, "frames": 0}
    drop = max(2e-4, 10.0 * start / seconds * 1e-3)  # ten frames' slowing down in one

    def policy(frame: Frame, t: float) -> float:
        v = frame.drum_speed * spec.drive.drum_radius
        slowing = t > 0.5
        if slowing and math.isnan(state["band"]):
            if state["frames"] and abs(v) < state["before"] / 3.0:
                state["band"] = state["before"]  # confirmed: it stopped
            elif state["frames"]:
                state["frames"] -= 1
            elif abs(state["last"]) - abs(v) > drop:  # a stop, if it lasts
                state["before"], state["frames"] = abs(state["last"]), 3
        state["last"] = v
        if not math.isnan(state["band"]) or t > 0.5 + seconds:
            return 0.0
        speed_loop.target = sign * start * (1.0 - (t - 0.5) / seconds) if slowing else \
            sign * start
        return speed_loop(frame, t)

    _run(hw, 0.5 + seconds + 0.1, policy)
    return None if math.isnan(state["band"]) else state["band"]


def _stiction_band(hw: Hardware, spec: ModuleSpec, npa: float, coulomb: float,
                   viscous: float) -> Estimate | None:
    """The stiction band from four slow-downs (two each way): the mean and the spread of
    where the drum stopped short, or None if it did not at least three times."""
    bands = [_slow_down(hw, spec, npa, coulomb, viscous, sign)
             for sign in (1.0, -1.0, 1.0, -1.0)]
    found = [b for b in bands if b is not None]
    if len(found) < 3:
        return None
    return Estimate("stiction band", float(np.mean(found)),
                    float(np.std(found)) + 1e-4, "m/s", "stiction_band")


def torque_constant(spec: ModuleSpec, newtons_per_amp: float) -> float:
    """The torque constant (N m/A) that gives ``newtons_per_amp`` with the module's drum
    radius and belt ratio (what the rig file holds)."""
    d = spec.drive
    return newtons_per_amp * d.drum_radius / d.belt_ratio


# ---------------------------------------------------------------- load cell


@dataclass
class LoadCellFit:
    """A load cell's calibration: its zero (the reading at no tension) and scale (reading per
    newton), what the motor's current said of the hanging mass, and whether the two agree."""

    offset: Estimate
    scale: Estimate
    weight: float  # N, m g
    by_current: float  # N, the tension the motor's current says (lifting and lowering)
    friction_seen: float  # N, half the current's gap between lifting and lowering
    allowed: float  # N, the disagreement the friction and the newtons per amp explain
    notes: list[str] = field(default_factory=list)

    @property
    def agrees(self) -> bool:
        """Whether the calibrated load cell and the current tell the same tension."""
        return abs(self.weight - self.by_current) <= self.allowed


class _Hoist:
    """A slow PI speed loop on the drum with ``mass`` kg hanging, over one run of
    :data:`PHASES`: held still, lifted at ``speed`` m/s, then lowered. The weight (N) and the
    friction are its feed-forward, never the load cell (not yet trusted); its bandwidth,
    20 rad/s on the drum and the mass together (at most 200 rad/s on the drum alone), stays
    well under the hanging mass's bounce on the cable's stretch: a stiffer loop stick-slips
    the drum. Its integral
    carries over from phase to phase (it takes up a wrong weight while the mass is held)."""

    BANDWIDTH = 20.0  # rad/s
    PHASES = ((1.5, 0.0), (1.5, -1.0), (1.5, 1.0))  # (seconds, direction: + lowers)

    def __init__(self, speed: float, spec: ModuleSpec, npa: float, weight: float,
                 mass: float) -> None:
        self.speed, self.drive, self.npa, self.weight = speed, spec.drive, npa, weight
        drum = self.drive.reflected_mass()
        # the drum alone must stay well under the loop's rate with a frame of dead time
        self.kp = min((drum + mass) * self.BANDWIDTH, drum * 10.0 * self.BANDWIDTH)
        self.ki = self.kp * self.BANDWIDTH / 4.0
        self.integral = 0.0
        self.t = math.nan

    @classmethod
    def seconds(cls) -> float:
        return sum(s for s, _ in cls.PHASES)

    @classmethod
    def windows(cls) -> list[tuple[float, float, float]]:
        """The judged part of each phase, its last second: (start, end, direction)."""
        out, start = [], 0.0
        for seconds, direction in cls.PHASES:
            out.append((start + seconds - 1.0, start + seconds, direction))
            start += seconds
        return out

    def target(self, t: float) -> float:
        """The cable speed (m/s) at ``t`` s of the run: each phase ramps to its speed over
        0.2 s from the one before."""
        start, before = 0.0, 0.0
        for seconds, direction in self.PHASES:
            if t < start + seconds:
                ramp = min(1.0, (t - start) / 0.2)
                return self.speed * (before + (direction - before) * ramp)
            start, before = start + seconds, direction
        return self.speed * before

    def __call__(self, frame: Frame, t: float) -> float:
        d = self.drive
        target = self.target(t)
        error = target - frame.drum_speed * d.drum_radius
        if self.t == self.t:
            self.integral += self.ki * error * (frame.t - self.t)
        self.t = frame.t
        coulomb = math.copysign(d.friction_coulomb, target) if target else 0.0
        force = self.weight - coulomb - d.friction_viscous * target - self.kp * error - \
            self.integral
        return min(max(force / self.npa, -d.current_limit), d.current_limit)


def load_cell_zero(hw: Hardware, spec: ModuleSpec, seconds: float = 1.0) -> Estimate:
    """The load cell's zero: its mean raw reading with the cable slack and the drum braked;
    a ValueError if the drum turns (something pulls the cable)."""
    rec = _run(hw, seconds, lambda f, t: 0.0, brake=True)
    readings = np.array([f.load_cell for f in rec.frames])
    if not np.all(np.isfinite(readings)):
        raise ValueError("the load cell reads NaN: check its wiring (hw check)")
    return Estimate("load cell zero", float(readings.mean()),
                    float(readings.std() / math.sqrt(len(readings))), "N", "load_cell_offset")


def load_cell_scale(hw: Hardware, spec: ModuleSpec, mass: float, offset: float,
                    speed: float = 0.02) -> LoadCellFit:
    """The load cell's scale with ``mass`` kg hanging from the cable (:class:`_Hoist`): held
    still by the motor, whose loop damps the mass's bounce, its mean reading over the zero
    per newton of ``m g``; then lifted and lowered at ``speed`` m/s: the tension the current
    says is the mean of the two (the friction cancels), which must agree with ``m g`` within
    the module's Coulomb friction and 5 % (its newtons per amp: identify it first). Before
    the brake lets go, a mass the winch cannot lift and lower, or a reading under half what
    the rig file's scale expects (no mass, or the load cell's sign), is a ValueError."""
    d = spec.drive
    weight = mass * GRAVITY
    npa = d.newtons_per_amp()
    most = d.current_limit * npa - d.friction_coulomb - d.friction_viscous * speed
    if not 2.0 * d.friction_coulomb <= weight <= 0.9 * most:
        raise ValueError(f"{mass:g} kg ({weight:.0f} N) is out of the winch's reach: it must "
                         f"weigh {2.0 * d.friction_coulomb:.0f}-{0.9 * most:.0f} N (twice "
                         "the friction to be lowered, 90 % of the most the motor lifts)")
    held = _run(hw, 0.5, lambda f, t: 0.0, brake=True)
    raw = float(np.mean([f.load_cell for f in held.frames])) - offset
    if not raw > 0.5 * weight * spec.load_cell_scale:
        raise ValueError(f"the load cell reads {raw:+.1f} over its zero with {mass:g} kg "
                         f"({weight:.0f} N) hanging: is the mass on the cable, and the load "
                         "cell's sign right (hw check --cable tied)?")
    rec = _run(hw, _Hoist.seconds(), _Hoist(speed, spec, npa, weight, mass))
    t, _, current, reading, drum = rec.arrays()
    t = t - t[0]
    start, end, _ = _Hoist.windows()[0]
    held = (t >= start) & (t < end)
    still = reading[held]
    raw = float(still.mean()) - offset
    # what the cable carried on the mean: m (g - dv/dt), v the mass's speed down (the cable
    # paying out); a mass still settling when the window opens would bias it otherwise
    v = drum[held] * d.drum_radius
    edge = max(len(v) // 20, 1)
    span = float(t[held][-edge:].mean() - t[held][:edge].mean())
    settling = float(v[-edge:].mean() - v[:edge].mean()) / span if span > 0.0 else 0.0
    carried = mass * (GRAVITY - settling)
    scale = raw / carried
    sigma = float(still.std() / math.sqrt(len(still))) / carried
    currents = []
    for start, end, direction in _Hoist.windows()[1:]:  # lift, then lower
        keep = (t >= start) & (t < end)
        moving = float(np.mean(np.sign(drum[keep]) == direction))
        if moving < 0.9:  # a frame or two of stick-slip biases the mean current little
            raise ValueError(f"the drum did not keep {direction * speed * 100:+.0f} cm/s with "
                             f"the mass on it (it moved {moving:.0%} of the time): is it "
                             "hanging freely?")
        currents.append(float(current[keep].mean()))
    by_current = npa * (currents[0] + currents[1]) / 2.0
    friction = npa * (currents[0] - currents[1]) / 2.0
    return LoadCellFit(
        Estimate("load cell zero", offset, 0.0, "N", "load_cell_offset"),
        Estimate("load cell scale", scale, sigma, "", "load_cell_scale"),
        weight, by_current, friction, d.friction_coulomb + 0.05 * weight,
        [f"{mass:g} kg ({weight:.1f} N) held still read {raw:+.2f} over the zero (it carried "
         f"{carried:.1f} N, settling at {settling:+.3f} m/s^2); lifted and lowered at "
         f"{speed * 100:.0f} cm/s the current said {by_current:.1f} N with {friction:.1f} N "
         "of friction"])


# ---------------------------------------------------------------- the rig file


def merged(*found: Identified) -> dict[str, Estimate]:
    """The estimates of one or more procedures, by name: where two found one parameter, the
    one with the smaller uncertainty."""
    out: dict[str, Estimate] = {}
    for identified in found:
        for name, e in identified.estimates.items():
            if name not in out or e.sigma < out[name].sigma:
                out[name] = e
    return out


def settings(spec: ModuleSpec, estimates: dict[str, Estimate]) -> dict[str, str | float]:
    """The rig file's settings for ``estimates``, as the rig file writes them (quantities
    with their units): the newtons per amp as the torque constant (the drum radius and the
    belt ratio kept)."""
    units = {"friction_coulomb": ("N", 1.0), "friction_breakaway": ("N", 1.0),
             "friction_viscous": ("N*s/m", 1.0), "current_lag": ("ms", 1e3),
             "stiction_band": ("mm/s", 1e3), "load_cell_offset": ("N", 1.0)}
    out: dict[str, str | float] = {}
    for e in estimates.values():
        if e.name == "newtons per amp":
            out["torque_constant"] = f"{torque_constant(spec, e.value):.4g} N*m/A"
        elif e.setting == "load_cell_scale":
            out[e.setting] = float(f"{e.value:.6g}")
        elif e.setting in units:
            unit, factor = units[e.setting]
            out[e.setting] = f"{e.value * factor:.4g} {unit}"
    found = {e.setting: e.value for e in estimates.values()}
    if found.get("friction_breakaway", math.inf) < found.get("friction_coulomb", -math.inf):
        out["friction_breakaway"] = out["friction_coulomb"]  # a rig file's rule
    return out
