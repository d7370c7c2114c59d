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
from schemas.frames import rpy_to_matrix
from schemas.messages import ModuleState, SimDisturbance
from schemas.rig import Rig, rig_from_dict
from sim.hand import HandPose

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


def drift(states: Mapping[str, Sequence[ModuleState]], seconds: float) -> float:
    """How fast the far end of the fastest cable moved over a dwell (m/s): the change of its
    length and of its direction times its length, between the dwell's first and last fifth
    (a drum's own speed is no measure: the tension loop turns it to and fro all the time)."""
    fastest = 0.0
    for seen in states.values():
        n = len(seen) // 5
        if n == 0:
            continue
        first, last = average(seen[:n]), average(seen[-n:])
        moved = math.hypot(last.length - first.length, last.length * float(
            np.linalg.norm(np.subtract(last.u, first.u))))
        fastest = max(fastest, moved / (0.8 * seconds))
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
        log: Any = None, watch: bool = False) -> Run:
    """Plan, move, read and solve (``log``: a callable for progress lines); the rig moves on
    where the modules were found so far, and stays where they were found at last (with
    ``watch``, the anchor watch then on)."""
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
            fastest = drift(states, DWELL)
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
HAND_TURN = math.radians(8.0)  # the most the scripted hand turns the payload about each axis
HAND_SPEED = 0.4  # m/s: the scripted hand's moves between poses
HAND_HOLD = 2.0  # s: how long it holds each pose
HAND_TIMEOUT = 600.0  # s: the longest a calibration by hand waits for its poses


def hand_poses(rig: Rig, n_poses: int = 12, seed: int = 0) -> tuple[Plan, list[HandPose]]:
    """The poses a person is asked to carry the payload to (the planner's, which make every
    unknown observable) and those the scripted hand carries it to: each turned at random by up
    to :data:`HAND_TURN` about the axes the payload turns about (a hand is no fixture; and the
    turns are what tell a 6-DoF rig's bases from its poses, once no still pose's cables
    balance the weight)."""
    plan = plan_poses(rig, n_poses)
    rng = np.random.default_rng(seed)
    turns = np.array([1.0 if a in rig.dof else 0.0 for a in (3, 4, 5)])
    here = np.asarray(rig.payload.home_position, dtype=float)
    out = []
    for position, rpy in plan.poses:
        distance = float(np.linalg.norm(np.asarray(position) - here))
        turned = np.asarray(rpy) + turns * rng.uniform(-HAND_TURN, HAND_TURN, 3)
        out.append(HandPose(position, tuple(float(v) for v in turned),  # type: ignore[arg-type]
                            max(1.5, distance / HAND_SPEED), HAND_HOLD))
        here = np.asarray(position)
    return plan, out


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
        return drift(states, DWELL) <= STILL and all(states.get(m) for m in rig.module_ids)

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


def placement(rig: Rig, found: Calibration) -> tuple[list[str], list[list[float]],
                                                     list[float], list[float]]:
    """A calibration as the coordinator's ``place`` takes it: the modules, their bases
    (m), headings (rad) and length offsets (m: what their readings lack against the rig
    file's ``length_zero``)."""
    ids = list(found.modules)
    return (ids, [list(found.modules[m].base) for m in ids],
            [found.modules[m].heading for m in ids],
            [found.modules[m].length_zero - rig.module(m).length_zero for m in ids])


class HarnessMover:
    """A calibration's rig in the in-process harness (:class:`co3mandr.harness.Harness`), on
    its own clock: the rig as the coordinator believes it, the world as ``rig.sim`` says."""

    def __init__(self, rig: Rig, seed: int = 0) -> None:
        from co3mandr.harness import Harness

        self.h = Harness(rig, seed=seed, latency_steps=1, bus_latency_steps=1)
        self.h.run(6.0)  # rest, then the lift to the hold

    def rest(self) -> dict[str, CableReading]:
        return {m: rest_reading(r) for m, r in self.h.coordinator.rest.readings().items()}

    def place(self, found: Calibration, watch: bool = False) -> None:
        ids, bases, headings, offsets = placement(self.h.rig, found)
        problem = self.h.coordinator.place(ids, np.asarray(bases), np.asarray(headings),
                                           np.asarray(offsets), watch)
        if problem:
            raise RuntimeError(f"the coordinator did not take the modules' places: {problem}")

    def goto(self, position: Sequence[float], rpy: Sequence[float]) -> None:
        args: dict[str, Any] = {"position": list(position)}
        if 3 in self.h.rig.dof or 5 in self.h.rig.dof:
            args["rpy"] = list(rpy)
        reply = self.h.command("goto", **args)
        if not reply.ok:
            raise RuntimeError(f"goto {position}: {reply.message}")
        self.h.run(float(reply.data["duration_s"]) + SETTLE)

    def dwell(self, seconds: float) -> dict[str, list[ModuleState]]:
        return _harness_dwell(self.h, seconds)

    def elapsed(self) -> float:
        return self.h.t


class HandHarness:
    """A calibration by hand in the in-process harness: the agents with no coordinator (each
    holds its cable at its floor), and the scripted hand (:class:`sim.hand.ScriptedHand`)
    carrying the payload through ``poses`` once the readings at rest are taken."""

    def __init__(self, rig: Rig, poses: Sequence[HandPose], seed: int = 0) -> None:
        from co3mandr.harness import Harness
        from sim.hand import ScriptedHand

        self.h = h = Harness(rig, seed=seed, latency_steps=1, bus_latency_steps=1)
        h.coordinator_alive = False
        for agent in h.agents.values():
            agent.on_coordinator(h.coordinator.epoch, False)
        h.run(3.0)  # every module takes up its slack at its floor
        w = h.world
        self.hand = ScriptedHand(w.mass, float(np.max(w.inertia)), w.position, w.rotation,
                                 poses, h.t + 1.0)
        h.before_step.append(self._carry)
        self._t0 = h.t

    def _carry(self, h: Any) -> None:
        w = h.world
        if h.t >= self.hand.t0 and not self.hand.done(h.t):
            w.set_external_wrench(self.hand.wrench(h.t, w.position, w.rotation, w.velocity,
                                                   w.omega))
        elif self.hand.done(h.t):
            w.set_external_wrench(np.zeros(6))

    def dwell(self, seconds: float) -> dict[str, list[ModuleState]]:
        return _harness_dwell(self.h, seconds)

    def elapsed(self) -> float:
        return self.h.t - self._t0

    def script_s(self) -> float:
        """The hand's script, from now to the payload set down again (s)."""
        return self.hand.end - self.h.t


def _harness_dwell(h: Any, seconds: float) -> dict[str, list[ModuleState]]:
    """Every module's states over ``seconds`` of the harness's time, at the state rate."""
    out: dict[str, list[ModuleState]] = {m: [] for m in h.agents}
    every = max(1, round(h.rig.rates.sim / h.rig.rates.state))
    for k in range(round(seconds / h.dt)):
        h.step()
        if k % every == 0:
            for module_id, agent in h.agents.items():
                out[module_id].append(agent.state())
    return out


class RigWatcher:
    """A calibration's view of a rig over zenoh: a :class:`co3mandr.observe.RigObserver`'s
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
    """A calibration's rig over zenoh: a :class:`co3mandr.client.RigClient`'s commands and a
    :class:`co3mandr.observe.RigObserver`'s module states."""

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
        ids, bases, headings, offsets = placement(self.rig, found)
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
        """The rig's time (:meth:`co3mandr.observe.RigObserver.rig_time`); RuntimeError
        while no coordinator's status says it."""
        t = self.observer.rig_time()
        if t is None:
            raise RuntimeError("no status from the rig's coordinator: is it running?")
        return t


class WireHand:
    """The sim's scripted hand over zenoh (``calibrate --by-hand --sim-hand``): from the sim's
    true pose (its ``SimPose``, on the sim's time), the hand's wrench put as the sim's
    disturbance every ``period`` s on a thread of its own, starting ``lead`` s of sim time
    after the first pose seen; the wrench is taken off at the end."""

    LEAD = 2.0  # s of sim time from the first pose seen to the hand's start

    def __init__(self, bridge: Any, observer: Any, rig: Rig, poses: Sequence[HandPose],
                 lead: float = LEAD, period: float = 0.01) -> None:
        import threading

        from schemas import keys

        self.observer, self.rig, self.poses = observer, rig, list(poses)
        self.lead, self.period = lead, period
        self._put = bridge.publisher(keys.sim_disturbance(rig.name))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="hand", daemon=True)
        self.hand: Any = None

    def __enter__(self) -> WireHand:
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._put.put(SimDisturbance(wrench=(0.0,) * 6))

    def _run(self) -> None:
        from schemas.frames import quat_to_matrix
        from sim.hand import ScriptedHand

        p = self.rig.payload
        inertia = float(np.max(np.linalg.eigvalsh(np.asarray(p.inertia, dtype=float))))
        while not self._stop.wait(self.period):
            pose = self.observer.pose()
            if pose is None:
                continue
            rotation = quat_to_matrix(pose.quaternion)
            if self.hand is None:
                self.hand = ScriptedHand(p.mass, inertia, pose.position, rotation, self.poses,
                                         pose.t + self.lead)
            if self.hand.done(pose.t):
                break
            if pose.t >= self.hand.t0:
                wrench = self.hand.wrench(pose.t, np.asarray(pose.position), rotation,
                                          np.asarray(pose.velocity),
                                          np.asarray(pose.angular_velocity))
                self._put.put(SimDisturbance(wrench=tuple(float(v) for v in wrench)))
        self._put.put(SimDisturbance(wrench=(0.0,) * 6))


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
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- bench calibrate

TAPE = {"base_error": 0.2, "heading_error": math.radians(10.0), "tilt_error": math.radians(5.0),
        "length_zero_error": 0.1}
"""A tape measure's and a compass's errors, for a rig whose ``[sim]`` table sets none."""


def placed(rig: Rig, seed: int) -> Rig:
    """The rig with its modules set down off their rig file's places (``rig.sim``'s errors,
    else :data:`TAPE`'s) by seed ``seed``."""
    import dataclasses

    s = rig.sim
    e = {k: getattr(s, k) or v for k, v in TAPE.items()}
    return dataclasses.replace(rig, sim=dataclasses.replace(
        s, placement_seed=seed, base_error=e["base_error"], heading_error=e["heading_error"],
        tilt_error=e["tilt_error"], length_zero_error=e["length_zero_error"]))


def placement_table(rig: Rig, seeds: Sequence[int], n_poses: int = 12,
                    log: Any = None, by_hand: bool = False
                    ) -> tuple[list[dict[str, float]], dict[str, float]]:
    """Calibrate each seeded placement in the harness (``by_hand``: the scripted hand carries
    the payload, :func:`run_by_hand`); each module's errors against the sim's truth and
    whether its 3-sigma bounds hold them, and their summary."""
    from sim.world import true_placements

    say = log or (lambda _line: None)
    rows: list[dict[str, Any]] = []
    held = checked = 0
    failed = 0
    for seed in seeds:
        truth_rig = placed(rig, seed)
        truth = true_placements(truth_rig)
        try:
            if by_hand:
                _, poses = hand_poses(truth_rig, n_poses, seed)
                hand = HandHarness(truth_rig, poses, seed)
                r = run_by_hand(truth_rig, hand, n_poses, hand.script_s())
            else:
                r = run(truth_rig, HarnessMover(truth_rig, seed=seed), n_poses)
        except RuntimeError as exc:
            failed += 1
            say(f"seed {seed}: failed: {exc}")
            continue
        for place, spec in enumerate(rig.modules):
            est, true = r.result.modules[spec.id], truth[place]
            err = np.asarray(est.base) - np.asarray(true.base)
            errors = [*err.tolist(), est.heading - true.heading,
                      est.length_zero - true.length_zero]
            bounds = [*est.base_3sigma, est.heading_3sigma, est.length_zero_3sigma]
            inside = [abs(e) <= b for e, b in zip(errors, bounds, strict=True)]
            held += sum(inside)
            checked += len(inside)
            rows.append({"seed": seed, "module": spec.id,
                         "base_error_mm": 1000.0 * float(np.linalg.norm(err)),
                         "heading_error_deg": math.degrees(errors[3]),
                         "length_zero_error_mm": 1000.0 * errors[4],
                         "tilt_error_deg": math.degrees(max(
                             abs(est.tilt[0] - true.tilt[0]), abs(est.tilt[1] - true.tilt[1]))),
                         "inside_3sigma": float(sum(inside)) / len(inside),
                         "poses": float(r.result.poses), "motion_s": r.motion_s,
                         "solve_s": r.result.solve_s, "condition": r.result.condition})
        worst = max(x["base_error_mm"] for x in rows if x["seed"] == seed)
        say(f"seed {seed}: worst base error {worst:.1f} mm, motion {r.motion_s:.0f} s, solve "
            f"{r.result.solve_s:.2f} s")
    if not rows:
        raise RuntimeError(f"every one of {failed} placements failed")
    base = np.array([x["base_error_mm"] for x in rows])
    summary = {
        "base_rms_mm": float(np.sqrt(np.mean(base**2))), "base_max_mm": float(base.max()),
        "heading_max_deg": max(abs(x["heading_error_deg"]) for x in rows),
        "length_zero_max_mm": max(abs(x["length_zero_error_mm"]) for x in rows),
        "tilt_max_deg": max(x["tilt_error_deg"] for x in rows),
        "inside_3sigma_pct": 100.0 * held / max(checked, 1),
        "poses": max(x["poses"] for x in rows),
        "motion_max_s": max(x["motion_s"] for x in rows),
        "solve_max_s": max(x["solve_s"] for x in rows),
        "placements_failed": float(failed)}
    return rows, summary
