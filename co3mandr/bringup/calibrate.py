"""``co3mandr calibrate``: where the modules stand, found by moving the payload.

From the rig as believed (the rig file's base poses, off by a tape measure's error), the rig's
coordinator has read every module at rest before its lift (the world frame's pose); this drives
the payload through the poses :func:`coordinator.poses.plan_poses` chooses, reads every
module while the payload is still at each, and solves for each module's base position,
heading and length zero (:func:`coordinator.calibration.calibrate`). The same run drives the
in-process harness (:class:`HarnessMover`, for the seeded placements of ``bench calibrate``) or
a running rig over zenoh (:class:`RigMover`).
"""

from __future__ import annotations

import difflib
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import tomlkit
from tomlkit.items import AoT

from coordinator.calibration import (
    CableReading,
    Calibration,
    PoseReadings,
    calibrate,
    rest_reading,
)
from coordinator.poses import Plan, plan_poses
from coordinator.sag import Sag
from schemas.frames import rpy_to_matrix
from schemas.messages import ModuleState
from schemas.rig import Rig
from schemas.rigfile import rig_from_dict

SETTLE = 0.5  # s after arriving before the readings are taken (then: until it is still)
DWELL = 0.5  # s of readings averaged at each pose, once the payload is still
STILL = 0.003  # m/s: the payload is still when no cable's far end drifts faster over a dwell
WAIT = 10.0  # s: the longest a pose waits for a still payload
MIN_POSES = 4  # poses read, at least, for a solve


def average(states: Sequence[ModuleState]) -> CableReading:
    """One module's mean reading over a still payload's states."""
    if not states:
        raise ValueError("no states to average")
    u = np.mean([s.u for s in states], axis=0)
    u /= np.linalg.norm(u)
    return CableReading((float(u[0]), float(u[1]), float(u[2])),
                        float(np.mean([s.length for s in states])),
                        float(np.mean([s.tension for s in states])),
                        (float(np.mean([s.tilt[0] for s in states])),
                         float(np.mean([s.tilt[1] for s in states]))))


def drift(states: Mapping[str, Sequence[ModuleState]], seconds: float, rig: Rig) -> float:
    """How fast the far end of the fastest cable moved over a dwell (m/s): the change of its
    chord (:meth:`coordinator.sag.Sag.chords`; a straight cable's is its length along its
    direction) between the dwell's first and last fifth (a drum's own speed is no measure: the
    tension loop turns it to and fro all the time; nor, where cables hang, their pulley ends'
    directions: they swing with the loop's ripple as the sag follows it)."""
    sag = Sag(rig)
    fastest = 0.0
    for module_id, seen in states.items():
        n = len(seen) // 5
        if n == 0:
            continue
        ends = [average(part) for part in (seen[:n], seen[-n:])]
        spec = rig.module(module_id)  # its base turned by its IMU's tilt: the sag is plumb
        (first, last), _ = sag.chords(
            [sag.index[module_id]] * 2, np.array([spec.rotation(r.tilt) @ r.u for r in ends]),
            np.array([r.tension for r in ends]), np.array([r.length for r in ends]))
        fastest = max(fastest, float(np.linalg.norm(last - first)) / (0.8 * seconds))
    return fastest


class Mover(Protocol):
    """What a calibration run needs of a rig: its readings at rest, a move, the states of a
    still payload, the modules placed where they were found so far, and the time its motion
    has taken (s, of the rig's own clock)."""

    def rest(self) -> dict[str, CableReading]: ...

    def place(self, found: Calibration, watch: bool = False) -> None: ...

    def goto(self, position: Sequence[float], rpy: Sequence[float]) -> None: ...

    def dwell(self, seconds: float) -> dict[str, list[ModuleState]]: ...

    def elapsed(self) -> float: ...


@dataclass(slots=True)
class Run:
    """A calibration run: the plan, what it read, what it found."""

    plan: Plan
    rest: PoseReadings
    poses: list[PoseReadings]
    result: Calibration
    motion_s: float
    notes: list[str] = field(default_factory=list)


def run(rig: Rig, mover: Mover, n_poses: int = 12, lift: float = 0.05,
        log: Any = None, watch: bool = False, cables: bool = False) -> Run:
    """Plan, move, read and solve (``log``: a callable for progress lines); the rig moves on
    where the modules were found so far, and stays where they were found at last (with
    ``watch``, the anchor watch then on); ``cables``: each cable's mass per metre is
    estimated too, from all the poses (issue 32)."""
    say = log or (lambda _line: None)
    plan = plan_poses(rig, n_poses, lift)
    say(f"{len(plan.poses)} poses planned (condition {plan.condition:.3g}, about "
        f"{plan.motion_s:.0f} s of motion)")
    rest = PoseReadings(rig.payload.home_position, rig.payload.home_rpy, mover.rest())
    say(f"rest pose: {len(rest.readings)} modules read")
    start = mover.elapsed()
    poses: list[PoseReadings] = []
    notes: list[str] = []
    found: Calibration | None = None
    for k, (position, rpy) in enumerate(plan.poses):
        try:
            mover.goto(position, rpy)
        except RuntimeError as exc:  # refused: out of reach as the rig is believed, or SAFE
            notes.append(f"pose {k + 1}: {exc}: not used")
            say(notes[-1])
            continue
        for _ in range(int(WAIT / DWELL)):
            states = mover.dwell(DWELL)
            fastest = drift(states, DWELL, rig)
            if fastest <= STILL:
                break
        else:
            notes.append(f"pose {k + 1}: the payload was not still within {WAIT:g} s "
                         f"(a cable's end drifted at {1000 * fastest:.0f} mm/s): not used")
            say(notes[-1])
            continue
        readings = {m: average(s) for m, s in states.items() if s}
        poses.append(PoseReadings(position, rpy, readings))
        say(f"pose {k + 1}/{len(plan.poses)} at ({', '.join(f'{v:.3f}' for v in position)}) "
            f"m: {len(readings)} modules read")
        # the rig moves on where the modules were found so far (the rest pose, this and the
        # poses before it): far from the rest pose, a tape's error set its payload swinging
        # (0.25-0.6 m/s, for good, in 3 of 20 placements of the paper rig)
        found = calibrate(rig, rest, poses)
        mover.place(found)
    motion = mover.elapsed() - start
    if found is None or len(poses) < MIN_POSES:
        raise RuntimeError(f"only {len(poses)} of {len(plan.poses)} poses could be read (at "
                           f"least {MIN_POSES} needed): " + "; ".join(notes))
    if cables:
        found = calibrate(rig, rest, poses, cables=True)
        mover.place(found)
    if watch:
        mover.place(found, watch=True)
    return Run(plan, rest, poses, found, motion, notes)


class Watcher(Protocol):
    """What a calibration by hand needs of a rig: the states over a dwell, and the time the
    run has taken (s, of the rig's own clock)."""

    def dwell(self, seconds: float) -> dict[str, list[ModuleState]]: ...

    def elapsed(self) -> float: ...


NEW_POSE = 0.05
"""m: a still pose counts as a new one when some cable's length differs by this much from
each pose read before (the rest pose included): the hand's hold of one pose gives many still
dwells."""
HAND_TIMEOUT = 600.0  # s: the longest a calibration by hand waits for its poses


def pose_guess(rig: Rig, readings: Mapping[str, CableReading]) -> tuple[float, float, float]:
    """Where the payload's COM is, roughly, from the rig file's exit points and the readings
    (each cable's far end, less its attachment at the hold orientation, averaged; in a
    coordinate it does not move in, the hold pose's): the solve's starting point for a pose
    nobody sent the payload to."""
    rotation = rpy_to_matrix(rig.control.hold_rpy)
    attachments = dict(zip(rig.module_ids, rig.attachments_from_com(), strict=True))
    points = [np.asarray(spec.anchor) - r.length * (spec.rotation() @ np.asarray(r.u))
              - rotation @ attachments[m]
              for m, r in readings.items() for spec in [rig.module(m)]]
    centre = np.mean(points, axis=0)
    held = rig.control.hold_position  # a coordinate the payload does not move in stays
    return tuple(float(centre[a]) if a in rig.dof else float(held[a])  # type: ignore[return-value]
                 for a in range(3))


def run_by_hand(rig: Rig, watcher: Watcher, n_poses: int = 12, timeout: float = HAND_TIMEOUT,
                log: Any = None) -> Run:
    """Calibrate by hand: the modules hold their cables at their floors (no coordinator
    commands them) while a person carries the payload from rest through still poses; the
    readings at rest first, then each still pose far enough from those before it (see
    :data:`NEW_POSE`; its last still reading while it is held), until ``n_poses`` or
    ``timeout`` s; solved without the balance of forces (the hand's force is unknown), the
    poses' turns free."""
    say = log or (lambda _line: None)
    plan = plan_poses(rig, n_poses)
    say(f"by hand: carry the payload, with every module holding its floor, to {n_poses} "
        f"still poses of a few seconds each, near these (condition {plan.condition:.3g}), "
        f"turned a little differently at each:")
    for k, (position, _) in enumerate(plan.poses):
        say(f"  {k + 1}: ({', '.join(f'{v:.2f}' for v in position)}) m")
    def still(states: Mapping[str, Sequence[ModuleState]]) -> bool:
        return drift(states, DWELL, rig) <= STILL and all(states.get(m) for m in rig.module_ids)

    start = watcher.elapsed()
    states = watcher.dwell(DWELL)
    if not still(states):
        raise RuntimeError("the payload is not at rest, or a module is not read: start with "
                           "the payload resting where the world frame is")
    rest = PoseReadings(rig.payload.home_position, rig.payload.home_rpy,
                        {m: average(s) for m, s in states.items()})
    say(f"rest pose: {len(rest.readings)} modules read")
    poses: list[PoseReadings] = []
    while watcher.elapsed() - start < timeout:
        states = watcher.dwell(DWELL)
        if not still(states):
            if len(poses) == n_poses:
                break  # the hand has left the last pose
            continue
        readings = {m: average(s) for m, s in states.items()}
        apart = [max(abs(r.length - p.readings[m].length) for m, r in readings.items())
                 for p in [rest, *poses]]
        if poses and apart[-1] < NEW_POSE:  # still held at the last pose: the later reading
            poses[-1] = PoseReadings(poses[-1].position, poses[-1].rpy, readings)
            continue
        if min(apart) < NEW_POSE:
            continue
        if len(poses) == n_poses:
            break
        pose = PoseReadings(pose_guess(rig, readings), rig.control.hold_rpy, readings)
        poses.append(pose)
        say(f"pose {len(poses)}/{n_poses} near ({', '.join(f'{v:.3f}' for v in pose.position)})"
            f" m: {len(readings)} modules read")
    motion = watcher.elapsed() - start
    if len(poses) < MIN_POSES:
        raise RuntimeError(f"only {len(poses)} still poses were read in {motion:.0f} s (at "
                           f"least {MIN_POSES} needed)")
    found = calibrate(rig, rest, poses, statics=False)
    return Run(plan, rest, poses, found, motion,
               [] if len(poses) == n_poses else [f"{len(poses)} of {n_poses} poses read "
                                                 f"in {motion:.0f} s"])


def place_args(rig: Rig, found: Calibration) -> tuple[list[str], list[list[float]],
                                                     list[float], list[float]]:
    """A calibration as the coordinator's ``place`` takes it: the modules, their bases
    (m), headings (rad) and length offsets (m: what their readings lack against the rig
    file's ``length_zero``)."""
    ids = list(found.modules)
    return (ids, [list(found.modules[m].base) for m in ids],
            [found.modules[m].heading for m in ids],
            [found.modules[m].length_zero - rig.module(m).length_zero for m in ids])


class RigWatcher:
    """A calibration's view of a rig over zenoh: a :class:`co3mandr.rig.observe.RigObserver`'s
    module states (all a calibration by hand needs)."""

    def __init__(self, observer: Any, rig: Rig) -> None:
        self.observer, self.rig = observer, rig
        self._clock = 0.0

    def _states(self, seconds: float) -> dict[str, list[ModuleState]]:
        """Every module's states over ``seconds`` of the rig's own time (its states count
        it: on the sim's clock a wall-clock second may be less), bounded by 20 times that of
        the wall clock."""
        start = time.monotonic()
        wanted = max(int(seconds * self.rig.rates.state), 1)
        out: dict[str, list[ModuleState]] = {}
        for _ in range(int(20 * seconds / 0.05) + 2):
            time.sleep(0.05)
            out = {m: [s.message for s in self.observer.since(self.observer.states, start, m)]
                   for m in self.rig.module_ids}
            if max((len(v) for v in out.values()), default=0) >= wanted:
                break
        return out

    def dwell(self, seconds: float) -> dict[str, list[ModuleState]]:
        out = self._states(seconds)
        self._clock += seconds  # of the rig's time, which its states count (a slow machine's
        # wall clock runs ahead of it)
        return out

    def elapsed(self) -> float:
        return self._clock


class RigMover(RigWatcher):
    """A calibration's rig over zenoh: a :class:`co3mandr.rig.client.RigClient`'s commands and a
    :class:`co3mandr.rig.observe.RigObserver`'s module states."""

    def __init__(self, client: Any, observer: Any, rig: Rig) -> None:
        super().__init__(observer, rig)
        self.client = client

    def rest(self) -> dict[str, CableReading]:
        reply = self.client.command("rest")
        if not reply.ok:
            raise RuntimeError(f"the coordinator has no rest pose: {reply.message}; start the "
                               f"rig with the payload at rest where its world frame is")
        ids = [m for m in str(reply.data["modules"]).split(",") if m]
        return {m: rest_reading(r) for m, r in zip(ids, reply.data["readings"], strict=True)}

    def place(self, found: Calibration, watch: bool = False) -> None:
        ids, bases, headings, offsets = place_args(self.rig, found)
        reply = self.client.command("place", {"modules": ",".join(ids), "bases": bases,
                                              "headings": headings,
                                              "length_offsets": offsets, "watch": watch})
        if not reply.ok:
            raise RuntimeError(f"the coordinator did not take the modules' places: "
                               f"{reply.message}")

    def goto(self, position: Sequence[float], rpy: Sequence[float]) -> None:
        rotates = 3 in self.rig.dof or 5 in self.rig.dof
        started = self._rig_now()
        outcome = self.client.goto(position, rpy if rotates else None)
        if not outcome.ok:
            raise RuntimeError(f"goto {tuple(position)}: {outcome.message}")
        self._states(SETTLE)
        self._clock += self._rig_now() - started

    def _rig_now(self) -> float:
        """The rig's time (:meth:`co3mandr.rig.observe.RigObserver.rig_time`); RuntimeError
        while no coordinator's status says it."""
        t = self.observer.rig_time()
        if t is None:
            raise RuntimeError("no status from the rig's coordinator: is it running?")
        return t


# ---------------------------------------------------------------------------- the outputs


def calibrated_text(path: str | Path, result: Calibration) -> tuple[str, str]:
    """The rig file's text with every module's base pose and length zero as found (a module
    given by ``anchor`` gets ``base`` at that exit point instead) and the anchor watch on,
    comments kept, and the diff; the new text must still be a valid rig."""
    path = Path(path)
    before = path.read_text()
    doc = tomlkit.parse(before)
    modules = doc.get("modules")
    if not isinstance(modules, AoT):
        raise ValueError(f"{path}: no [[modules]] tables")
    settings = result.settings()
    for table in modules:
        values = settings.get(str(table.get("id")))
        if values is None:
            continue
        if "anchor" in table:
            del table["anchor"]
        for key, value in values.items():
            table[key] = value
    safety = doc.get("safety")
    if safety is None:
        safety = tomlkit.table()
        doc["safety"] = safety
    safety["anchor_watch"] = True  # the base poses are known now: watch them
    after = tomlkit.dumps(doc)
    rig_from_dict(tomlkit.parse(after).unwrap(), str(path))
    diff = "".join(difflib.unified_diff(before.splitlines(keepends=True),
                                        after.splitlines(keepends=True),
                                        str(path), "calibrated"))
    return after, diff


def report(rig: Rig, r: Run, truth: Mapping[str, tuple[np.ndarray, float, float]] | None = None
           ) -> str:
    """The run as markdown: the poses, the condition, each estimate with its 3-sigma bound
    and residuals (and, given the ``truth``, its error)."""
    c = r.result
    lines = [f"# Calibration of {rig.name}", "",
             f"{c.poses} poses (planned: condition {r.plan.condition:.3g}; at the solution "
             f"{c.condition:.3g}), {r.motion_s:.1f} s of motion; solved in {c.solve_s:.2f} s "
             f"of CPU ({c.iterations} evaluations); residual scale {c.residual_scale:.2f} of "
             f"the noise model.", "", "Poses (COM, m):", ""]
    lines += [f"- {k + 1}: ({', '.join(f'{v:.3f}' for v in p)})"
              for k, (p, _) in enumerate(r.plan.poses)]
    head = "| module | base (m) | 3 sigma (mm) | heading (deg) | 3 sigma | length zero (mm) " \
           "| 3 sigma | rms length (mm) | rms direction (mrad) |"
    if truth:
        head += " error base (mm) | heading (deg) | zero (mm) |"
    lines += ["", head, "|" + "---|" * (head.count("|") - 1)]
    for m in c.modules.values():
        row = (f"| {m.id} | ({', '.join(f'{v:.4f}' for v in m.base)}) | "
               f"{1000 * max(m.base_3sigma):.1f} | {math.degrees(m.heading):.3f} | "
               f"{math.degrees(m.heading_3sigma):.3f} | {1000 * m.length_zero:.1f} | "
               f"{1000 * m.length_zero_3sigma:.1f} | {1000 * m.length_rms:.2f} | "
               f"{1000 * m.direction_rms:.2f} |")
        if truth:
            base, heading, zero = truth[m.id]
            row += (f" {1000 * float(np.linalg.norm(np.asarray(m.base) - base)):.1f} | "
                    f"{math.degrees(m.heading - heading):.3f} | "
                    f"{1000 * (m.length_zero - zero):.1f} |")
        lines.append(row)
    hung = [m for m in c.modules.values() if m.cable_mass is not None]
    if hung:
        lines += ["", "Cables (mass per metre, estimated beside the placement; the rig file's "
                  "is left as it is):", "", "| module | rig file (kg/m) | estimate (kg/m) | "
                  "3 sigma |", "|---|---|---|---|"]
        lines += [f"| {m.id} | {rig.module(m.id).cable_mass:.4f} | {m.cable_mass:.4f} | "
                  f"{m.cable_mass_3sigma:.4f} |" for m in hung]
    return "\n".join(lines) + "\n"
