"""The anchor watch: a module whose base slides or tips while the rig works. Pure.

Each member's cable points at where its exit point is: ``q_i + L_i u_i`` (its attachment at the
estimated pose plus its length along its measured direction, in the world). Against the exit
point its base pose puts it at, that is the module's *misfit*, low-passed over :data:`FILTER`.
The pose comes from every member's cables, so one that moved drags the pose toward itself and
the others' misfits with it: once any misfit passes three quarters of the limit (:data:`SHIFT`,
or :data:`SHIFT_ANGLE` along the longest cable), each member is judged against the pose of the
other members alone (two Gauss-Newton steps from the pose), and the worst, if over the limit,
slid. A tilt more than :data:`TIP` off the one it stood at means it tipped (its IMU reads that
at once). Either holds the payload (the coordinator stops the motion; the module named and why)
while the module's exit point is re-estimated from the other members' pose, as the mean of its
cable's pointings over at least :data:`REESTIMATE_TIME`; once their spread puts the mean within
:data:`GOOD` (3 sigma), the base is moved there (heading kept: one still pose cannot see it) and
work resumes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from coordinator.estimator import PoseEstimator

SHIFT = 0.01  # m: a base this far off its pose has moved (the misfit's noise: 1-3 mm)
SHIFT_ANGLE = math.radians(0.1)
"""rad: or, where the members' longest cable is long enough that its direction's noise makes
more, this far off along its length: each member is judged against the others' pose, which a
long cable's noise moves (issue 31: on the gap crossing's 21 m cables, members at rest pointed
1.2-1.6 cm off)."""
TIP = math.radians(0.5)  # a base tilted this far off the tilt it stood at has tipped
FILTER = 0.05  # s: the low-pass on each misfit
REESTIMATE_TIME = 1.0  # s of pointings at least, for a new exit point
GOOD = 0.003  # m: a new exit point's standard error (3 sigma) that lets work resume


@dataclass(slots=True)
class Watched:
    """One module under the watch."""

    misfit: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tilt: tuple[float, float] | None = None  # the tilt it stood at (its first, or re-set)
    samples: list[np.ndarray] = field(default_factory=list)  # pointings while re-estimated


@dataclass(frozen=True, slots=True)
class Verdict:
    """What the watch says this cycle: a module that moved (and why), or one re-estimated
    (its new exit point), or nothing."""

    moved: str = ""
    reason: str = ""
    reestimated: str = ""
    anchor: tuple[float, float, float] | None = None


class AnchorWatch:
    """The watch over a rig's members (see the module's docstring)."""

    def __init__(self, dof: tuple[int, ...]) -> None:
        self.dof = dof
        self.watched: dict[str, Watched] = {}
        self.suspect: str = ""  # the module being re-estimated ("" while all is well)
        self.reason = ""
        self.since = -math.inf
        self._last: float | None = None
        self._bounds: dict[str, float] = {}  # modules placed anew: how well (:meth:`placed`)

    def placed(self, module_id: str, bound: float) -> None:
        """A module's base was placed anew, known to ``bound`` (m, 3 sigma: a relocation's
        estimate): judged afresh, its limit widened by that (a base known to 2 cm cannot be
        told to have slid by 1)."""
        self.forget(module_id)
        self._bounds[module_id] = bound

    def forget(self, module_id: str) -> None:
        """A module left: judged afresh when it is back."""
        self.watched.pop(module_id, None)
        if module_id == self.suspect:
            self.suspect, self.reason = "", ""

    def update(self, now: float, ids: tuple[str, ...], anchors: np.ndarray,
               attachments: np.ndarray, lengths: np.ndarray, units: np.ndarray,
               tilts: list[tuple[float, float]], position: np.ndarray,
               rotation: np.ndarray) -> Verdict:
        """One cycle: the members ``ids`` with their exit points as believed (n x 3), their
        attachments (payload frame), their cables' lengths and world directions, their IMU
        tilts, and the estimated pose."""
        dt = 0.0 if self._last is None else min(max(now - self._last, 0.0), 0.1)
        self._last = now
        if len(ids) == 0:
            return Verdict()
        if self.suspect:
            return self._reestimate(now, ids, anchors, attachments, lengths, units, position,
                                    rotation)
        misfits = position + attachments @ rotation.T + lengths[:, None] * units - anchors
        a = min(dt / FILTER, 1.0) if dt > 0.0 else 0.0
        for k, module_id in enumerate(ids):
            w = self.watched.setdefault(module_id, Watched(misfits[k].copy(), tilts[k]))
            w.tilt = tilts[k] if w.tilt is None else w.tilt
            w.misfit += a * (misfits[k] - w.misfit)
            tip = max(abs(tilts[k][0] - w.tilt[0]), abs(tilts[k][1] - w.tilt[1]))
            if tip > TIP:
                return self._suspect(module_id, now, f"its base tipped by "
                                     f"{math.degrees(tip):.1f} deg")
        # one that moved drags the pose, and with it the others' misfits: once one is off,
        # each is judged against the pose of the others alone, and the worst is the one
        limits = max(SHIFT, SHIFT_ANGLE * float(lengths.max())) + np.array(
            [self._bounds.get(m, 0.0) for m in ids])
        if len(ids) > 1 and max(float(np.linalg.norm(self.watched[m].misfit)) / limits[k]
                                for k, m in enumerate(ids)) > 0.75:
            offs = [float(np.linalg.norm(self._pointing_without(
                k, anchors, attachments, lengths, units, position, rotation) - anchors[k]))
                for k in range(len(ids))]
            worst = int(np.argmax(np.asarray(offs) / limits))
            if offs[worst] > limits[worst]:
                return self._suspect(ids[worst], now, f"its cable points "
                                     f"{100 * offs[worst]:.1f} cm off its exit point (its "
                                     f"base slid)")
        return Verdict()

    def _suspect(self, module_id: str, now: float, why: str) -> Verdict:
        self.suspect, self.since = module_id, now
        self.reason = f"anchor watch: module {module_id} moved: {why}"
        self.watched[module_id].samples.clear()
        return Verdict(moved=module_id, reason=self.reason)

    def _pointing_without(self, k: int, anchors: np.ndarray, attachments: np.ndarray,
                          lengths: np.ndarray, units: np.ndarray, position: np.ndarray,
                          rotation: np.ndarray) -> np.ndarray:
        """Where member ``k``'s cable points from the pose of the other members alone."""
        keep = np.arange(len(lengths)) != k
        estimator = PoseEstimator(self.dof, position.tolist(), rotation, iterations=2)
        p, r = estimator.update(anchors[keep], attachments[keep], lengths[keep], units[keep],
                                0.0)
        return p + r @ attachments[k] + lengths[k] * units[k]

    def _reestimate(self, now: float, ids: tuple[str, ...], anchors: np.ndarray,
                    attachments: np.ndarray, lengths: np.ndarray, units: np.ndarray,
                    position: np.ndarray, rotation: np.ndarray) -> Verdict:
        if self.suspect not in ids:
            return Verdict()
        k = ids.index(self.suspect)
        w = self.watched[self.suspect]
        w.samples.append(self._pointing_without(k, anchors, attachments, lengths, units,
                                                position, rotation))
        if now - self.since < REESTIMATE_TIME or len(w.samples) < 10:
            return Verdict()
        samples = np.array(w.samples)
        error = 3.0 * float(np.linalg.norm(samples.std(axis=0))) / math.sqrt(len(samples))
        if error > GOOD:
            return Verdict()
        mean = samples.mean(axis=0)
        module_id = self.suspect
        self.suspect, self.reason = "", ""
        w.samples.clear()
        w.misfit = np.zeros(3)
        w.tilt = None  # the tilt it stands at now is its new one
        return Verdict(reestimated=module_id,
                       anchor=(float(mean[0]), float(mean[1]), float(mean[2])))
