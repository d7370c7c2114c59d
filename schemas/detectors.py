"""Fault detectors shared by the agent and the coordinator, pure and in seconds.

Each detector is fed samples stamped with the time of the module's own loop (the agent: its
hardware frame's time; the coordinator: a state's ``seq`` over the tension-loop rate), never
the time they arrived, so a change of rate or a burst of late states changes nothing but the
detection's resolution. Thresholds come from the rig's ``[safety]`` table
(:class:`schemas.rig.Safety`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class CableRules:
    """When a cable counts as broken (``[safety]``: ``cable_slack``, ``cable_drop``,
    ``cable_taut_time``, ``cable_snap_time``, ``cable_confirm_time``, ``cable_takeup_time``),
    for any module: its floor is the watch's (:class:`CableWatch`).

    A cable can break once it has carried its floor (``t_min``) for ``taut_time`` s (not while
    it is taken up: a slack cable snapping taut bounces). It has snapped when its tension
    falls from over half the floor to under ``slack`` N (and a tenth of the floor) within
    ``snap_time`` s while the module tracks at least the floor, or when it drops by more than
    half and more than ``drop`` N within ``snap_time`` s while the cable runs out; and it is
    broken when it stays so for ``confirm_time`` s and for two samples after the first (one
    sample could be noise; a coordinator's states at 500 Hz confirm over 4 ms, an agent's
    samples at 1 kHz over the 2 ms). A fall is a snap only if it is faster than the cable's
    own motion explains (``fall_rate``: a whole cable whose drum pays out, or whose payload
    nears its exit point, loses tension at its stiffness times that speed; a tension loop
    that overshoots a setpoint falling to the floor slackens its cable so, issue 34). A
    cable that goes slack otherwise (slowly, so explained, or between samples further apart
    than ``snap_time``, which cannot tell a snap from a cable going slack slowly), one
    driven again after a stretch in which it was not (SAFE, or its agent stalled: the others
    may have moved the payload), and one that carried and is slack again before it is armed
    anew (cut within ``taut_time`` of being taken up), is taken up: it is broken only
    if it stays slack, tracked at the floor, for ``takeup_time`` s (a slack, whole cable is
    taken up at the take-up speed well within it). A cable that never carried since it was
    taken up anew (a join, a fault reset) is not judged: its slack may be long."""

    slack: float = 3.0
    drop: float = 20.0
    taut_time: float = 0.2
    snap_time: float = 0.003
    confirm_time: float = 0.002
    takeup_time: float = 0.5


@dataclass(frozen=True, slots=True)
class LoadCellRules:
    """When a module's load cell counts as wrong (``[safety]``: ``load_cell_disagree``,
    ``load_cell_average_time``, ``load_cell_disagree_time``, ``load_cell_stuck_time``),
    against the tension the motor's current gives (the drum's balance, off by up to the
    drive's Coulomb friction inside its stiction band): more than ``disagree`` N beyond that
    friction, on average over ``average_time`` s, for ``disagree_time`` s (a drifting
    amplifier, a gauge coming unglued, a drum slipping on its gear: the motor pulls, the
    cable does not); or stuck: the very same reading for ``stuck_time`` s while the current's
    tension moved by more than that (a live gauge's noise never repeats so long)."""

    disagree: float = 15.0
    average_time: float = 0.1
    disagree_time: float = 0.2
    stuck_time: float = 0.05


class LoadCellWatch:
    """The load-cell detector of one module whose drive's Coulomb friction is ``friction``
    N at the cable (:class:`LoadCellRules`), judged only while the cable is driven (the brake
    off: a braked drum's current says nothing of its cable)."""

    def __init__(self, rules: LoadCellRules, friction: float) -> None:
        self.rules = rules
        self.bound = friction + rules.disagree  # N: a disagreement beyond it is a fault
        self.clear()

    def clear(self) -> None:
        """Forget everything (a fault reset, a new process)."""
        self._t: float | None = None
        self._mean = 0.0  # the disagreement, averaged
        self._off_since: float | None = None
        self._reading: float | None = None  # the reading, and since when it is the same
        self._same_since = 0.0
        self._current_then = 0.0  # the current's tension when the reading stopped changing
        self.verdict = ""

    def update(self, t: float, reading: float, tension: float, from_current: float,
               driven: bool) -> str:
        """One sample: the time (s, the module's clock), the load cell's raw ``reading``, the
        tension it gives, the tension the motor's current gives, and whether the cable is
        driven. Returns the verdict ("" while the load cell is not judged wrong)."""
        r = self.rules
        if self.verdict or not driven or not math.isfinite(tension + from_current):
            self._t, self._off_since, self._reading = None, None, None
            return self.verdict
        dt = 0.0 if self._t is None else t - self._t
        self._t = t
        a = min(max(dt, 0.0) / r.average_time, 1.0)
        self._mean += a * (tension - from_current - self._mean)
        if abs(self._mean) <= self.bound:
            self._off_since = None
        elif self._off_since is None:
            self._off_since = t
        elif t - self._off_since >= r.disagree_time:
            self.verdict = (f"sensor: load cell reads {tension:.0f} N, the motor's current "
                            f"gives {from_current:.0f} N")
        if reading != self._reading:
            self._reading, self._same_since, self._current_then = reading, t, from_current
        elif t - self._same_since >= r.stuck_time and \
                abs(from_current - self._current_then) > self.bound:
            self.verdict = (f"sensor: load cell stuck at {tension:.0f} N, the motor's current "
                            f"gives {from_current:.0f} N")
        return self.verdict


def cable_fall_rate(ea: float, length: float, paying_out: float, approach: float) -> float:
    """The fastest a whole cable's tension falls from its own motion (N/s): its axial
    stiffness (``ea`` N over its ``length`` m) times the speed its drum pays it out at (m/s,
    + out) and the payload's ``approach`` to its exit point (m/s: the rig's top speed)."""
    return ea / max(length, 0.05) * (max(paying_out, 0.0) + approach)


class CableWatch:
    """The broken-cable detector of one module whose floor (``t_min``) is ``floor``
    (:class:`CableRules`)."""

    def __init__(self, rules: CableRules, floor: float) -> None:
        self.rules = rules
        self.floor = floor
        self._before: tuple[float, float] | None = None  # (t, tension) of the last sample
        self._taut_since: float | None = None  # carrying the floor since
        self._bad_since: float | None = None  # snapped since, still slack or dropping
        self._bad_samples = 0  # samples since then, that one included
        self._held = False  # samples since the last judged one were of a cable not driven
        self._takeup_since: float | None = None  # slack since, being taken up
        self._carried = False  # it was armed once since it was taken up anew
        self.verdict = ""  # the fault once it is broken ("" until then)

    @property
    def armed(self) -> bool:
        """It has carried the floor long enough to be judged (at the last sample)."""
        return self._taut_since is not None and self._before is not None and \
            self._before[0] - self._taut_since >= self.rules.taut_time

    def memory(self) -> tuple[object, ...]:
        """What it remembers between samples: the last sample, since when the cable has been
        taut, bad, held slack, being taken up, whether it carried, and the verdict."""
        return (self._before, self._taut_since, self._bad_since, self._bad_samples, self._held,
                self._takeup_since, self._carried, self.verdict)

    def still_slack(self, tension: float) -> str:
        """Why a broken cable's fault may not be reset now ("" if it may): it still reads
        under ``slack`` N."""
        if self.verdict and tension < self.rules.slack:
            return f"the cable still reads {tension:.1f} N (slack)"
        return ""

    def clear(self) -> None:
        """Forget everything (a fault reset, a new process): judged anew once taut again."""
        self._before, self._taut_since, self._bad_since, self.verdict = None, None, None, ""
        self._bad_samples = 0
        self._held, self._takeup_since, self._carried = False, None, False

    def rearm(self) -> None:
        """The cable is to be taken up anew (a fresh start of tracking): armed again only
        after it has carried the floor for ``taut_time``; a verdict stays."""
        self._taut_since, self._bad_since, self._takeup_since = None, None, None
        self._bad_samples, self._carried = 0, False

    def update(self, t: float, tension: float, tracked: float, paying_out: bool,
               driven: bool = True, gap: float | None = None, fall_rate: float = 0.0) -> str:
        """One sample: the time (s, the module's own clock: its loop's), the measured tension,
        the tension tracked, whether the cable runs out, and whether it is driven (tracking:
        ACTIVE or HOLD; a locked or idle cable is judged as it was when it is driven again).
        ``gap``: how far apart this sample and the last may have been in the world (default:
        their difference in ``t``), if that can be longer (an agent frozen while the world
        went on); it decides whether a fall is a snap, ``t`` how long a cable stays slack.
        ``fall_rate`` (N/s): the fastest the cable's own motion can lower its tension now
        (:func:`cable_fall_rate`); a fall no faster is no snap. Returns the verdict ("" while the
        cable is not judged broken)."""
        r, floor = self.rules, self.floor
        if not driven:
            self._held = True
            return self.verdict
        held, self._held = self._held, False
        before, self._before = self._before, (t, tension)
        if self.verdict or not math.isfinite(tension):
            return self.verdict
        slack = floor > 0.0 and tracked >= floor and tension < min(r.slack, 0.1 * floor)
        armed = self.armed
        if not armed:
            if tension >= floor:
                self._taut_since = t if self._taut_since is None else self._taut_since
            else:
                self._taut_since = None
            self._bad_since, self._bad_samples = None, 0
            # not judged, unless it carried before and is slack again: being taken up
            if not self._carried or (not slack and self._takeup_since is None):
                return ""
        self._carried = True
        if slack and (held or (not armed and self._takeup_since is None)):
            self._takeup_since = t
        if self._takeup_since is not None:  # slack, being taken up
            if tension >= 0.5 * floor:
                self._takeup_since = None  # taken up: judged anew once taut a while
                self._taut_since = None
            elif t - self._takeup_since >= r.takeup_time:
                self.verdict = (f"cable: broken ({tension:.1f} N for {r.takeup_time:g} s "
                                f"of take-up, floor {floor:.0f} N)")
            return self.verdict
        if before is not None and gap is None:
            gap = t - before[0]
        close = before is not None and gap is not None and 0.0 < gap <= r.snap_time
        fell = before[1] - tension if before is not None and close else 0.0
        explained = fall_rate * gap if close and gap is not None else 0.0
        snapped = slack and close and before is not None and before[1] >= 0.5 * floor and \
            fell > explained
        dropped = close and paying_out and before is not None and \
            fell > max(0.5 * before[1], r.drop, explained)
        if snapped or dropped or (slack and self._bad_since is not None):
            self._bad_since = t if self._bad_since is None else self._bad_since
            self._bad_samples += 1
        else:
            self._bad_since, self._bad_samples = None, 0
            if slack:  # slack, but not snapped: taken up, broken if it stays slack
                self._takeup_since = t
        if self._bad_since is not None and t - self._bad_since >= r.confirm_time and \
                self._bad_samples >= 3:
            self.verdict = f"cable: broken ({tension:.1f} N, floor {floor:.0f} N)"
        return self.verdict


class CableWatches:
    """The broken-cable detectors of many modules (a coordinator's: one
    :class:`CableWatch` each, of floors ``floors``), judging a batch of samples, one per
    module, in one pass over arrays: a sample that changes nothing but the watch's last
    sample (its cable armed and taut, neither slack nor dropping; or taking up, already over
    its floor) is taken as such for all at once, every other through its module's own
    :meth:`CableWatch.update`. The same verdicts, sample for sample, as each watch alone."""

    def __init__(self, rules: CableRules, floors: Sequence[float]) -> None:
        self.rules = rules
        self.watches = [CableWatch(rules, f) for f in floors]
        n = len(self.watches)
        self.floor = np.asarray(floors, dtype=float)
        self._quiet = np.zeros(n, dtype=bool)  # its watch may take a quiet sample here
        self._taut_since = np.full(n, math.nan)
        self._before_t = np.full(n, math.nan)  # its last sample, newer than its watch's
        self._before_tension = np.full(n, math.nan)  # where _stale
        self._stale = np.zeros(n, dtype=bool)
        self._carried = np.zeros(n, dtype=bool)  # armed in a quiet sample, newer than its watch's
        self.together = 0  # samples taken together, over arrays
        self._slack_below = np.minimum(rules.slack, 0.1 * self.floor)

    def watch(self, i: int) -> CableWatch:
        """Module ``i``'s watch, up to date, to change (clear, rearm): its next sample goes
        through it."""
        w = self.watches[i]
        if self._stale[i]:
            w._before = (float(self._before_t[i]), float(self._before_tension[i]))
            self._stale[i] = False
        if self._carried[i]:
            w._carried, self._carried[i] = True, False
        self._quiet[i] = False
        return w

    def verdict(self, i: int) -> str:
        """Module ``i``'s verdict ("" while its cable is not judged broken)."""
        return self.watches[i].verdict

    def update(self, idx: np.ndarray, t: np.ndarray, tension: np.ndarray,
               tracked: np.ndarray, paying_out: np.ndarray, driven: np.ndarray,
               gap: np.ndarray, fall_rate: np.ndarray | None = None) -> list[tuple[int, str]]:
        """One sample of each module at places ``idx`` (each once), as
        :meth:`CableWatch.update` takes them (``gap`` nan: none given; ``fall_rate`` None:
        0). Returns the rows whose watch has a verdict after its sample, with it."""
        r = self.rules
        floor = self.floor[idx]
        before_t, before_tension = self._before_t[idx], self._before_tension[idx]
        with np.errstate(invalid="ignore"):
            armed = t - self._taut_since[idx] >= r.taut_time
            slack = (floor > 0.0) & (tracked >= floor) & (tension < self._slack_below[idx])
            g = np.where(np.isnan(gap), t - before_t, gap)
            fell = before_tension - tension
            dropped = (g > 0.0) & (g <= r.snap_time) & paying_out & \
                (fell > np.maximum(0.5 * before_tension, r.drop))
            if fall_rate is not None:
                dropped &= fell > fall_rate * g
            quiet = self._quiet[idx] & driven & np.isfinite(tension) & \
                ((armed & ~slack & ~dropped) | (~armed & (tension >= floor)))
        if quiet.any():
            self.together += int(quiet.sum())
            places = idx[quiet]
            self._before_t[places], self._before_tension[places] = t[quiet], tension[quiet]
            self._stale[places] = True
            self._carried[places] |= armed[quiet]
        out = []
        for k in np.flatnonzero(~quiet).tolist():
            i = int(idx[k])
            w = self.watch(i)
            verdict = w.update(float(t[k]), float(tension[k]), float(tracked[k]),
                               bool(paying_out[k]), bool(driven[k]),
                               None if math.isnan(gap[k]) else float(gap[k]),
                               0.0 if fall_rate is None else float(fall_rate[k]))
            self._note(i)
            if verdict:
                out.append((k, verdict))
        return out

    def _note(self, i: int) -> None:
        """What module ``i``'s watch says of its next sample, after one through it."""
        w = self.watches[i]
        before = w._before
        self._before_t[i], self._before_tension[i] = before if before else (math.nan,) * 2
        self._taut_since[i] = math.nan if w._taut_since is None else w._taut_since
        self._quiet[i] = not w.verdict and not w._held and w._takeup_since is None and \
            w._bad_since is None and w._taut_since is not None and before is not None
