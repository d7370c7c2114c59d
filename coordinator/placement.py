"""Where the modules stand, as the coordinator believes it: pure.

One :class:`Placement` owns every module's base (position and heading, world), the tilt its
base orientation was made for (its IMU's), its cable's exit point ``a = base + R exit``
(:func:`schemas.frames.exit_point`), its drum's length zero (what its length readings lack),
and its cable's newest direction in the world. The cycle, the anchor watch, a calibration's
``place`` and the rest alignment all read and move the bases through it.

Before its first lift the payload rests where the rig starts (the world frame's pose):
:class:`RestPose` gathers the members' readings there, and :meth:`Placement.align_at_rest`
squares a tape-measured rig file with them (``[safety] align_at_rest``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from coordinator.calibration import PoseReadings, calibrate, rest_reading
from coordinator.sag import Cables, Sag
from coordinator.states import Newest
from schemas.frames import base_of, base_rotation, exit_point, rpy_to_matrix
from schemas.messages import ModuleState
from schemas.rig import Rig

TILT_STEP = 1e-4  # rad: a base orientation is made anew when its IMU's tilt changes this much
PLACE_MOST = 0.5  # m: the most a `place` moves a base from its rig file's (a tape errs 0.2)
ALIGN_LENGTH = 0.005  # m: a misfit at rest beyond the sensors' noise (the rest alignment)
ALIGN_DIRECTION = 0.005  # rad: likewise, of a cable's direction
REST_TIME = 0.3  # s of readings at rest before the first lift (the calibration's rest pose)
REST_FIELDS = 8  # a rest reading's sums: u (3), length, tension, tilt (2), and their count


class Placement:
    """The modules' base poses and exit points (see the module's docstring), by rig order."""

    def __init__(self, rig: Rig) -> None:
        self.rig = rig
        self.index = {m: i for i, m in enumerate(rig.module_ids)}
        self.anchors = rig.anchors()
        self.attachments = rig.attachments_from_com()
        self.bases = np.array([m.base_position for m in rig.modules], dtype=float)
        self.headings = np.array([m.heading for m in rig.modules], dtype=float)
        self.exits = np.array([m.exit for m in rig.modules], dtype=float)
        self.length_offsets = np.zeros(len(rig.modules))  # added to a module's length reading
        self.rotations = np.array([m.rotation() for m in rig.modules]).reshape(-1, 3, 3)
        self._plain: list[list[list[float]]] = self.rotations.tolist()  # a few rows' turns
        self.tilts: list[tuple[float, float] | None] = [None] * len(rig.modules)
        self._tilted = np.full((len(rig.modules), 2), np.nan)  # the tilts, nan for None
        self.units = np.tile([0.0, 0.0, 1.0], (len(rig.modules), 1))  # world directions
        self.aligned: dict[str, float] = {}  # the rest alignment's move of each exit point (m)
        self.sag = Sag(rig)
        self._cache: tuple[tuple[str, ...], np.ndarray, np.ndarray] = (
            (), self.anchors[[]], self.attachments[[]])

    def orient(self, idx: np.ndarray, tilt: np.ndarray, u: np.ndarray) -> None:
        """The newest readings of the modules at rig places ``idx`` (each once): their
        cables' directions ``u`` in their bases' frames (n x 3) and their IMUs' ``tilt``
        (n x 2). Each direction is turned into the world by its base orientation, made anew
        (with its exit point) when its tilt has changed by more than :data:`TILT_STEP`."""
        moved = np.flatnonzero(~np.all(np.abs(tilt - self._tilted[idx]) <= TILT_STEP, axis=1))
        for k in moved.tolist():
            roll, pitch = tilt[k].tolist()
            self._orient_base(int(idx[k]), (roll, pitch))
        products = self.rotations[idx] * u[:, None, :]
        # the sum of each row's products in their order, as the few rows' above
        self.units[idx] = products[:, :, 0] + products[:, :, 1] + products[:, :, 2]

    def orient_one(self, i: int, tilt: tuple[float, float], u: Sequence[float]) -> None:
        """:meth:`orient` of the one module at rig place ``i``, in plain floats."""
        used = self.tilts[i]
        if used is None or abs(tilt[0] - used[0]) > TILT_STEP or \
                abs(tilt[1] - used[1]) > TILT_STEP:
            self._orient_base(i, tilt)
        (r0, r1, r2), (ux, uy, uz) = self._plain[i], u
        self.units[i] = (r0[0] * ux + r0[1] * uy + r0[2] * uz,
                         r1[0] * ux + r1[1] * uy + r1[2] * uz,
                         r2[0] * ux + r2[1] * uy + r2[2] * uz)

    def _orient_base(self, i: int, tilt: tuple[float, float]) -> None:
        """Module ``i``'s base orientation and exit point for its heading and ``tilt``."""
        rotation = base_rotation(float(self.headings[i]), tilt)
        self.rotations[i] = rotation
        self.anchors[i] = exit_point(self.bases[i], rotation, self.exits[i])
        self.tilts[i] = tilt
        self._tilted[i] = tilt
        self._plain[i] = rotation.tolist()
        self._cache = ((), self._cache[1], self._cache[2])  # the members' made anew

    def set_base(self, module_id: str, base: np.ndarray, heading: float,
                 length_offset: float | None = None) -> None:
        """Where a module's base stands now (re-estimated: the anchor watch; aligned at rest)
        and, given, what its length readings lack (m, added to each)."""
        i = self.index[module_id]
        self.bases[i], self.headings[i] = base, heading
        if length_offset is not None:
            self.length_offsets[i] = length_offset
        tilt = self.tilts[i]
        self._orient_base(i, tilt if tilt is not None else self.rig.module(module_id).tilt)

    def move_exit(self, module_id: str, anchor: Sequence[float]) -> None:
        """A module's exit point is now ``anchor`` (world; the anchor watch's re-estimate):
        its base moves there under its orientation, its heading kept."""
        i = self.index[module_id]
        self.set_base(module_id, base_of(anchor, self.rotations[i], self.exits[i]),
                      float(self.headings[i]))

    def place(self, modules: Sequence[str], bases: np.ndarray, headings: np.ndarray,
              length_offsets: np.ndarray) -> str:
        """Where ``modules`` stand (a calibration's: ``co3mandr calibrate`` between its poses),
        all or none: each base (m, world) at most :data:`PLACE_MOST` from its rig file's, its
        heading (rad) and what its length readings lack (m). Returns why not ("" when
        placed); KeyError for an unknown module."""
        for module_id in modules:
            self.rig.module(module_id)
        bases = np.asarray(bases, dtype=float).reshape(len(modules), 3)
        headings = np.asarray(headings, dtype=float).reshape(len(modules))
        offsets = np.asarray(length_offsets, dtype=float).reshape(len(modules))
        if not (np.all(np.isfinite(bases)) and np.all(np.isfinite(headings))
                and np.all(np.isfinite(offsets))):
            return "a base, heading or length offset is not finite"
        far = [m for m, b in zip(modules, bases, strict=True)
               if np.linalg.norm(b - self.rig.module(m).base_position) > PLACE_MOST]
        if far:
            return (f"{', '.join(far)} more than {PLACE_MOST:g} m from the rig file's base: "
                    f"not a calibration's correction")
        for module_id, base, heading, offset in zip(modules, bases, headings, offsets,
                                                    strict=True):
            self.set_base(module_id, base, float(heading), float(offset))
        return ""

    # ------------------------------------------------------------------ the members'

    def of(self, ids: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
        """The members' exit points and attachments (made anew only when the members or an
        exit point change)."""
        if self._cache[0] != ids:
            idx = [self.index[i] for i in ids]
            self._cache = (ids, self.anchors[idx], self.attachments[idx])
        return self._cache[1], self._cache[2]

    def lengths(self, idx: np.ndarray, newest: Newest) -> np.ndarray:
        """The newest cable lengths of the modules at rig places ``idx``, each with its
        module's length offset."""
        return newest.length[idx] + self.length_offsets[idx]

    def chord_of(self, state: ModuleState) -> tuple[np.ndarray, float]:
        """A module's cable as its newest ``state`` means it, in its base's own frame (the one
        thing of a base that a relocation's or a glide's estimate of it may take as known is
        its IMU's tilt): the chord's unit vector toward its exit point and its length (with
        its length offset). A straight cable's are its readings."""
        i = self.index[state.id]
        u, length = np.asarray(state.u, dtype=float), state.length + float(self.length_offsets[i])
        if not self.sag.weight[i] > 0.0:
            return u, length
        level = base_rotation(0.0, state.tilt)  # its frame turned level: z is plumb
        chord = level.T @ self.sag.chords([i], (level @ u)[None, :], np.array([state.tension]),
                                          np.array([length]))[0][0]
        size = float(np.linalg.norm(chord))
        return chord / size, size

    def cables(self, idx: np.ndarray, newest: Newest) -> Cables:
        """The cables of the members at rig places ``idx`` this cycle as they hang
        (:mod:`coordinator.sag`), from their ``newest`` states."""
        return self.sag.cables(idx, newest.tension[idx], self.lengths(idx, newest),
                               self.units[idx])

    # ------------------------------------------------------------------ at rest

    def rest_misfit(self, rest: dict[str, tuple[float, ...]]
                    ) -> dict[str, tuple[float, float]]:
        """Each module's misfit at rest against its base pose: ``(length, m; direction,
        rad)`` between the chord its readings at rest mean (:meth:`RestPose.readings`, as
        its cable hangs: :meth:`coordinator.sag.Sag.chords`) and its exit point seen from
        the payload at its ``home_position``."""
        home = np.asarray(self.rig.payload.home_position, dtype=float)
        turn = rpy_to_matrix(self.rig.payload.home_rpy)
        out = {}
        for module_id, r in rest.items():
            i = self.index[module_id]
            d = self.anchors[i] - (home + turn @ self.attachments[i])
            length = float(np.linalg.norm(d))
            u = self.rotations[i] @ np.array(r[:3])
            chord = self.sag.chords([i], u[None, :], np.array([r[4]]),
                                    np.array([r[3] + self.length_offsets[i]]))[0][0]
            size = float(np.linalg.norm(chord))
            out[module_id] = (abs(length - size), float(np.linalg.norm(chord / size - d / length)))
        return out

    def align_at_rest(self, rest: dict[str, tuple[float, ...]]) -> None:
        """Where a module's readings at rest disagree with its base pose by more than
        :data:`ALIGN_LENGTH` or :data:`ALIGN_DIRECTION` (a tape-measured rig), every one's
        base pose and length zero become those that agree with the readings at rest and with
        the rig file's as closely as they allow."""
        misfit = self.rest_misfit(rest)
        if not misfit or all(length <= ALIGN_LENGTH and direction <= ALIGN_DIRECTION
                             for length, direction in misfit.values()):
            return
        readings = PoseReadings(self.rig.payload.home_position, self.rig.payload.home_rpy,
                                {m: rest_reading(r) for m, r in rest.items()})
        found = calibrate(self.rig, readings, [], modules=list(rest)).modules
        for module_id, m in found.items():
            i = self.index[module_id]
            before = self.anchors[i].copy()
            self.set_base(module_id, np.array(m.base), m.heading,
                          m.length_zero - self.rig.module(module_id).length_zero)
            self.aligned[module_id] = float(np.linalg.norm(self.anchors[i] - before))


class RestPose:
    """The members' readings at rest before the first lift, summed over :data:`REST_TIME`:
    ``co3mandr calibrate``'s rest pose. A module that joins meanwhile starts the gathering
    anew: the readings are those of one set of members, every one taut at rest (one that
    joined 0.28 s after the others, still taking up its cable, was aligned on a few
    readings, and the payload held 7 cm from its goal)."""

    def __init__(self) -> None:
        self.since: float | None = None
        self.done = False  # read, or never to be (the rig was at work)
        self.ids: tuple[str, ...] = ()  # the members whose readings they are
        self._sums: dict[str, list[float]] = {}

    def gather(self, ids: tuple[str, ...], states: Sequence[ModuleState], now: float) -> bool:
        """This cycle's readings of the members ``ids`` (their ``states``, every one in
        STANDBY); True while gathering, False once :data:`REST_TIME` is over."""
        if self.since is None or ids != self.ids:
            self.since, self.ids = now, ids
            self._sums.clear()
        if now - self.since >= REST_TIME:
            self.done = True
            return False
        for s in states:
            total = self._sums.setdefault(s.id, [0.0] * REST_FIELDS)
            for k, value in enumerate((*s.u, s.length, s.tension, *s.tilt, 1.0)):
                total[k] += value
        return True

    def counts(self) -> dict[str, int]:
        """How many readings of each module the rest pose has."""
        return {m: int(total[REST_FIELDS - 1]) for m, total in self._sums.items()}

    def readings(self) -> dict[str, tuple[float, ...]]:
        """Each module's mean reading at rest: ``(ux, uy, uz, length, tension, roll,
        pitch)`` (its direction in its base's frame, renormalised)."""
        out = {}
        for module_id, total in self._sums.items():
            n = total[REST_FIELDS - 1]
            u = np.array(total[:3]) / n
            u /= np.linalg.norm(u)
            out[module_id] = (*u.tolist(), *(v / n for v in total[3:REST_FIELDS - 1]))
        return out
