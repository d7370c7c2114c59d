"""E5, the gap crossing (issue 31): a bridge part carried from one bank over an 8 m gap to the
other by modules that relocate, one at a time, on the plan of :mod:`coordinator.planner`; then
the same by glides, stacks of modules that drive while they carry (:mod:`coordinator.glide`).

Beyond the paper (its limits section names it: its modules are static): the figures are issue
31's targets, not the paper's. It runs on the shipped ``gap-crossing`` rig unless the rig given
has mobile modules of its own.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from co3mandr.bench.harness import Harness
from co3mandr.experiments.base import SLOWEST, Experiment, Progress, Result, Row, nothing
from coordinator.planner import CarryPlanner
from schemas.messages import CoordinatorMode, OperatorCommand, OperatorReply
from schemas.rig import Rig
from schemas.rigfile import load_rig

LIFT = 8.0  # s: the lift to the hold pose before the carry
SLACK = 60.0  # s of the rig's time the carry may take beyond its plan
GAP = (0.0, 8.0)  # m: the gap of the shipped rig, x between the banks


def cross_rig(rig: Rig) -> Rig:
    """The rig E5 runs on: ``rig`` if it has mobile modules, else the shipped gap crossing."""
    if any(m.mobility is not None for m in rig.modules):
        return rig
    from co3mandr.shipped import rig_path

    return load_rig(rig_path("gap-crossing"))


def far_goal(rig: Rig) -> tuple[float, float, float]:
    """E5's goal: the workspace's far end, 3 m in, at the hold height."""
    hold = rig.control.hold_position
    return (rig.workspace.hi[0] - 3.0, hold[1], hold[2])


def _lifted(rig: Rig, goal: tuple[float, float, float] | None
            ) -> tuple[Rig, tuple[float, float, float], Harness]:
    """E5's rig (:func:`cross_rig`), its goal (default :func:`far_goal`) and its harness with
    the payload lifted to its hold."""
    rig = cross_rig(rig)
    h = Harness(rig, seed=5, latency_steps=1, bus_latency_steps=1)
    h.run(LIFT)
    return rig, goal or far_goal(rig), h


def _sample(series: dict[str, Any], h: Harness, t0: float, expected: float,
            progress: Progress) -> None:
    """One sample of a crossing's series (its time, the payload, each base's x) and its
    progress against its plan's ``expected`` time."""
    series["t"].append(h.t - t0)
    series["payload"].append([float(v) for v in h.world.position])
    for i, m in enumerate(h.rig.module_ids):
        series["bases"][m].append(float(h.world.base_poses[i].base[0]))
    progress(min((h.t - t0) / max(expected, 1e-9), 1.0))


def run_cross(rig: Rig, progress: Progress = nothing,
              goal: tuple[float, float, float] | None = None) -> Result:
    """E5 in the harness: lift, plan the carry from the hold pose to ``goal`` (default: the
    workspace's far end at the hold height, 3 m in), make it, and measure every relocation."""
    rig, goal, h = _lifted(rig, goal)
    core, world = h.coordinator, h.world
    start = tuple(float(v) for v in core.estimator.position)
    planner = CarryPlanner(rig)
    began = time.process_time()
    plan = planner.plan(start, goal)
    plan_s = time.process_time() - began
    reach = planner.reach(start, goal)
    notes = plan.lines()
    ours: dict[str, Any] = {
        "plan_ok": plan.ok, "plan_cpu_s": plan_s, "plan_steps": len(plan.steps),
        "plan_s": plan.time, "distance_m": float(np.linalg.norm(np.subtract(goal, start))),
        "start_reach_m": reach, "gap_m": GAP[1] - GAP[0]}
    series: dict[str, Any] = {"t": [], "payload": [], "bases": {m: [] for m in rig.module_ids},
                              "sites": {m.id: list(m.mobility.sites) for m in rig.modules
                                        if m.mobility is not None}, "goal": list(goal)}
    if not plan.ok:
        return Result("cross", rig.name, False, ours, series, notes)
    reply = h.command("carry", steps=[s.args() for s in plan.steps], margin=plan.margin)
    if not reply.ok:
        raise RuntimeError(f"the carry was refused: {reply.message}")
    relocations: list[dict[str, Any]] = []
    current: dict[str, Any] | None = None
    least_headroom, least_tension, trips, safe = math.inf, math.inf, 0, 0
    t_max = np.array([m.t_max for m in rig.modules])
    t0, every = h.t, max(1, round(0.05 / h.dt))
    limit = plan.time + SLACK
    for k in range(round(limit / h.dt)):  # bounded: the plan's time and its slack
        h.step()
        r = core.relocation
        tensions = world.tensions
        if current is not None and core.relocations != current["number"]:
            relocations.append(current)  # the next began in the cycle this one ended
            current = None
        if r is not None and current is None:
            current = {"module": r.module_id, "number": core.relocations,
                       "held": core.director.goal.copy(), "worst": 0.0,
                       "low": math.inf, "high": 0.0, "t0": h.t, "stood": None, "found": None}
        if current is not None:
            current["worst"] = max(current["worst"],
                                   float(np.linalg.norm(world.position - current["held"])))
            current["low"] = min(current["low"], float(tensions.min()))
            current["high"] = max(current["high"], float((tensions - t_max).max()))
            i = world.index(current["module"])
            if current["stood"] is None and r is not None and r.phase == "settle":
                current["stood"] = h.t
            if current["found"] is None and r is not None and r.phase == "ramp-in":
                truth = world.base_poses[i]
                current["found"] = h.t
                current["base_error_m"] = float(np.linalg.norm(
                    core.placement.bases[i] - np.asarray(truth.base)))
                current["heading_error_deg"] = math.degrees(abs(math.remainder(
                    float(core.placement.headings[i]) - truth.heading, math.tau)))
                odometry = world.odometry(current["module"])
                current["odometry_error_m"] = float(np.linalg.norm(
                    np.asarray(odometry.position) - np.asarray(truth.base)))
            if r is None:
                relocations.append(current)
                current = None
        else:
            least_headroom = min(least_headroom, float((t_max - tensions).min()))
            least_tension = min(least_tension, float(tensions.min()))
        if core.watch.reason and not trips:
            notes.append(f"at {h.t - t0:.1f} s: {core.watch.reason}")
        trips += bool(core.watch.reason)
        safe += core.mode is CoordinatorMode.SAFE
        if k % every == 0:
            _sample(series, h, t0, plan.time, progress)
        carry = core.carry
        if carry is not None and carry.over:
            break
    carry = core.carry
    if carry is None:
        raise RuntimeError("the carry never began")
    ours.update({
        "done": carry.done, "carry": carry.words(), "time_s": h.t - t0,
        "relocations": len(relocations),
        "relocation_worst_mm": max((r["worst"] for r in relocations), default=math.nan) * 1e3,
        "relocation_least_n": min((r["low"] for r in relocations), default=math.nan),
        "relocation_over_ceiling_n": max((r["high"] for r in relocations), default=math.nan),
        "base_worst_mm": max((r.get("base_error_m", math.nan) for r in relocations),
                             default=math.nan) * 1e3,
        "heading_worst_deg": max((r.get("heading_error_deg", math.nan) for r in relocations),
                                 default=math.nan),
        "odometry_worst_mm": max((r.get("odometry_error_m", math.nan) for r in relocations),
                                 default=math.nan) * 1e3,
        "estimate_after_s": max((r["found"] - r["stood"] for r in relocations
                                 if r["found"] is not None and r["stood"] is not None),
                                default=math.nan),
        "least_headroom_n": least_headroom, "least_tension_n": least_tension,
        "goal_error_mm": float(np.linalg.norm(world.position - np.asarray(goal))) * 1e3,
        "anchor_watch_trips": trips, "safe_cycles": safe})
    series["relocations"] = [{k: (float(v) if isinstance(v, float | np.floating) else v)
                              for k, v in r.items() if k != "held"} for r in relocations]
    notes.append(f"the carry: {carry.words()}")
    notes += [f"relocation {k + 1}, {r['module']}: the payload {r['worst'] * 1e3:.1f} mm off "
              f"its hold, the least tension {r['low']:.0f} N, its new base "
              f"{r.get('base_error_m', math.nan) * 1e3:.1f} mm and "
              f"{r.get('heading_error_deg', math.nan):.2f} deg off (its odometry "
              f"{r.get('odometry_error_m', math.nan) * 1e3:.0f} mm)"
              for k, r in enumerate(relocations)]
    return Result("cross", rig.name, False, ours, series, notes)


def run_glide(rig: Rig, progress: Progress = nothing,
              goal: tuple[float, float, float] | None = None) -> dict[str, Any]:
    """E5 by glides in the harness: lift, plan the carry by glides (stacks of modules that
    drive while they carry) from the hold pose to ``goal``, make it, and measure the payload
    against its path (the straight line to the goal) over the whole crossing and against its
    reference while it glides; returns the figures (``glide_``...) and the series."""
    rig, goal, h = _lifted(rig, goal)
    core, world = h.coordinator, h.world
    start = np.asarray(core.estimator.position, dtype=float)
    began = time.process_time()
    plan = CarryPlanner(rig, glide=True).plan(tuple(float(v) for v in start), goal)
    out: dict[str, Any] = {"glide_plan_ok": plan.ok, "glide_plan_cpu_s":
                           time.process_time() - began, "glide_plan_steps": len(plan.steps),
                           "glide_plan_s": plan.time, "glide_plan": plan.lines()}
    if not plan.ok:
        return out
    reply = h.command("carry", steps=[s.args() for s in plan.steps], margin=plan.margin)
    if not reply.ok:
        raise RuntimeError(f"the glided carry was refused: {reply.message}")
    line = np.asarray(goal, dtype=float) - start
    length = float(np.linalg.norm(line))
    line /= length
    t_max = np.array([m.t_max for m in rig.modules])
    off_path = off_reference = base_worst = 0.0
    least_headroom, least_tension, trips, safe = math.inf, math.inf, 0, 0
    glide: Any = None
    t0, every = h.t, max(1, round(0.05 / h.dt))
    series: dict[str, Any] = {"t": [], "payload": [], "bases": {m: [] for m in rig.module_ids}}
    for k in range(round((plan.time + SLACK) / h.dt)):  # bounded: the plan's time and slack
        h.step()
        d = world.position - start
        along = min(max(float(d @ line), 0.0), length)
        off_path = max(off_path, float(np.linalg.norm(d - along * line)))
        g, ref = core.glide, core.director.reference
        if g is not None and g.phase == "drive" and ref is not None:
            off_reference = max(off_reference, float(np.linalg.norm(ref.position -
                                                                    world.position)))
        if glide is not None and g is not glide and glide.found:  # the last one placed
            for m, found in glide.found.items():
                base_worst = max(base_worst, math.dist(found.base,
                                                       world.base_poses[world.index(m)].base))
        glide = g
        tensions = world.tensions
        least_headroom = min(least_headroom, float((t_max - tensions).min()))
        least_tension = min(least_tension, float(tensions.min()))
        trips += bool(core.watch.reason)
        safe += core.mode is CoordinatorMode.SAFE
        if k % every == 0:
            _sample(series, h, t0, plan.time, progress)
        if core.carry is not None and core.carry.over:
            break
    carry = core.carry
    if carry is None:
        raise RuntimeError("the glided carry never began")
    out.update({"glide_done": carry.done, "glide_carry": carry.words(),
                "glide_time_s": h.t - t0, "glides": core.glides,
                "glide_off_path_mm": off_path * 1e3,
                "glide_off_reference_mm": off_reference * 1e3,
                "glide_base_worst_mm": base_worst * 1e3,
                "glide_least_headroom_n": least_headroom,
                "glide_least_tension_n": least_tension,
                "glide_goal_error_mm": float(np.linalg.norm(world.position - np.asarray(goal)))
                * 1e3, "glide_anchor_watch_trips": trips, "glide_safe_cycles": safe,
                "glide_series": series})
    return out




def run_live(rig: Rig, glide: bool, progress: Progress, work: Path,
             goal: tuple[float, float, float] | None = None) -> dict[str, Any]:
    """E5 on the multi-process rig on the sim's clock (``live_``... figures): the carry
    planned off the coordinator as ``co3mandr carry`` plans it (by glides if ``glide``), made
    by the coordinator, followed by its status; the payload's truth from the sim's pose,
    the bases' from the sim's stats. Measured: the payload off its hold in every relocation,
    off its path (the line to the goal) over the whole crossing, each base where the
    coordinator has it against its truth at the end."""
    from co3mandr.rig.launch import LiveRig
    from schemas import keys

    rig = cross_rig(rig)
    goal = goal or far_goal(rig)
    name = "live_glide_" if glide else "live_"
    work.mkdir(parents=True, exist_ok=True)
    with LiveRig(Path(rig.source), work / ("logs-glide" if glide else "logs"), clock="sim",
                 observe={"setpoints": False, "states": False, "history": 100}) as live:
        live.wait_lifted(timeout=LIFT * 5 / SLOWEST)
        client, observer = live.client(), live.observer
        pose = observer.pose()
        assert pose is not None
        plan = client.carry_plan(rig, goal, glide=glide)
        if not plan.ok:
            return {f"{name}done": False, f"{name}carry": f"no plan: {plan.reason}"}
        reply = client.send("carry", {"steps": [s.args() for s in plan.steps],
                                      "margin": plan.margin})
        if not reply.ok:
            raise RuntimeError(f"the live carry was refused: {reply.message}")
        start = np.asarray(pose.position, dtype=float)
        line = np.asarray(goal, dtype=float) - start
        length = float(np.linalg.norm(line))
        line /= length
        t0, words, last, worst_at = pose.t, "", pose, ""
        off_path = held_worst = 0.0
        held: np.ndarray | None = None
        deadline = time.monotonic() + (plan.time + SLACK) / SLOWEST
        while time.monotonic() < deadline:  # bounded: the plan's time and slack, slowly run
            time.sleep(0.01)
            pose, status = observer.pose(), observer.latest_status()
            if pose is None or status is None:
                continue
            last = pose
            p = np.asarray(pose.position, dtype=float)
            d = p - start
            off = float(np.linalg.norm(d - min(max(float(d @ line), 0.0), length) * line))
            if off > off_path:
                off_path, worst_at = off, f"{pose.t - t0:.1f} s in, {status.carry}"
            relocating = status.relocating and "," not in status.relocating
            if relocating and held is None:
                held = np.asarray(status.target, dtype=float)
            elif not relocating:
                held = None
            if held is not None:
                held_worst = max(held_worst, float(np.linalg.norm(p - held)))
            words = status.carry
            progress(min((pose.t - t0) / max(plan.time, 1e-9), 1.0))
            if words.startswith(("done", "failed")) or pose.t - t0 > plan.time + SLACK:
                break
        stats = client.bridge.query(keys.sim_stats(rig.name),
                                    OperatorCommand("stats").encode(), timeout=5.0)
        truth = OperatorReply.decode(stats[0]).data.get("bases", []) if stats else []
        bases = client.command("bases").data.get("bases", [])
        base_worst = max((math.dist(b, t) for b, t in zip(bases, truth, strict=False)),
                         default=math.nan)
        final = observer.pose() or last
        status = observer.latest_status()
        return {f"{name}done": words.startswith("done"), f"{name}carry": words,
                f"{name}time_s": final.t - t0, f"{name}steps": len(plan.steps),
                f"{name}off_path_mm": off_path * 1e3, f"{name}off_path_at": worst_at,
                f"{name}relocation_worst_mm": held_worst * 1e3 if not glide else math.nan,
                f"{name}base_worst_mm": base_worst * 1e3,
                f"{name}goal_error_mm": float(np.linalg.norm(
                    np.asarray(final.position) - np.asarray(goal))) * 1e3,
                f"{name}realtime_factor": status.realtime_factor if status else 0.0}


class Cross(Experiment):
    """E5: a bridge part carried over a gap by modules that relocate (issue 31's targets)."""

    name = "cross"
    title = "E5 gap crossing"
    paper: ClassVar[dict[str, Any]] = {
        "relocation_worst_mm": 5.0, "base_worst_mm": 10.0, "heading_worst_deg": 0.5,
        "estimate_after_s": 10.0, "plan_cpu_s": 10.0, "gap_m": 8.0,
        "anchor_watch_trips": 0, "glide_off_path_mm": 20.0}
    note = ("beyond the paper, whose modules are static; the targets are issue 31's: the "
            "payload within 5 mm during every relocation of 1-3 m, every new base within 10 mm "
            "and 0.5 deg within 10 s of being set down from odometry up to 5 % off, a plan "
            "within 10 s, a gap of at least 8 m crossed at least three times as far as the "
            "starting placement reaches, no false trip; by modules that drive while they "
            "carry, the payload within 2 cm of its path over the whole crossing")

    live = True

    def run(self, rig: Rig, progress: Progress = nothing, live: bool = False,
            work: Path | None = None) -> Result:
        """E5 in the harness, by relocations then by glides; ``live``: then both on the
        multi-process rig on the sim's clock too."""
        a, b = (0.3, 0.6) if live else (0.6, 1.0)
        result = run_cross(rig, lambda f: progress(a * f))
        glided = run_glide(rig, lambda f: progress(a + (b - a) * f))
        result.series["glide"] = glided.pop("glide_series", {})
        result.notes.extend(["by glides:", *glided.pop("glide_plan"),
                             f"the glided carry: {glided.get('glide_carry', 'none')}"])
        result.ours.update(glided)
        if live:
            if work is None:
                raise ValueError("a live run needs a folder for its files (work)")
            result.ours.update(run_live(rig, False, lambda f: progress(0.6 + 0.2 * f), work))
            result.ours.update(run_live(rig, True, lambda f: progress(0.8 + 0.2 * f), work))
            result.notes.append(f"live: {result.ours.get('live_carry')}; by glides: "
                                f"{result.ours.get('live_glide_carry')}")
        return result

    def rows(self, result: Result) -> list[Row]:
        """The figures beside issue 31's targets."""
        o, p = result.ours, self.paper
        reach = o.get("start_reach_m", math.nan)
        return [
            ("plan found, CPU s", o.get("plan_cpu_s"), p["plan_cpu_s"]),
            ("plan: steps, expected s", f"{o.get('plan_steps')}, {o.get('plan_s', 0):.0f}", "-"),
            ("carried, m (start placement reaches, m)",
             f"{o.get('distance_m', 0):.1f} ({reach:.1f})", ">= 3 x its reach"),
            ("gap crossed, m", o.get("gap_m"), p["gap_m"]),
            ("done", o.get("done"), True),
            ("time taken, s", o.get("time_s"), "-"),
            ("relocations", o.get("relocations"), "-"),
            ("payload off its hold in a relocation, worst, mm", o.get("relocation_worst_mm"),
             p["relocation_worst_mm"]),
            ("least tension in a relocation, N", o.get("relocation_least_n"), "> 0"),
            ("above a ceiling in a relocation, worst, N", o.get("relocation_over_ceiling_n"),
             "<= 0"),
            ("new base off its truth, worst, mm", o.get("base_worst_mm"), p["base_worst_mm"]),
            ("new heading off its truth, worst, deg", o.get("heading_worst_deg"),
             p["heading_worst_deg"]),
            ("odometry off its truth, worst, mm", o.get("odometry_worst_mm"), "-"),
            ("base estimated after set-down, worst, s", o.get("estimate_after_s"),
             p["estimate_after_s"]),
            ("least headroom below a ceiling outside relocations, N",
             o.get("least_headroom_n"), "> 0"),
            ("payload off its goal at the end, mm", o.get("goal_error_mm"), "-"),
            ("anchor watch trips (cycles)", o.get("anchor_watch_trips"),
             p["anchor_watch_trips"]),
            ("SAFE cycles", o.get("safe_cycles"), 0),
            ("by glides: plan found, CPU s", o.get("glide_plan_cpu_s"), p["plan_cpu_s"]),
            ("by glides: done, glides, time taken s",
             f"{o.get('glide_done')}, {o.get('glides')}, {o.get('glide_time_s', math.nan):.0f}",
             "True, -, -"),
            ("by glides: payload off its path, worst, mm", o.get("glide_off_path_mm"),
             p["glide_off_path_mm"]),
            ("by glides: payload off its reference while gliding, worst, mm",
             o.get("glide_off_reference_mm"), "-"),
            ("by glides: glided base off its truth once placed, worst, mm",
             o.get("glide_base_worst_mm"), "-"),
            ("by glides: least headroom below a ceiling, N", o.get("glide_least_headroom_n"),
             "> 0"),
            ("by glides: least tension, N", o.get("glide_least_tension_n"), "> 0"),
            ("by glides: payload off its goal at the end, mm", o.get("glide_goal_error_mm"),
             "-"),
            ("by glides: anchor watch trips, SAFE cycles",
             f"{o.get('glide_anchor_watch_trips')}, {o.get('glide_safe_cycles')}", "0, 0"),
            *([("live: done, time s, payload off its hold in a relocation mm",
                f"{o.get('live_done')}, {o.get('live_time_s', math.nan):.0f}, "
                f"{o.get('live_relocation_worst_mm', math.nan):.1f}", "True, -, 5"),
               ("live: payload off its path mm, base off its truth at the end mm",
                f"{o.get('live_off_path_mm', math.nan):.1f}, "
                f"{o.get('live_base_worst_mm', math.nan):.1f}", "-, 10"),
               ("live by glides: done, time s, payload off its path mm",
                f"{o.get('live_glide_done')}, {o.get('live_glide_time_s', math.nan):.0f}, "
                f"{o.get('live_glide_off_path_mm', math.nan):.1f}", "True, -, 20"),
               ("live by glides: base off its truth at the end mm",
                o.get("live_glide_base_worst_mm"), 20.0)] if "live_done" in o else [])]

    def draw(self, result: Result, ax: Any, side: Any) -> None:
        """Each base's track and the payload's x over time; the banks, sites and the
        payload's path in elevation beside."""
        s = result.series
        t = np.asarray(s.get("t", []))
        for module, xs in s.get("bases", {}).items():
            if len(xs):
                ax.plot(t, xs, label=f"{module}'s base")
        if s.get("payload"):
            ax.plot(t, np.asarray(s["payload"])[:, 0], "k", lw=2, label="payload")
        glided = s.get("glide", {})
        if glided.get("payload"):
            ax.plot(glided["t"], np.asarray(glided["payload"])[:, 0], "k--", lw=2,
                    label="payload, by glides")
        ax.axhspan(GAP[0], GAP[1], color="tab:blue", alpha=0.1, label="the gap")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("x (m)")
        side.axvspan(GAP[0], GAP[1], color="tab:blue", alpha=0.1, label="the gap")
        side.plot([min(-12.0, GAP[0] - 12.0), GAP[0]], [0, 0], "brown", lw=3, label="banks")
        side.plot([GAP[1], GAP[1] + 12.0], [0, 0], "brown", lw=3)
        for module, sites in s.get("sites", {}).items():
            xs = [p[0] for p in sites]
            side.plot(xs, [0.05] * len(xs), "v", ms=5, label=f"{module}'s sites")
        if s.get("payload"):
            p = np.asarray(s["payload"])
            side.plot(p[:, 0], p[:, 2], "k", lw=2, label="payload's path")
        side.set_xlabel("x (m)")
        side.set_ylabel("z (m)")
