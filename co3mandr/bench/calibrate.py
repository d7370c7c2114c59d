"""Calibration on the bench: the sim's truth and its scripted hand, never a real rig's.

``co3mandr bench calibrate`` calibrates seeded placements of a rig's modules in the
in-process harness (:class:`HarnessMover`, or :class:`HandHarness` with the sim's scripted
hand carrying the payload) and compares each estimate with the sim's truth
(:func:`placement_table`); ``calibrate --by-hand --sim-hand`` has the sim's scripted hand
carry the payload of a launched rig over zenoh (:class:`WireHand`). The field tool itself
(:mod:`co3mandr.bringup.calibrate`) imports none of this.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from co3mandr.bringup.calibrate import (
    SETTLE,
    CableReading,
    Calibration,
    place_args,
    rest_reading,
    run,
    run_by_hand,
)
from coordinator.poses import Plan, plan_poses
from schemas.messages import ModuleState, SimDisturbance
from schemas.rig import Rig
from sim.hand import HandPose

HAND_TURN = math.radians(8.0)  # the most the scripted hand turns the payload about each axis
HAND_SPEED = 0.4  # m/s: the scripted hand's moves between poses
HAND_HOLD = 2.0  # s: how long it holds each pose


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


class HarnessMover:
    """A calibration's rig in the in-process harness (:class:`co3mandr.bench.harness.Harness`), on
    its own clock: the rig as the coordinator believes it, the world as ``rig.sim`` says."""

    def __init__(self, rig: Rig, seed: int = 0) -> None:
        from co3mandr.bench.harness import Harness

        self.h = Harness(rig, seed=seed, latency_steps=1, bus_latency_steps=1)
        self.h.run(6.0)  # rest, then the lift to the hold

    def rest(self) -> dict[str, CableReading]:
        return {m: rest_reading(r) for m, r in self.h.coordinator.rest.readings().items()}

    def place(self, found: Calibration, watch: bool = False) -> None:
        ids, bases, headings, offsets = place_args(self.h.rig, found)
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
        from co3mandr.bench.harness import Harness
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


TAPE = {"base_error": 0.2, "heading_error": math.radians(10.0), "tilt_error": math.radians(5.0),
        "length_zero_error": 0.1}
"""A tape measure's and a compass's errors, for a rig whose ``[sim]`` table sets none."""


def misplaced(rig: Rig, seed: int) -> Rig:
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
    from sim.world import true_base_poses

    say = log or (lambda _line: None)
    rows: list[dict[str, Any]] = []
    held = checked = 0
    failed = 0
    for seed in seeds:
        truth_rig = misplaced(rig, seed)
        truth = true_base_poses(truth_rig)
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
