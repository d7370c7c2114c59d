"""E1, the step response: one module, its cable tied to the ground, 30 N then steps of
50-200 N."""

from __future__ import annotations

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

STEPS = (50.0, 100.0, 150.0, 200.0)
BASE = 30.0  # N, the tension floor the steps start from


def step_metrics(t: np.ndarray, tension: np.ndarray, start: float, step: float
                 ) -> dict[str, float]:
    """Rise (10-90 %), settling (into +-5 % of the step for good) and overshoot (% of the
    step) of one step response; ``t`` from the step's command."""
    rel = (tension - start) / step
    above10 = np.flatnonzero(rel >= 0.1)
    above90 = np.flatnonzero(rel >= 0.9)
    rise = float(t[above90[0]] - t[above10[0]]) if above90.size and above10.size else math.nan
    outside = np.flatnonzero(np.abs(rel - 1.0) > 0.05)
    settle = float(t[outside[-1] + 1]) if outside.size and outside[-1] + 1 < len(t) else \
        (0.0 if not outside.size else math.nan)
    overshoot = max(float(rel.max() - 1.0), 0.0) * 100.0
    return {"step_n": step, "rise_s": rise, "settle_s": settle, "overshoot_pct": overshoot}


def run_step(rig: Rig, progress: Progress = nothing, module: str | None = None,
             latency_steps: int = 2) -> Result:
    """E1: one module, its cable tied to the ground, 30 N then each step for 0.8 s."""
    module_id = module or rig.module_ids[0]
    dt = 1.0 / rig.rates.sim
    world = World(rig, seed=1)
    world.fix_payload(world.position)  # tied to the ground
    core = AgentCore(rig, rig.module(module_id))
    core.on_coordinator(1, True)
    i = rig.module_ids.index(module_id)
    hold, response = round(0.7 / dt), round(0.8 / dt)
    traces, figures = [], []
    in_flight: list[tuple[float, bool]] = []
    t, seq = 0.0, 0
    for n, step in enumerate(STEPS):
        tensions = []
        for k in range(hold + response):
            wanted = BASE if k < hold else BASE + step
            seq += 1
            core.on_setpoint(TensionSetpoint(id=module_id, seq=seq, epoch=1, tension=wanted), t)
            world.step(dt)
            t += dt
            command, _ = core.step(read_frame(world, module_id), t)
            in_flight.append((command.current, command.brake))
            if len(in_flight) > latency_steps:
                current, brake = in_flight.pop(0)
                world.command(module_id, current, brake)
            if k >= hold:
                tensions.append(float(world.tensions[i]))
        series_t = np.arange(len(tensions)) * dt
        figures.append(step_metrics(series_t, np.asarray(tensions), BASE, step))
        traces.append({"step_n": step, "t": series_t[:400].tolist(),
                       "tension": tensions[:400]})
        progress((n + 1) / len(STEPS))
    rate = rig.module(module_id).tension_rate_max
    return Result("step", rig.name, False,
                  {"steps": figures, "module": module_id, "tension_rate_max": rate},
                  {"traces": traces},
                  [f"module {module_id}; the rig's motor model and tension-rate limit "
                   f"({rate:g} N/s); {latency_steps} ms from a frame to its command"])


class Step(Experiment):
    """E1 (:func:`run_step`)."""

    name = "step"
    title = "E1 step response"
    note = ("rise under 75 ms for every step (an upper bound); the 50 N step settles under "
            "100 ms with virtually no overshoot; larger steps overshoot (not given)")
    paper: ClassVar[dict[str, Any]] = {
        "steps": [{"step_n": n, "rise_s": 0.075, "settle_s": 0.1 if n == 50 else None,
                   "overshoot_pct": 0.0 if n == 50 else None} for n in (50, 100, 150, 200)],
        "note": note,
    }

    def run(self, rig: Rig, progress: Progress = nothing, live: bool = False,
            work: Path | None = None) -> Result:
        return run_step(rig, progress)

    def rows(self, result: Result) -> list[Row]:
        rows: list[Row] = []
        for mine, theirs in zip(result.ours["steps"], self.paper["steps"], strict=True):
            n = int(mine["step_n"])
            rows += [(f"{n} N step: rise 10-90 % (s)", mine["rise_s"], f"< {theirs['rise_s']}"),
                     (f"{n} N step: settling +-5 % (s)", mine["settle_s"],
                      f"< {theirs['settle_s']}" if theirs["settle_s"] else None),
                     (f"{n} N step: overshoot (%)", mine["overshoot_pct"],
                      "virtually none" if theirs["overshoot_pct"] == 0.0 else "overshoots")]
        return rows

    def draw(self, result: Result, ax: Any, side: Any) -> None:
        for trace in result.series["traces"]:
            ax.plot(np.asarray(trace["t"]) * 1000, trace["tension"],
                    label=f"30 -> {30 + trace['step_n']:g} N")
        ax.axvline(75, color="k", ls="--", lw=0.8, label="paper: rise < 75 ms")
        ax.set(xlabel="time from the step (ms)", ylabel="cable tension (N)")
        steps = [st["step_n"] for st in result.ours["steps"]]
        side.bar(np.arange(len(steps)) - 0.2, [st["rise_s"] * 1000
                                               for st in result.ours["steps"]], 0.4,
                 label="ours: rise")
        side.bar(np.arange(len(steps)) + 0.2, [75] * len(steps), 0.4, color="0.7",
                 label="paper: bound")
        side.set(xticks=range(len(steps)), xticklabels=[f"{n:g} N" for n in steps],
                 ylabel="rise time (ms)")
