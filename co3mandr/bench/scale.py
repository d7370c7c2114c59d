"""``co3mandr bench scale``: what a module costs, launched as processes and in the in-process
harness.

**Launched** (:func:`launched`): for each size the rig runs as processes on this machine
(:func:`co3mandr.bench.loop.bench_loop`: the sim, an agent process per module computer, the
coordinator), on the sim's clock by default (every size at its rates in its own time) or the
wall clock (its real-time factor then says whether this machine keeps up); it lifts, holds for
the window, then follows a square path. Its row: processes, CPU in all and per module, each
process's CPU per step (a module computer's per module and tension-loop step), the
coordinator's cycle and its parts, the rates, the round trip state -> setpoint, and the
payload's error holding and on the square. :func:`projection` fits the coordinator's CPU per
cycle against the modules and says how many one core could lead at the QP's rate.

**In the harness** (:func:`measure`): for each size, the rig of that many modules (4: the
paper rig, 8: the spatial box, 16 and more: the bridge segment of :mod:`co3mandr.bringup.rigs`) runs
in the harness (world, agents and coordinator in lock step, 1 ms from frame to command and
between agents and coordinator) through its lift; then, over ``seconds`` of its time, every
coordinator cycle is timed with its parts (members, estimate, desired wrench, QP, setpoints:
the cycle's own, with no zenoh around it), every world step and every agent's tension-loop
step; and the last QP is solved again by scipy's bounded least squares (the reference) to
show the QP's answer exact: the coordinator's cost alone, to 64 modules and more.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from co3mandr.shipped import shipped_rigs
from schemas.rig import Rig

PARTS = {"members": "membership.update", "estimate": "estimate",
         "desired_wrench": "desired_wrench", "solve": "solve",
         "setpoints": "allocation.setpoints", "cables": "placement.cables"}
"""Each timed part of the harness's cycle: its name in the table, and the core's method."""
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


SQUARE = 0.3  # m: the launched rigs' square path, in the x-z plane (every rig's workspace has it)


def scale_rig(modules: int) -> Rig:
    """The rig of ``modules`` modules the benchmark runs."""
    import tomllib

    from co3mandr.bringup.rigs import bridge_rig_text
    from schemas.rigfile import load_rig, rig_from_dict

    if modules in (4, 8) or f"bridge{modules}" in shipped_rigs():
        return load_rig(scale_rig_file(modules))
    return rig_from_dict(tomllib.loads(bridge_rig_text(modules)), f"bridge{modules}")


def scale_rig_file(modules: int) -> Path:
    """The rig file of ``modules`` modules (4: the paper rig, 8: the spatial box, else the
    bridge segment's of ``deploy/rigs``); FileNotFoundError if there is none."""
    name = {4: "paper-planar4", 8: "spatial-box8"}.get(modules, f"bridge{modules}")
    path = shipped_rigs().get(name)
    if path is None:
        raise FileNotFoundError(f"no rig file of {modules} modules ({name}): launched sizes "
                                f"are 4, 8 and those of the shipped bridge rigs")
    return path


def _timed(owner: Any, name: str, into: list[float]) -> None:
    """Wrap ``owner.name`` (a dotted path: a part's method) so that each call's time (s)
    goes into ``into``."""
    *path, name = name.split(".")
    for part in path:
        owner = getattr(owner, part)
    inner: Callable[..., Any] = getattr(owner, name)

    def timed(*args: Any, **kwargs: Any) -> Any:
        started = time.perf_counter()
        try:
            return inner(*args, **kwargs)
        finally:
            into.append(time.perf_counter() - started)

    setattr(owner, name, timed)


def hung(rig: Rig, cable_mass: float) -> Rig:
    """``rig`` with every cable weighing ``cable_mass`` kg/m (0: as it is): its coordinator
    and its sim both believe the catenary (issue 32)."""
    if not cable_mass:
        return rig
    return replace(rig, modules=tuple(replace(m, cable_mass=cable_mass) for m in rig.modules))


def measure(modules: int, seconds: float = 1.0, cable_mass: float = 0.0) -> ScaleRow:
    """One size's figures (see the module's docstring), its cables weighing ``cable_mass``
    kg/m."""
    from co3mandr.bench.harness import Harness
    from coordinator.statics import rig_solver

    rig = hung(scale_rig(modules), cable_mass)
    h = Harness(rig, latency_steps=1, bus_latency_steps=1)
    h.run(LIFT)
    core = h.coordinator
    times: dict[str, list[float]] = {name: [] for name in ("cycle", "world", "agent", *PARTS)}
    _timed(core, "cycle", times["cycle"])
    for name, method in PARTS.items():
        _timed(core, method, times[name])
    _timed(h.world, "step", times["world"])
    _timed(next(iter(h.agents.values())), "step", times["agent"])
    captured: list[tuple[Any, ...]] = []
    solve = core.allocation.solver.solve_within

    def keep(J: Any, w: Any, bounds: Any, **kwargs: Any) -> Any:
        captured[:] = [(J, w, bounds, kwargs)]
        return solve(J, w, bounds, **kwargs)

    core.allocation.solver.solve_within = keep  # type: ignore[method-assign, assignment]
    h.run(seconds)
    J, w, bounds, kwargs = captured[0]
    ours = solve(J, w, bounds, **kwargs).tensions
    reference = rig_solver(rig, "scipy").solve_within(J, w, bounds, **kwargs).tensions

    def us(values: list[float], point: float = 50) -> float:
        return float(np.percentile(values, point)) * 1e6 if values else float("nan")

    cycle = us(times["cycle"])
    return ScaleRow(modules, rig.name, cycle, us(times["cycle"], 99),
                    {name: us(times[name]) for name in PARTS}, cycle / modules,
                    us(times["world"]), us(times["agent"]),
                    float(np.max(np.abs(ours - reference))), len(core.membership.active))


def bench_scale(sizes: Sequence[int], seconds: float = 1.0,
                progress: Callable[[str], None] = lambda _line: None,
                cable_mass: float = 0.0) -> list[ScaleRow]:
    """Every size's figures (its cables weighing ``cable_mass`` kg/m)."""
    rows = []
    for n in sizes:
        rows.append(measure(n, seconds, cable_mass))
        progress(f"{n} modules: cycle {rows[-1].cycle_p50_us:.0f} us p50")
    return rows


@dataclass
class LaunchedRow:
    """One size's figures as processes (CPU: % of one core; per step: us of CPU)."""

    modules: int
    rig: str
    clock: str
    processes: int
    cpu_total_pct: float
    cpu_per_module_pct: float  # the whole rig's, over its modules
    agent_us_per_module_step: float  # mean of the agent processes', per module and step
    coordinator_us_per_cycle: float
    sim_us_per_step: float
    cycle_p50_us: float
    cycle_p99_us: float
    parts_p50_us: dict[str, float]
    qp_hz: float
    loop_hz_min: float
    loop_interval_p99_ms: float  # the worst module's
    round_trip_ms: list[float]  # p50, p99
    hold_error_mm: float
    path_error_mm: list[float]  # p50, max, off the square
    realtime_factor: float
    false_trips: int


def launched(sizes: Sequence[int], seconds: float = 10.0, settle: float = 4.0,
             clock: str = "sim", group_by: str = "stack", square: float = SQUARE,
             progress: Callable[[str], None] = lambda _line: None) -> list[LaunchedRow]:
    """Every size launched as processes and measured (see the module's docstring)."""
    from co3mandr.bench.loop import bench_loop

    rows = []
    for n in sizes:
        f = bench_loop(str(scale_rig_file(n)), seconds, settle, clock=clock, group_by=group_by,
                       square=square)
        agents = [v for k, v in f.cpu_per_step_us.items() if k.startswith("agent-")]
        intervals = [q[1] for q in f.loop_interval_ms.values()]
        cycle = f.cycle_us[:2] if f.cycle_us else [math.nan, math.nan]
        rows.append(LaunchedRow(
            n, scale_rig(n).name, clock, f.processes, sum(f.cpu.values()),
            sum(f.cpu.values()) / n, float(np.mean(agents)) if agents else math.nan,
            f.cpu_per_step_us.get("coordinator", math.nan),
            f.cpu_per_step_us.get("sim", math.nan), cycle[0], cycle[1],
            f.cycle_parts_us, f.qp_hz, min(f.loop_hz.values(), default=0.0),
            max(intervals, default=0.0), f.round_trip_ms[:2], f.settled_error_mm,
            f.path_error_mm, f.realtime_factor, sum(f.false_trips.values())))
        r = rows[-1]
        progress(f"{n} modules launched: {r.processes} processes, coordinator "
                 f"{r.coordinator_us_per_cycle:.0f} us per cycle, agent "
                 f"{r.agent_us_per_module_step:.0f} us per module step, real-time factor "
                 f"{r.realtime_factor:.2f}")
    return rows


def projection(modules: Sequence[float], us_per_cycle: Sequence[float], rate: float
               ) -> tuple[float, float, float]:
    """A straight line through the coordinator's CPU per cycle against the modules (least
    squares): its intercept and slope (us, us per module), and the modules at which one core
    is busy all the time at ``rate`` cycles a second (inf for a slope not above zero)."""
    b, a = np.polyfit(np.asarray(modules, float), np.asarray(us_per_cycle, float), 1)
    budget = 1e6 / rate
    return float(a), float(b), float((budget - a) / b) if b > 0 else math.inf


def format_launched(rows: Sequence[LaunchedRow], rate: float = 500.0) -> str:
    """The launched table, and the projection."""
    head = ("| modules | processes | CPU % | per module % | agent us/module step | "
            "coordinator us/cycle | sim us/step | cycle p50 / p99 us | inputs / core / QP / "
            "outputs us | QP Hz | loops Hz (min) | loop p99 ms | round trip p50 / p99 ms | "
            "hold mm | square p50 / max mm | real-time factor | false trips |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        parts = " / ".join(f"{r.parts_p50_us.get(p, float('nan')):.0f}"
                           for p in ("inputs", "core", "qp", "outputs"))
        lines.append(
            f"| {r.modules} | {r.processes} | {r.cpu_total_pct:.0f} | "
            f"{r.cpu_per_module_pct:.1f} | {r.agent_us_per_module_step:.0f} | "
            f"{r.coordinator_us_per_cycle:.0f} | {r.sim_us_per_step:.0f} | "
            f"{r.cycle_p50_us:.0f} / {r.cycle_p99_us:.0f} | {parts} | {r.qp_hz:.0f} | "
            f"{r.loop_hz_min:.0f} | {r.loop_interval_p99_ms:.2f} | "
            + " / ".join(f"{x:.1f}" for x in r.round_trip_ms)
            + f" | {r.hold_error_mm:.1f} | "
            + (" / ".join(f"{x:.1f}" for x in r.path_error_mm) or "-")
            + f" | {r.realtime_factor:.2f} | {r.false_trips} |")
    if len(rows) >= 2:
        a, b, n = projection([r.modules for r in rows],
                             [r.coordinator_us_per_cycle for r in rows], rate)
        lines += ["", f"coordinator CPU per cycle, launched: {a:.0f} us + {b:.1f} us per "
                  f"module; one core at {rate:.0f} Hz ({1e6 / rate:.0f} us a cycle) leads "
                  f"about {n:.0f} modules"]
    return "\n".join(lines)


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


def plot(rows: Sequence[ScaleRow], path: Path, calibration: str = "",
         launched_rows: Sequence[LaunchedRow] = ()) -> None:
    """The harness's cycle, its parts, the world's and an agent's step against the modules;
    with launched rows, beside it their CPU per step, rates and errors (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [r.modules for r in rows]
    if launched_rows:
        fig, grid = plt.subplots(2, 2, figsize=(13, 9))
        ax = grid[0][0]
        _plot_launched(launched_rows, grid)
    else:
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
    ax.set_title("in-process harness: us per call" + (f"\n{calibration}" if calibration
                                                      else ""), fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_launched(rows: Sequence[LaunchedRow], grid: Any) -> None:
    """The launched rows' three panels: CPU per step, rates, errors."""
    n = [r.modules for r in rows]
    cpu, rates, errors = grid[0][1], grid[1][0], grid[1][1]
    cpu.plot(n, [r.coordinator_us_per_cycle for r in rows], "o-", label="coordinator, per cycle")
    cpu.plot(n, [r.agent_us_per_module_step for r in rows], "^-",
             label="agent, per module and tension-loop step")
    cpu.plot(n, [r.sim_us_per_step for r in rows], "s-", label="sim, per world step")
    cpu.plot(n, [r.cycle_p50_us for r in rows], ".--", label="coordinator cycle p50 (wall)")
    cpu.set(ylabel="us of CPU", title=f"launched ({rows[0].clock} clock): CPU per step")
    rates.plot(n, [r.qp_hz for r in rows], "o-", label="QP Hz")
    rates.plot(n, [r.loop_hz_min for r in rows], "^-", label="slowest tension loop Hz")
    rates.plot(n, [1000.0 * r.realtime_factor for r in rows], "s--",
               label="real-time factor x 1000")
    rates.set(ylabel="Hz", title="rates (of the rig's own time on the sim's clock)")
    errors.plot(n, [r.hold_error_mm for r in rows], "o-", label="hold error, mm")
    errors.plot(n, [r.path_error_mm[1] if r.path_error_mm else math.nan for r in rows], "^-",
                label="square path, worst mm off")
    errors.plot(n, [r.round_trip_ms[0] if r.round_trip_ms else math.nan for r in rows], "s-",
                label="round trip state -> setpoint p50, ms (wall)")
    errors.set(title="errors and round trip")
    for ax in (cpu, rates, errors):
        ax.set_xlabel("modules")
        ax.set_xscale("log", base=2)
        ax.set_xticks(n, [str(v) for v in n])
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)


def rows_json(rows: Sequence[ScaleRow | LaunchedRow]) -> list[dict[str, Any]]:
    """The rows as JSON values."""
    return [asdict(r) for r in rows]
