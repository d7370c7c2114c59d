"""The cable-break campaign (issue 34): seeded cable breaks at random times during the lift,
the hold, a goto, a path and force amplification, each at full speed with the sim's sensor
noise, on the paper rig, the spatial box and the 32-module bridge, in the harness on the sim's
clock (deterministic for a seed).

Each break is one run: the rig's phase is started from a snapshot of its harness (a deep copy,
so that the lift is made once per rig), run to a random time within the phase, a random member's
cable cut in the world, and the payload watched for :data:`WATCH` s. Per break: the time to
detect (the cut module's agent FAULT, or the coordinator taking it out), whether the right cable
was isolated (it, and no other, taken out), the time to recover (the payload back within
:data:`RECOVERED` of the coordinator's reference and moving with it, for :data:`DWELL` s),
the worst displacement, the RMS after the transient, and the remaining cables' peak tension
against their bounds. A payload is **lost** when it moves more than :data:`LOST` from its path,
touches the ground while its reference is above it, or a remaining cable is pulled past its
``t_max``. Whether the cables left could carry the payload where the break came (the tension
QP's feasibility for its weight at the true pose) splits the figures: where they cannot, no
strategy of tensions holds it (issue 34's controlled set-down is for those).

The reference figures are the campaign of ``Tachia/cdpr-fault-tolerant`` (IPAnema 2, 8 cables,
6-DoF, simulated): 208 breaks, 11 lost (5 %), isolated 208 of 208, detection median 17 ms,
recovered 181 with a median of 0.27 s, 5.6 mm RMS after the transient.
"""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any, ClassVar

import numpy as np

from co3mandr.bench.harness import Harness
from co3mandr.experiments.base import Experiment, Progress, Result, Row, nothing
from co3mandr.experiments.breakrecord import (
    CLEAR,
    DWELL,
    GROUND,
    LOST,
    RECOVERED,
    STILL,
    WATCH,
    Break,
    lost_why,
)
from coordinator.workspace import Reach
from schemas.messages import CoordinatorMode, ModuleMode
from schemas.rig import Rig
from schemas.rigfile import load_rig
from sim.operator import ScriptedOperator, walk

RIGS = ("paper-planar4", "spatial-box8", "bridge32")
"""The campaign's rigs (issue 34), shipped."""
PHASES = ("lift", "hold", "goto", "path", "amplify")
"""What the rig is doing when its cable breaks."""
SHARES = {"paper-planar4": 0.4, "spatial-box8": 0.35, "bridge32": 0.25}
"""Each rig's share of the breaks (the bridge's runs are the dearest)."""
SETTLE = 30.0  # s: the most a lift may take to come to its hold
START = 10.0  # s: the most the first lift may take to start (the modules joining)
REFERENCE = {"anchor": "Tachia/cdpr-fault-tolerant (IPAnema 2, 8 cables, 6-DoF, simulated)",
             "breaks": 208, "lost_pct": 5.3, "isolated_pct": 100.0, "detect_median_ms": 17.0,
             "recovered": 181, "recover_median_s": 0.27, "rms_after_mm": 5.6}


@dataclass
class _Phase:
    """A rig's harness at the start of one phase, and how long the phase lasts (s)."""

    harness: Harness
    duration: float
    start: Callable[[Harness], None]  # what begins the phase on a copy (a command, a hand)


def _commanded(h: Harness, name: str, **args: Any) -> None:
    reply = h.command(name, **args)
    if not reply.ok:
        raise RuntimeError(f"{h.rig.name}: {name} {args}: {reply.message}")


def _until(h: Harness, done: Callable[[Harness], bool], seconds: float, what: str) -> None:
    """Run ``h`` in steps of 0.1 s until ``done`` (RuntimeError after ``seconds``)."""
    for _ in range(round(seconds / 0.1)):
        if done(h):
            return
        h.run(0.1)
    raise RuntimeError(f"{h.rig.name}: {what} not within {seconds:g} s")


def _still(h: Harness) -> bool:
    ref = h.coordinator.director.reference
    return ref is not None and not np.any(ref.velocity) and \
        float(np.linalg.norm(h.world.position - ref.position)) <= RECOVERED and \
        float(np.linalg.norm(h.world.velocity)) <= STILL


def _offered(h: Harness, name: str, sizes: Sequence[float]) -> tuple[dict[str, Any], float]:
    """The arguments of the largest of ``sizes``'s goto or square path the coordinator takes
    (started on ``h``, a copy), and its duration (s); RuntimeError where it takes none."""
    for size in sizes:
        if name == "goto":
            position = np.asarray(h.rig.control.hold_position, dtype=float).copy()
            position[h.rig.dof[0]] += size
            args: dict[str, Any] = {"position": position.tolist()}
        else:
            args = {"square": size}
        if h.command(name, **args).ok:
            return args, float(getattr(h.coordinator.director.source, "duration", 0.0))
    raise RuntimeError(f"{h.rig.name}: no {name} of {list(sizes)} m is in the workspace")


def phases(rig: Rig, seed: int = 0) -> dict[str, _Phase]:
    """Each phase's snapshot of ``rig``'s harness (the sim's noise seeded by ``seed``)."""
    h = Harness(rig, seed=seed, latency_steps=1, bus_latency_steps=1)
    _until(h, lambda hh: hh.coordinator.director.source is not None, START, "the lift's start")
    lift_start = copy.deepcopy(h)
    t0 = h.t
    h.run(1.0)
    _until(h, _still, SETTLE, "the lift to the hold")
    out = {"lift": _Phase(lift_start, h.t - t0, lambda _: None)}
    h.run(0.5)
    out["hold"] = _Phase(copy.deepcopy(h), 2.0, lambda _: None)
    extent = np.subtract(rig.workspace.hi, rig.workspace.lo)
    span = float(min(extent[a] for a in rig.dof if a < 3))  # the box's least controlled side
    sizes = [span * f for f in (0.3, 0.2, 0.1)]
    for name in ("goto", "path"):
        args, duration = _offered(copy.deepcopy(h), name, sizes)
        out[name] = _Phase(copy.deepcopy(h), duration,
                           functools.partial(_commanded, name=name, **args))
    moves = walk(min(0.3, sizes[0]), min(0.2, sizes[0]), 2.0)
    out["amplify"] = _Phase(copy.deepcopy(h), sum(m.seconds for m in moves),
                            lambda hh: _amplify(hh, moves))
    return out


def _amplify(h: Harness, moves: Sequence[Any]) -> None:
    """Amplification on, and the paper's hand walking the payload by its handle."""
    _commanded(h, "amplify")
    operator = ScriptedOperator(h.world.position, moves, h.t)

    def push(hh: Harness) -> None:
        force = operator.force(hh.t, hh.world.position, hh.world.velocity)
        hh.world.set_external_wrench(np.concatenate([force, np.zeros(3)]))

    h.before_step.append(push)


def one_break(phase: _Phase, name: str, pick: float, after: float, seed: int,
              reach: Reach) -> Break:
    """Cut a member's cable (``pick`` in [0, 1) of the members then, in rig order) ``after`` s
    into ``phase`` (a copy of its harness; the sim's noise reseeded by ``seed``), watch the
    payload for :data:`WATCH` s, and measure."""
    h = copy.deepcopy(phase.harness)
    h.world._rng = np.random.default_rng([seed, 34])
    phase.start(h)
    started = set(h.coordinator.membership.active)
    h.run(after)
    rig, world, core = h.rig, h.world, h.coordinator
    members = tuple(core.membership.active)
    if not members:
        raise RuntimeError(f"{rig.name}: no member {after:.3f} s into the {name}")
    module = members[min(int(pick * len(members)), len(members) - 1)]
    rest = [m for m in members if m != module]
    can_carry = reach.holds(world.position, world.rotation, rest)
    i_rest = [rig.module_ids.index(m) for m in rest]
    t_max = np.array([rig.module(m).t_max for m in rest])
    cut_at = h.t
    world.cut_cable(module)
    off: list[float] = []
    slow: list[bool] = []
    peak, detected, out_first, others_out, safe, grounded = 0.0, None, None, False, False, False
    floor = world.ground_z
    for _ in range(round(WATCH / h.dt)):
        h.step()
        ref = core.director.reference
        if ref is not None:
            off.append(float(np.linalg.norm(world.position - ref.position)))
            slow.append(float(np.linalg.norm(world.velocity - ref.velocity)) <= STILL)
            grounded |= world.position[2] <= floor + GROUND and ref.position[2] > floor + CLEAR
        peak = max(peak, float(np.max(world.tensions[i_rest] / t_max)))
        active = core.membership.active
        if out_first is None and module not in active:
            out_first = h.t - cut_at
        others_out |= any(m not in active for m in rest)
        if detected is None and (h.agents[module].mode is ModuleMode.FAULT
                                 or module not in active):
            detected = h.t - cut_at
        safe |= core.mode is CoordinatorMode.SAFE
    dt = h.dt
    recovered = _recovered([d <= RECOVERED and s for d, s in zip(off, slow, strict=True)],
                           round(DWELL / dt), dt)
    worst = max(off, default=math.inf)
    after_k = None if recovered is None else round(recovered / dt) - 1
    rms = None if after_k is None else float(np.sqrt(np.mean(np.square(off[after_k:]))))
    why = lost_why(worst, grounded, peak)
    return Break(rig.name, name, module, round(cut_at, 4), len(started - set(members)),
                 bool(can_carry), detected,
                 out_first is not None and not others_out, safe, recovered, worst * 1e3,
                 None if rms is None else rms * 1e3, peak * 100.0, bool(why), why)


def _recovered(ok: Sequence[bool], dwell: int, dt: float) -> float | None:
    """The time (s after the cut, steps of ``dt``) of the first step from which ``ok`` holds
    for ``dwell`` steps in a row, or None."""
    run = 0
    for k, good in enumerate(ok):
        run = run + 1 if good else 0
        if run == dwell:
            return (k - dwell + 2) * dt
    return None


Draw = tuple[str, float, float, int]
"""One break drawn: its phase, the member picked (in [0, 1)), when (a share of the phase's
duration, in [0.05, 1)), and the seed of the sim's noise."""


def campaign(count: int = 200, seed: int = 0, rigs: Sequence[Rig] | None = None,
             progress: Progress = nothing, workers: int = 1) -> list[Break]:
    """``count`` seeded breaks over ``rigs`` (default the shipped :data:`RIGS`, shared by
    :data:`SHARES`), the phases and the members in turn drawn at random; each rig's in a
    process of its own where ``workers`` > 1 (the same breaks: all are drawn first)."""
    from co3mandr.shipped import rig_path

    chosen = list(rigs) if rigs is not None else [load_rig(rig_path(n)) for n in RIGS]
    weights = np.array([SHARES.get(r.name, 1.0) for r in chosen])
    counts = np.floor(weights / weights.sum() * count).astype(int)
    counts[0] += count - int(counts.sum())
    rng = np.random.default_rng([seed, 34])
    draws = [[(PHASES[k % len(PHASES)], float(rng.uniform()), float(rng.uniform(0.05, 1.0)),
               int(rng.integers(1 << 31))) for k in range(n)] for n in counts.tolist()]
    jobs = [(rig, d) for rig, d in zip(chosen, draws, strict=True) if d]
    if workers <= 1:
        out: list[Break] = []
        for rig, d in jobs:
            out += rig_breaks(rig, d, seed, functools.partial(_progress, progress, len(out),
                                                              count))
        return out
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(min(workers, len(jobs))) as pool:
        parts = list(pool.map(rig_breaks, *zip(*jobs, strict=True), [seed] * len(jobs)))
    progress(1.0)
    return [b for part in parts for b in part]


def _progress(progress: Progress, before: int, count: int, k: int) -> None:
    progress((before + k) / count)


def rig_breaks(rig: Rig, draws: Sequence[Draw], seed: int,
               done: Callable[[int], None] = lambda k: None) -> list[Break]:
    """The breaks ``draws`` on ``rig`` (its phases' snapshots made once; ``done`` told how
    many so far)."""
    snapshots = phases(rig, seed)
    reach = Reach(rig)
    out = []
    for name, pick, share, noise in draws:
        phase = snapshots[name]
        out.append(one_break(phase, name, pick, share * phase.duration, noise, reach))
        done(len(out))
    return out


def figures(breaks: Sequence[Break]) -> dict[str, Any]:
    """The campaign's figures, over every break and split by whether the rest could carry."""
    def share(xs: Sequence[Break], test: Callable[[Break], bool]) -> float:
        return 100.0 * sum(map(test, xs)) / len(xs) if xs else math.nan

    def median(values: list[float]) -> float:
        return float(np.median(values)) if values else math.nan

    carry = [b for b in breaks if b.can_carry]
    cannot = [b for b in breaks if not b.can_carry]
    recovered = [b.recovered_s for b in carry if b.recovered_s is not None]
    return {
        "breaks": len(breaks), "can_carry": len(carry), "cannot_carry": len(cannot),
        "lost_pct_can_carry": share(carry, lambda b: b.lost),
        "lost_can_carry": sum(b.lost for b in carry),
        "lost_cannot_carry": sum(b.lost for b in cannot),
        "isolated_pct": share(breaks, lambda b: b.isolated),
        "detect_median_ms": median([b.detected_s * 1e3 for b in breaks
                                    if b.detected_s is not None]),
        "detect_max_ms": max((b.detected_s * 1e3 for b in breaks if b.detected_s is not None),
                             default=math.nan),
        "undetected": sum(b.detected_s is None for b in breaks),
        "recovered_can_carry": len(recovered),
        "recover_median_s": median(recovered),
        "rms_after_mm": median([b.rms_after_mm for b in carry if b.rms_after_mm is not None]),
        "worst_mm_can_carry": max((b.worst_mm for b in carry), default=math.nan),
        "tension_peak_pct": max((b.tension_peak_pct for b in carry), default=math.nan),
        "safe_can_carry": sum(b.safe for b in carry),
        "out_before": sum(b.out_before for b in breaks),
        "by_rig": {r: {"breaks": sum(b.rig == r for b in breaks),
                       "lost": sum(b.lost for b in breaks if b.rig == r),
                       "lost_can_carry": sum(b.lost for b in carry if b.rig == r),
                       "cannot_carry": sum(b.rig == r for b in cannot),
                       "out_before": sum(b.out_before for b in breaks if b.rig == r)}
                   for r in dict.fromkeys(b.rig for b in breaks)},
        "by_phase": {p: {"breaks": sum(b.phase == p for b in breaks),
                         "lost": sum(b.lost for b in breaks if b.phase == p)}
                     for p in PHASES},
    }


class Breaks(Experiment):
    """The cable-break campaign beside the fault-tolerant controller's published campaign."""

    name = "breaks"
    title = "Cable breaks (issue 34)"
    paper: ClassVar[dict[str, Any]] = REFERENCE
    note = ("not the paper's: the fault-tolerant controller's campaign of 208 simulated breaks "
            "on IPAnema 2 (Tachia/cdpr-fault-tolerant)")

    def __init__(self, count: int = 200, seed: int = 0, workers: int = 1) -> None:
        self.count, self.seed, self.workers = count, seed, workers

    def run(self, rig: Rig | None, progress: Progress = nothing, live: bool = False,
            work: Any = None) -> Result:
        """The campaign on ``rig`` alone, or (None) over the shipped :data:`RIGS`; ``live``:
        the sample on the multi-process rig (``rig``, default the paper rig; each break on a
        rig launched afresh, its logs in ``work``)."""
        if live:
            from co3mandr.experiments.breaks_live import live_breaks
            from co3mandr.shipped import rig_path

            rig = rig if rig is not None else load_rig(rig_path(RIGS[0]))
            breaks = live_breaks(rig, self.count, self.seed, work, progress)
        else:
            breaks = campaign(self.count, self.seed, None if rig is None else [rig], progress,
                              self.workers)
        return Result(self.name, "+".join(RIGS) if rig is None else rig.name, live,
                      figures(breaks),
                      {"breaks": [asdict(b) for b in breaks]},
                      [f"{self.count} breaks, seed {self.seed}; each watched {WATCH:g} s; "
                       f"lost: more than {LOST * 100:g} cm off its path, on the ground, or a "
                       "remaining cable past its t_max"])

    def figures(self, result: Result) -> dict[str, Any]:
        """``figures.json``: the figures, and every break's own."""
        return {**super().figures(result), "breaks": result.series["breaks"]}

    def rows(self, result: Result) -> list[Row]:
        o, p = result.ours, self.paper
        return [("breaks", o["breaks"], p["breaks"]),
                ("lost where the rest can carry, %", o["lost_pct_can_carry"], p["lost_pct"]),
                ("rest cannot carry (set-down cases)", o["cannot_carry"], None),
                ("lost where the rest cannot carry", o["lost_cannot_carry"], None),
                ("isolated, %", o["isolated_pct"], p["isolated_pct"]),
                ("detection median, ms", o["detect_median_ms"], p["detect_median_ms"]),
                ("recovered where the rest can carry", o["recovered_can_carry"],
                 p["recovered"]),
                ("recovery median, s", o["recover_median_s"], p["recover_median_s"]),
                ("RMS after the transient (median), mm", o["rms_after_mm"],
                 p["rms_after_mm"]),
                ("worst displacement where the rest can carry, mm", o["worst_mm_can_carry"],
                 None),
                ("tension peak, % of t_max", o["tension_peak_pct"], None),
                ("SAFE where the rest can carry", o["safe_can_carry"], None),
                ("members out before a cut (false trips)", o["out_before"], None)]

    def draw(self, result: Result, ax: Any, side: Any) -> None:
        rows = result.series["breaks"]
        for carry, colour, label in ((True, "tab:blue", "the rest can carry"),
                                     (False, "tab:red", "the rest cannot carry")):
            xs = [r["detected_s"] * 1e3 for r in rows
                  if r["can_carry"] is carry and r["detected_s"] is not None]
            ys = [r["worst_mm"] for r in rows
                  if r["can_carry"] is carry and r["detected_s"] is not None]
            ax.scatter(xs, ys, s=10, c=colour, label=label)
        ax.axhline(LOST * 1e3, color="k", linestyle="--", label="lost (10 cm)")
        ax.set_yscale("log")
        ax.set_xlabel("detection, ms")
        ax.set_ylabel("worst displacement, mm")
        o, p = result.ours, self.paper
        names = ["lost %", "detect ms", "recover s x100", "RMS mm"]
        ours = [o["lost_pct_can_carry"], o["detect_median_ms"], 100 * o["recover_median_s"],
                o["rms_after_mm"]]
        theirs = [p["lost_pct"], p["detect_median_ms"], 100 * p["recover_median_s"],
                  p["rms_after_mm"]]
        x = np.arange(len(names))
        side.bar(x - 0.2, ours, 0.4, label="ours")
        side.bar(x + 0.2, theirs, 0.4, label="IPAnema 2 campaign")
        side.set_xticks(x, names)
