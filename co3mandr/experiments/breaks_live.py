"""The cable-break campaign's sample on the multi-process rig (issue 34): each break on a rig
launched afresh (the sim, one agent per module and the coordinator as processes over zenoh,
on the sim's clock), lifted to its hold, then held or moved by a goto, a random member's
cable cut over ``co3mandr/<rig>/sim/fault`` at a random time, and the payload watched for
:data:`~co3mandr.experiments.breaks.WATCH` s of the rig's time through the wire alone: the
true pose and tensions (``SimPose``), the modules' states and the coordinator's status.

Per break, as :class:`~co3mandr.experiments.breaks.Break`: detection as the wire shows it
(the cut module's first FAULT state, or the first status without it, in the rig's time of
the newest pose then: within a few poses' 5 ms), isolation (the coordinator's members at the
end are the rest), SAFE, the worst distance from the path (the straight segment of the goto,
or the held point), the rest's true peak tension, and lost as the harness's campaign counts
it. Recovery and the RMS after it are the harness's figures only.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from co3mandr.experiments.base import SLOWEST, Progress, nothing
from co3mandr.experiments.breakrecord import CLEAR, GROUND, WATCH, Break, lost_why
from co3mandr.rig.observe import RigObserver
from coordinator.workspace import Reach
from schemas import keys
from schemas.frames import quat_to_matrix
from schemas.link import FaultKind, SimFault
from schemas.messages import CoordinatorMode, ModuleMode
from schemas.rig import Rig

PHASES = ("hold", "goto")
"""What the launched rig is doing when its cable breaks."""
POLL = 0.005  # s of wall clock between looks at the wire


def live_breaks(rig: Rig, count: int = 20, seed: int = 0, work: Path | None = None,
                progress: Progress = nothing) -> list[Break]:
    """``count`` breaks on ``rig`` launched afresh for each (in ``work``, its logs), the
    phases in turn and the member and time drawn from ``seed``."""
    if work is None:
        raise ValueError("a live sample needs a folder for its files (work)")
    rng = np.random.default_rng([seed, 34, 1])
    reach = Reach(rig)
    out = []
    for k in range(count):
        pick, share = float(rng.uniform()), float(rng.uniform(0.05, 0.9))
        out.append(live_break(rig, PHASES[k % len(PHASES)], pick, share, reach,
                              work / f"break-{k:02d}"))
        progress((k + 1) / count)
    return out


def _distance_to_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    span = float(ab @ ab)
    s = 0.0 if span == 0.0 else min(max(float((p - a) @ ab) / span, 0.0), 1.0)
    return float(np.linalg.norm(p - (a + s * ab)))


def live_break(rig: Rig, phase: str, pick: float, share: float, reach: Reach,
               work: Path) -> Break:
    """One break on a freshly launched ``rig``: ``share`` of the way through ``phase`` (the
    hold's 2 s, or a goto a tenth of the box's least side along its first axis), the member
    at ``pick`` of the members cut; RuntimeError where the rig does not lift or runs slower
    than :data:`SLOWEST` of real time."""
    from co3mandr.rig.launch import LiveRig

    work.mkdir(parents=True, exist_ok=True)
    with LiveRig(Path(rig.source), work / "logs", clock="sim",
                 observe={"setpoints": False, "history": 4000}) as live:
        live.wait_lifted(timeout=40.0 / SLOWEST)
        client, observer = live.client(), live.observer
        first = observer.pose()
        assert first is not None
        start = np.asarray(first.position, dtype=float)
        goal, duration = start.copy(), 2.0
        if phase == "goto":
            extent = np.subtract(rig.workspace.hi, rig.workspace.lo)
            goal[rig.dof[0]] += 0.1 * float(min(extent[a] for a in rig.dof if a < 3))
            reply = client.command("goto", {"position": goal.tolist()})
            if not reply.ok:
                raise RuntimeError(f"{rig.name}: goto {goal.tolist()}: {reply.message}")
            duration = float(reply.data.get("duration_s", 2.0))
        _wait_rig_time(observer, first.t + share * duration)
        status = observer.latest_status()
        assert status is not None
        members = tuple(status.members)
        module = members[min(int(pick * len(members)), len(members) - 1)]
        rest = [m for m in members if m != module]
        pose = observer.pose()
        assert pose is not None
        can_carry = reach.holds(np.asarray(pose.position), quat_to_matrix(pose.quaternion),
                                rest)
        t_cut, mono_cut = pose.t, time.monotonic()
        live.bridge.publisher(keys.sim_fault(rig.name)).put(
            SimFault(module=module, fault=FaultKind.CUT_CABLE))
        detected, safe = None, False
        for _ in range(int(WATCH / SLOWEST / POLL) + 10):  # bounded; the rig's time ends it
            now = observer.pose()
            assert now is not None
            state, status = observer.latest_state(module), observer.latest_status()
            if detected is None and ((state is not None and state.mode is ModuleMode.FAULT)
                                     or (status is not None and module not in status.members)):
                detected = now.t - t_cut
            safe |= status is not None and status.mode == CoordinatorMode.SAFE
            if now.t - t_cut >= WATCH:
                break
            time.sleep(POLL)
        else:
            raise RuntimeError(f"the live rig ran slower than {SLOWEST:g} of real time")
        status = observer.latest_status()
        assert status is not None
        isolated = module not in status.members and set(rest) <= set(status.members)
        poses = [s.message for s in observer.since(observer.poses, mono_cut)]
    i_rest = [rig.module_ids.index(m) for m in rest]
    t_max = np.array([rig.module(m).t_max for m in rest])
    worst, peak, grounded, floor = 0.0, 0.0, False, rig.sim.ground_z
    for p in poses:
        position = np.asarray(p.position, dtype=float)
        worst = max(worst, _distance_to_segment(position, start, goal))
        peak = max(peak, float(np.max(np.asarray(p.tensions)[i_rest] / t_max)))
        grounded |= position[2] <= floor + GROUND and start[2] > floor + CLEAR
    why = lost_why(worst, grounded, peak)
    return Break(rig.name, phase, module, round(t_cut, 4), 0, bool(can_carry),
                 None if detected is None or math.isnan(detected) else detected, isolated,
                 safe, None, worst * 1e3, None, peak * 100.0, bool(why), why)


def _wait_rig_time(observer: RigObserver, t: float) -> None:
    """Until the newest true pose is at rig time ``t`` (RuntimeError if the rig runs slower
    than :data:`SLOWEST` of real time)."""
    def there() -> bool:
        pose = observer.pose()
        return pose is not None and pose.t >= t

    if not observer.wait_until(there, 60.0 / SLOWEST, POLL):
        raise RuntimeError(f"the live rig did not reach its time {t:.2f} s")
