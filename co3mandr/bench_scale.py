"""``co3mandr bench scale``: what a module costs, in the in-process harness.

For each size, the rig of that many modules (4: the paper rig, 8: the spatial box, 16 and
more: the bridge segment of :mod:`co3mandr.rigs`) runs in the harness (world, agents and
coordinator in lock step, 1 ms from frame to command and between agents and coordinator)
through its lift; then, over ``seconds`` of its time, every coordinator cycle is timed with
its parts (members, estimate, desired wrench, QP, setpoints: the cycle's own, with no zenoh
around it), every world step and every agent's tension-loop step; and the last QP is solved
again by scipy's bounded least squares (the reference) to show the QP's answer exact. The
figures of the launched rig (processes, CPU, the wire) are ``bench loop``'s.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from schemas.rig import Rig

PARTS = ("update_members", "estimate", "desired_wrench", "solve", "setpoints")
LIFT = 3.0  # s of the rig's time before the figures: every module a member, the lift under way


@dataclass
class ScaleRow:
    """One size's figures (us of this machine's CPU, p50 and p99)."""

    modules: int
    rig: str
    cycle_p50_us: float
    cycle_p99_us: float
    parts_p50_us: dict[str, float]
    per_module_us: float  # the cycle's p50 over the modules
    world_step_p50_us: float
    agent_step_p50_us: float  # one module's tension-loop step
    qp_difference_n: float  # the largest tension difference from the reference solve
    members: int


def scale_rig(modules: int) -> Rig:
    """The rig of ``modules`` modules the benchmark runs."""
    import tomllib

    from co3mandr.rigs import bridge_rig_text
    from schemas.rig import load_rig, rig_from_dict

    rigs = Path(__file__).resolve().parent.parent / "deploy" / "rigs"
    if modules == 4:
        return load_rig(rigs / "paper-planar4.toml")
    if modules == 8:
        return load_rig(rigs / "spatial-box8.toml")
    return rig_from_dict(tomllib.loads(bridge_rig_text(modules)), f"bridge{modules}")


def _timed(owner: Any, name: str, into: list[float]) -> None:
    """Wrap ``owner.name`` so that each call's time (s) goes into ``into``."""
    inner: Callable[..., Any] = getattr(owner, name)

    def timed(*args: Any, **kwargs: Any) -> Any:
        started = time.perf_counter()
        try:
            return inner(*args, **kwargs)
        finally:
            into.append(time.perf_counter() - started)

    setattr(owner, name, timed)


def measure(modules: int, seconds: float = 1.0) -> ScaleRow:
    """One size's figures (see the module's docstring)."""
    from co3mandr.harness import Harness
    from coordinator.statics import rig_solver

    rig = scale_rig(modules)
    h = Harness(rig, latency_steps=1, bus_latency_steps=1)
    h.run(LIFT)
    core = h.coordinator
    times: dict[str, list[float]] = {name: [] for name in ("cycle", "world", "agent", *PARTS)}
    for name in ("cycle", *PARTS):
        _timed(core, name, times[name])
    _timed(h.world, "step", times["world"])
    _timed(next(iter(h.agents.values())), "step", times["agent"])
    captured: list[tuple[Any, ...]] = []
    solve = core.solver.solve

    def keep(J: Any, w: Any, lo: Any, hi: Any, **kwargs: Any) -> Any:
        captured[:] = [(J, w, lo, hi, kwargs)]
        return solve(J, w, lo, hi, **kwargs)

    core.solver.solve = keep  # type: ignore[method-assign, assignment]
    h.run(seconds)
    J, w, lo, hi, kwargs = captured[0]
    ours = solve(J, w, lo, hi, **kwargs).tensions
    reference = rig_solver(rig, "scipy").solve(J, w, lo, hi, **kwargs).tensions

    def us(values: list[float], point: float = 50) -> float:
        return float(np.percentile(values, point)) * 1e6 if values else float("nan")

    cycle = us(times["cycle"])
    return ScaleRow(modules, rig.name, cycle, us(times["cycle"], 99),
                    {name: us(times[name]) for name in PARTS}, cycle / modules,
                    us(times["world"]), us(times["agent"]),
                    float(np.max(np.abs(ours - reference))), len(core.active))


def bench_scale(sizes: Sequence[int], seconds: float = 1.0,
                progress: Callable[[str], None] = lambda _line: None) -> list[ScaleRow]:
    """Every size's figures."""
    rows = []
    for n in sizes:
        rows.append(measure(n, seconds))
        progress(f"{n} modules: cycle {rows[-1].cycle_p50_us:.0f} us p50")
    return rows


def format_rows(rows: Sequence[ScaleRow]) -> str:
    """The table."""
    head = ("| modules | rig | members | cycle p50 (us) | p99 | per module | "
            + " | ".join(PARTS) + " | world step | agent step | QP vs reference (N) |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        lines.append(f"| {r.modules} | {r.rig} | {r.members} | {r.cycle_p50_us:.0f} | "
                     f"{r.cycle_p99_us:.0f} | {r.per_module_us:.1f} | "
                     + " | ".join(f"{r.parts_p50_us[p]:.0f}" for p in PARTS)
                     + f" | {r.world_step_p50_us:.0f} | {r.agent_step_p50_us:.0f} | "
                     f"{r.qp_difference_n:.2g} |")
    return "\n".join(lines)


def plot(rows: Sequence[ScaleRow], path: Path, calibration: str = "") -> None:
    """The cycle, its parts, the world's and an agent's step against the modules (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [r.modules for r in rows]
    fig, ax = plt.subplots(figsize=(8, 5))
    ax.plot(n, [r.cycle_p50_us for r in rows], "o-", label="coordinator cycle", linewidth=2)
    for part in PARTS:
        ax.plot(n, [r.parts_p50_us[part] for r in rows], ".--", label=part)
    ax.plot(n, [r.world_step_p50_us for r in rows], "s-", label="world step")
    ax.plot(n, [r.agent_step_p50_us for r in rows], "^-", label="one agent's step")
    ax.set_xlabel("modules")
    ax.set_ylabel("us per call (p50)")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xticks(n, [str(v) for v in n])
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("bench scale (in-process harness)" + (f"\n{calibration}" if calibration else ""),
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def rows_json(rows: Sequence[ScaleRow]) -> list[dict[str, Any]]:
    """The rows as JSON values."""
    return [asdict(r) for r in rows]
