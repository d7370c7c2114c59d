"""E6, sag (issue 32): a bridge part on cables as they hang, held and driven round a square,
with the coordinator believing straight cables and then the elastic catenary.

Beyond the paper, which names the effect among its limits ("cable sag, bending limitations,
and elongation effects, which are more significant at larger scales"): the figures are issue
32's targets. It runs on the shipped ``span30-steel`` rig unless the rig given has cables
with weight. Both runs share the sim's hanging cables (its truth); the straight-line run's
coordinator believes weightless cables (and with them no sag floors), and lifts without the
rest alignment, which would move every anchor to fit the sag it does not model.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from co3mandr.bench.harness import Harness
from co3mandr.experiments.base import Experiment, Progress, Result, Row, fmt, nothing
from co3mandr.experiments.scaling import square_corners, square_error
from schemas.messages import CoordinatorMode
from schemas.rig import Rig
from schemas.rigfile import load_rig

LIFT = 40.0  # s: the most the lift to the hold may take
HOLD = 10.0  # s of holding, measured
SQUARE = 1.0  # m: E3's square
SAMPLE = 0.02  # s between samples
ON_SQUARE = 1e-3  # m: the reference this near the first corner is on the square
MODELS = ("straight", "catenary")


def sag_rig(rig: Rig) -> Rig:
    """The rig E6 runs on: ``rig`` if its cables have weight, else the shipped 30 m span."""
    if any(m.cable_mass > 0.0 for m in rig.modules):
        return rig
    from co3mandr.shipped import rig_path

    return load_rig(rig_path("span30-steel"))


def straight(rig: Rig) -> Rig:
    """``rig`` whose coordinator believes its cables straight and weightless, in a world
    whose cables hang as ``rig``'s do (its ``[sim] cable_mass``); no rest alignment."""
    masses = {m.cable_mass for m in rig.modules}
    if rig.sim.cable_mass is None and len(masses) != 1:
        raise ValueError(f"rig {rig.name}: E6's straight-line run needs one cable mass for "
                         f"every module (or [sim] cable_mass), got {sorted(masses)}")
    truth = rig.sim.cable_mass if rig.sim.cable_mass is not None else masses.pop()
    return dataclasses.replace(
        rig, modules=tuple(dataclasses.replace(m, cable_mass=0.0) for m in rig.modules),
        sim=dataclasses.replace(rig.sim, cable_mass=truth),
        safety=dataclasses.replace(rig.safety, align_at_rest=False))


def _run(rig: Rig, progress: Progress) -> dict[str, Any]:
    """One model's lift, hold and square: its figures and series."""
    h = Harness(rig, seed=6, latency_steps=2)
    c = h.coordinator
    t = 0.0
    while t < LIFT and not c.arrived(h.t):
        h.run(0.5)
        t += 0.5
    progress(0.2)
    if c.mode is not CoordinatorMode.ACTIVE:
        return {"lifted": False, "mode": str(c.mode)}
    hold = np.asarray(rig.control.hold_position, dtype=float)
    # arrived: by its own estimate (the straight-line model's may never, and is measured)
    out: dict[str, Any] = {"lifted": True, "arrived": c.arrived(h.t), "lift_s": h.t}
    series: dict[str, list[Any]] = {"t": [], "x": [], "z": [], "est_x": [], "est_z": []}
    estimate, drift, tensions, sags, turns = [], [], [], [], []

    def sample() -> None:
        true, est = h.world.position.copy(), c.estimator.position.copy()
        estimate.append(float(np.linalg.norm(est - true)))
        tensions.append(h.world.tensions.copy())
        series["t"].append(h.t)
        series["x"].append(float(true[0]))
        series["z"].append(float(true[2]))
        series["est_x"].append(float(est[0]))
        series["est_z"].append(float(est[2]))

    steps = round(HOLD / SAMPLE)
    for k in range(steps):
        h.run(SAMPLE)
        sample()
        drift.append(float(np.linalg.norm(h.world.position - hold)))
        if k % 25 == 0:
            sag, turn = h.world.cable_shapes()
            sags.append(sag)
            turns.append(turn)
    held = len(estimate)
    progress(0.4)
    reply = h.command("path", square=SQUARE, speed=rig.control.max_speed)
    if not reply.ok:
        raise RuntimeError(f"{rig.name}: the square was refused: {reply.message}")
    center = c.director.current_reference().position.copy()
    duration = float(reply.data["duration_s"]) + 1.0
    steps = round(duration / SAMPLE)
    corners = square_corners(center, SQUARE, (0, 2))
    path, on_square = [], False
    for k in range(steps):
        h.run(SAMPLE)
        sample()
        # on the square from when its reference reaches the first corner (the way there from
        # the hold is no part of it)
        reference = c.director.current_reference().position
        on_square = on_square or float(np.linalg.norm(reference - corners[0])) < ON_SQUARE
        if on_square:
            path.append(h.world.position.copy())
        if k % 25 == 0:
            sag, turn = h.world.cable_shapes()
            sags.append(sag)
            turns.append(turn)
        progress(0.4 + 0.6 * k / steps)
    on = np.array(path).reshape(-1, 3)
    floor, ceiling = min(m.t_min for m in rig.modules), max(m.t_max for m in rig.modules)
    tension = np.array(tensions)
    out.update({
        "estimate_hold_mm": 1e3 * max(estimate[:held]),
        "estimate_square_mm": 1e3 * max(estimate[held:]),
        "hold_mm": 1e3 * max(drift),
        "path_mm": 1e3 * float(square_error(on, corners).max()),
        "least_tension_n": float(tension.min()), "most_tension_n": float(tension.max()),
        "under_floor_n": float(max(floor - tension.min(), 0.0)),
        "over_ceiling_n": float(max(tension.max() - ceiling, 0.0)),
        "most_sag_m": float(np.max(sags)), "most_turn_deg": math.degrees(float(np.max(turns))),
        "mode": str(c.mode), "series": series,
        "square": {"x": [*corners[:, 0], corners[0, 0]], "z": [*corners[:, 2], corners[0, 2]]}})
    return out


def _aligns_into_safe(rig: Rig) -> bool:
    """Whether the straight-line model with its rest alignment on ends its lift in SAFE."""
    h = Harness(dataclasses.replace(straight(rig), safety=rig.safety), seed=6,
                latency_steps=2)
    for _ in range(20):
        h.run(0.5)
        if h.coordinator.mode is CoordinatorMode.SAFE:
            return True
    return False


def run_sag(rig: Rig, progress: Progress = nothing) -> Result:
    """E6: the same hold and square with each model (:data:`MODELS`)."""
    rig = sag_rig(rig)
    ours: dict[str, Any] = {}
    series: dict[str, Any] = {}
    for k, model in enumerate(MODELS):
        def part(f: float, k: int = k) -> None:
            progress(0.45 * (k + f))
        figures = _run(straight(rig) if model == "straight" else rig, part)
        series[model] = figures.pop("series", {})
        series["square"] = figures.pop("square", series.get("square"))
        ours[model] = figures
    ours["straight_alignment_safe"] = _aligns_into_safe(rig)
    progress(1.0)
    m = rig.modules[0]
    return Result("sag", rig.name, False, ours, series, [
        f"{rig.name}: {m.cable_mass:g} kg/m cable, EA {m.cable_ea / 1e6:.2f} MN; a "
        f"{rig.safety.sag} m sag and {math.degrees(rig.safety.sag_angle or 0.0):.2g} deg "
        "turn bound",
        f"hold {HOLD:g} s at the hold pose, then a {SQUARE:g} m square at "
        f"{rig.control.max_speed:g} m/s; the estimate's error and the payload are the sim's "
        "truth, the tensions its load cells'",
        "straight: the coordinator believes straight weightless cables, without its rest "
        "alignment (with it: "
        + ("SAFE on the lift" if ours["straight_alignment_safe"] else "it lifts") + ")"])


class Sag(Experiment):
    """E6 (:func:`run_sag`)."""

    name = "sag"
    title = "E6 sag: straight cables against the catenary"
    note = ("beyond the paper, which names sag among its limits at larger scales; the targets "
            "are issue 32's: on the 30 m steel rig, the pose estimate within 1 cm where the "
            "straight-line model is off by more than 10 cm, the payload held within 1 cm, the "
            "square within 2 cm, no cable under its sag floor")
    paper: ClassVar[dict[str, Any]] = {"estimate_mm": 10.0, "straight_estimate_mm": 100.0,
                                       "hold_mm": 10.0, "path_mm": 20.0}

    def run(self, rig: Rig, progress: Progress = nothing, live: bool = False,
            work: Path | None = None) -> Result:
        return run_sag(rig, progress)

    def rows(self, result: Result) -> list[Row]:
        """Each figure with both models, beside issue 32's targets."""
        s, c, p = result.ours["straight"], result.ours["catenary"], self.paper
        rows: list[Row] = [
            ("lifted (straight / catenary)", f"{s.get('lifted')} / {c.get('lifted')}", "True"),
            ("arrived at the hold by its estimate (straight / catenary)",
             f"{s.get('arrived')} / {c.get('arrived')}", "True")]
        for label, key, target in (
                ("pose estimate off, hold, mm", "estimate_hold_mm", p["estimate_mm"]),
                ("pose estimate off, square, mm", "estimate_square_mm", p["estimate_mm"]),
                ("payload off its hold, mm", "hold_mm", p["hold_mm"]),
                ("off the square, mm", "path_mm", p["path_mm"]),
                ("most sag, m", "most_sag_m", "<= its bound"),
                ("most turn off the chord, deg", "most_turn_deg", "<= its bound"),
                ("least tension, N", "least_tension_n", ">= its floor"),
                ("most tension, N", "most_tension_n", "<= its ceiling")):
            rows.append((f"{label} (straight / catenary)",
                         f"{fmt(s.get(key))} / {fmt(c.get(key))}", target))
        return rows

    def draw(self, result: Result, ax: Any, side: Any) -> None:
        s = result.series
        if s.get("square"):
            ax.plot(s["square"]["x"], s["square"]["z"], "k--", lw=1, label="commanded square")
        for model in MODELS:
            if s.get(model):
                ax.plot(s[model]["x"], s[model]["z"], label=f"{model}: the payload")
                ax.plot(s[model]["est_x"], s[model]["est_z"], ":",
                        label=f"{model}: its estimate")
        ax.set(xlabel="x (m)", ylabel="z (m)", aspect="equal")
        names = ["estimate (mm)", "hold (mm)", "square (mm)"]
        keys = ["estimate_square_mm", "hold_mm", "path_mm"]
        for k, model in enumerate(MODELS):
            o = result.ours[model]
            side.bar(np.arange(3) + (k - 0.5) * 0.4, [o.get(key, math.nan) for key in keys],
                     0.4, label=model)
        side.plot(np.arange(3), [self.paper["estimate_mm"], self.paper["hold_mm"],
                                 self.paper["path_mm"]], "k_", ms=20, label="issue 32's target")
        side.set(xticks=range(3), xticklabels=names, yscale="log")
