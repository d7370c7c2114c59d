"""E2, backdrivability: constant tensions 0-200 N while a hand pulls the cable out and in."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from agents.core import AgentCore
from co3mandr.bench.harness import read_frame
from co3mandr.experiments.base import Experiment, Progress, Result, Row, nothing
from schemas.messages import TensionSetpoint
from schemas.rig import Rig
from sim.world import World

LEVELS = (0.0, 50.0, 100.0, 150.0, 200.0)


def error_by_speed(speed: np.ndarray, error: np.ndarray, peak: float,
                   bins: int = 11) -> dict[str, list[float]]:
    """The paper's curve of E2: the tension error's mean and RMS (N) in ``bins`` equal bins
    of the cable's speed (m/s) over ``+-peak``; a bin with no sample is left out."""
    edges = np.linspace(-peak, peak, bins + 1)
    which = np.clip(np.digitize(speed, edges) - 1, 0, bins - 1)
    out: dict[str, list[float]] = {"speed_m_s": [], "mean_n": [], "rms_n": [], "samples": []}
    for b in range(bins):
        e = error[which == b]
        if e.size:
            out["speed_m_s"].append(float((edges[b] + edges[b + 1]) / 2.0))
            out["mean_n"].append(float(e.mean()))
            out["rms_n"].append(float(np.sqrt(np.mean(e**2))))
            out["samples"].append(int(e.size))
    return out


def run_backdrive(rig: Rig, progress: Progress = nothing, module: str | None = None,
                  stroke: float = 0.15, period: float = 4.0, cycles: int = 2) -> Result:
    """E2: each constant tension (0-200 N) while a hand pulls the cable out and in by
    ``stroke`` m (a sine of ``period`` s, ``cycles`` times): the error against the speed."""
    module_id = module or rig.module_ids[0]
    spec = rig.module(module_id)
    free = dataclasses.replace(rig, modules=tuple(
        dataclasses.replace(m, t_min=0.0) if m.id == module_id else m for m in rig.modules))
    dt = 1.0 / rig.rates.sim
    i = rig.module_ids.index(module_id)
    rms, errors, speeds, commanded = {}, [], [], []
    for n, wanted in enumerate(LEVELS):
        world = World(free, seed=2)
        home = world.position.copy()
        toward = world.geometry()[0][i]  # the cable's direction from the payload
        core = AgentCore(free, free.module(module_id))
        core.on_coordinator(1, True)
        t, errs = 0.0, []
        settle = 1.0
        total = settle + period * cycles
        for seq in range(1, round(total / dt) + 1):
            phase = max(t - settle, 0.0) * 2.0 * math.pi / period
            offset = stroke * math.sin(phase) if t > settle else 0.0
            rate = stroke * 2.0 * math.pi / period * math.cos(phase) if t > settle else 0.0
            world.fix_payload(home + toward * offset, toward * rate)
            core.on_setpoint(TensionSetpoint(id=module_id, seq=seq, epoch=1, tension=wanted), t)
            world.step(dt)
            t += dt
            command, _ = core.step(read_frame(world, module_id), t)
            world.command(module_id, command.current, command.brake)
            if t > settle + 0.25:
                error = float(world.tensions[i]) - wanted
                errs.append(error)
                errors.append(error)
                speeds.append(float(world.speed[i]))
                commanded.append(wanted)
        rms[f"{wanted:g}"] = float(np.sqrt(np.mean(np.square(errs))))
        progress((n + 1) / len(LEVELS))
    band = float(np.percentile(np.abs(errors), 95))
    keep = slice(None, None, 10)
    peak = stroke * 2.0 * math.pi / period
    return Result("backdrive", rig.name, False, {
        "tension_error_rms_n": rms, "stiction_band_n": band, "module": module_id,
        "stroke_m": stroke, "peak_speed_m_s": peak,
        "error_by_speed": error_by_speed(np.array(speeds),
                                         np.array(errors), peak),
    }, {"speed": speeds[keep], "error": errors[keep], "commanded": commanded[keep]},
        [f"module {module_id}, its tension floor lowered to 0 N for the 0 N level; the hand "
         f"moves the attachment {stroke * 100:.0f} cm along the cable and back "
         f"({period:g} s period); stiction band = the 95th percentile of abs(error) "
         f"(Coulomb friction of the rig file: {spec.drive.friction_coulomb:g} N)"])


class Backdrive(Experiment):
    """E2 (:func:`run_backdrive`)."""

    name = "backdrive"
    title = "E2 backdrivability"
    note = ("the error stays within about +-10 N (the stiction band), does not grow with "
            "the tension, and slopes down against the cable's speed")
    paper: ClassVar[dict[str, Any]] = {"tension_error_rms_n": None, "stiction_band_n": 10.0,
                                       "note": note}

    def run(self, rig: Rig, progress: Progress = nothing, live: bool = False,
            work: Path | None = None) -> Result:
        return run_backdrive(rig, progress)

    def rows(self, result: Result) -> list[Row]:
        o = result.ours
        return [(f"error RMS at {k} N (N)", v, "within +-10")
                for k, v in o["tension_error_rms_n"].items()] + [
            ("stiction band, 95 % of abs(error) (N)", o["stiction_band_n"],
             self.paper["stiction_band_n"])] + [
            (f"mean error at {v * 100:+.0f} cm/s (N)", e, "slopes down")
            for v, e in zip(o["error_by_speed"]["speed_m_s"], o["error_by_speed"]["mean_n"],
                            strict=True)]

    def draw(self, result: Result, ax: Any, side: Any) -> None:
        s, o = result.series, result.ours
        sc = ax.scatter(s["speed"], s["error"], c=s["commanded"], s=3, cmap="viridis")
        ax.figure.colorbar(sc, ax=ax, label="commanded tension (N)")
        for y in (-10, 10):
            ax.axhline(y, color="k", ls="--", lw=0.8,
                       label="paper: +-10 N stiction band" if y > 0 else None)
        curve = o.get("error_by_speed")
        if curve:
            ax.plot(curve["speed_m_s"], curve["mean_n"], "r-o", ms=3,
                    label="ours: mean error by speed")
        ax.legend(loc="upper right", fontsize=7)
        ax.set(xlabel="cable speed (m/s, + paying out)", ylabel="tension error (N)")
        levels = list(o["tension_error_rms_n"])
        side.bar(range(len(levels)), list(o["tension_error_rms_n"].values()),
                 label="ours: RMS error")
        side.axhline(10, color="0.5", ls="--", label="paper: +-10 N band")
        side.set(xticks=range(len(levels)), xticklabels=[f"{lv} N" for lv in levels],
                 ylabel="error (N)")
