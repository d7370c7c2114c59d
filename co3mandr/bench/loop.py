"""``co3mandr bench loop``: timing and CPU of a running local rig, measured from outside.

It launches the sim, one agent per module and the coordinator (on the wall clock or the sim's,
with ``hogs`` CPU hogs beside it if asked), lets the payload lift and hold, then for a window
records: every agent's tension-loop step intervals (each agent times its own steps; asked with
its ``stats`` query over the window), the coordinator's cycle times (its ``stats`` command),
the round trip from a module state's publication to the arrival of the setpoint that answers
it (matched by ``state_seq``), the sim's real-time factor, each process's CPU from /proc and
its CPU per step (per tension-loop step, QP cycle or world step: its CPU seconds over its
steps in the window). It also times a fixed workload, the machine's calibration, so that
figures from two machines can be compared.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from co3mandr.rig.launch import LiveRig
from runtime.bridge import Bridge
from runtime.threads import percentiles
from schemas import keys
from schemas.messages import OperatorCommand, OperatorReply


@dataclass
class LoopFigures:
    """What ``bench loop`` measured."""

    seconds: float
    realtime: bool
    loop_hz: dict[str, float] = field(default_factory=dict)
    loop_interval_ms: dict[str, list[float]] = field(default_factory=dict)  # p50 p99 p99.9 max
    cycle_us: list[float] = field(default_factory=list)  # p50 p99 p99.9 max
    qp_hz: float = 0.0
    round_trip_ms: list[float] = field(default_factory=list)  # p50 p99 p99.9 max
    cpu: dict[str, float] = field(default_factory=dict)  # % of one core
    cpu_per_step_us: dict[str, float] = field(default_factory=dict)  # process -> us per step
    settled_error_mm: float = 0.0
    clock: str = "wall"
    hogs: int = 0
    realtime_factor: float = 0.0
    calibration: dict[str, float] = field(default_factory=dict)
    hardware: str = "sim"
    bus_load: dict[str, float] = field(default_factory=dict)  # module -> measured, of bitrate
    bus_budget: dict[str, float] = field(default_factory=dict)  # module -> computed, worst case
    # trips while the rig only holds (each a false one): a module entering FAULT or SAFE, the
    # coordinator entering SAFE, a module put out of the QP; and, not trips, the flips from
    # ACTIVE to HOLD (a setpoint late) and the coordinator's late cycles
    false_trips: dict[str, int] = field(default_factory=dict)
    hold_flips: int = 0
    late_cycles: int = 0
    cycle_parts_us: dict[str, float] = field(default_factory=dict)  # p50 of each part
    processes: int = 0
    modules: int = 0
    group_by: str = "module"
    square_m: float = 0.0  # the square path's side, if one was followed after the window
    path_error_mm: list[float] = field(default_factory=list)  # off the square: p50, max


CALIBRATION_LOOP = 3_000_000


def calibration() -> dict[str, float]:
    """This machine's speed: the time of a fixed pure-Python loop (``for i in
    range(3_000_000): s += i * i % 7``, s) and the p50 of the bare DAQP solve of an 8-module
    6-DoF tension QP (us), the two figures every speed figure of ours is given with."""
    from co3mandr.bench.qp import bare_daqp_p50

    t0 = time.perf_counter()
    s = 0
    for i in range(CALIBRATION_LOOP):
        s += i * i % 7
    loop = time.perf_counter() - t0
    return {"python_loop_s": loop, "daqp_8x6_p50_us": bare_daqp_p50(8, 6)}


def format_calibration(c: dict[str, float]) -> str:
    """One line."""
    return (f"machine calibration: pure-Python loop {c['python_loop_s']:.2f} s, bare DAQP "
            f"solve (8 modules, 6-DoF) {c['daqp_8x6_p50_us']:.1f} us p50")


def _hog(stop: multiprocessing.synchronize.Event) -> None:  # a CPU hog's whole life
    x = 0
    while not stop.is_set():
        for i in range(100_000):
            x += i * i
    os._exit(0)


@contextmanager
def hogs(n: int) -> Iterator[None]:
    """``n`` processes that each keep a core busy, for as long as the block runs (ended and
    reaped on leaving it, however it is left)."""
    ctx = multiprocessing.get_context("fork")
    stop = ctx.Event()
    procs = [ctx.Process(target=_hog, args=(stop,), daemon=True) for _ in range(n)]
    for p in procs:
        p.start()
    try:
        yield
    finally:
        stop.set()
        for p in procs:
            p.join(2.0)
            if p.is_alive():
                p.kill()
                p.join()


def _ask(bus: Bridge, key: str, args: dict[str, float] | None = None) -> dict[str, float]:
    name = key.rsplit("/", 1)[-1]
    replies = bus.query(key, OperatorCommand(name, args or {}).encode(), timeout=3.0)
    return OperatorReply.decode(replies[0]).data if replies else {}


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _stats(bus: Bridge, rig: str, module_ids: tuple[str, ...], window: float,
           sim: dict[str, float] | None = None) -> dict[str, dict[str, float]]:
    """Each process's statistics now, by its name: the sim's (``sim``, if already asked), the
    coordinator's and each agent's over its last ``window`` s."""
    out = {"sim": sim if sim is not None else _ask(bus, keys.sim_stats(rig)),
           "coordinator": _ask(bus, keys.coordinator_cmd(rig, "stats"))}
    for module_id in module_ids:
        out[f"agent-{module_id}"] = _ask(bus, keys.module_stats(rig, module_id),
                                         {"window": window})
    return out


def _steps(stats: dict[str, dict[str, float]], groups: dict[str, list[str]]
           ) -> dict[str, float]:
    """Each process's steps so far: the sim's, the coordinator's cycles, each agent
    process's tension-loop steps (a module computer's: its modules', summed, so that its CPU
    per step is per module)."""
    out = {name: data.get("cycles_total", 0.0) if name == "coordinator" else
           data.get("steps", 0.0) for name, data in stats.items()
           if not name.startswith("agent-")}
    for name, ids in groups.items():
        out[f"agent-{name}"] = sum(stats.get(f"agent-{m}", {}).get("steps", 0.0) for m in ids)
    return out


def bench_loop(rig_file: str, seconds: float = 10.0, settle: float = 6.0,
               realtime: bool = False, port: int | None = None, clock: str = "wall",
               hog_count: int = 0, hardware: str = "sim", group_by: str = "module",
               square: float = 0.0) -> LoopFigures:
    """Run a local rig (on ``hardware``: ``sim``, or an emulated CAN drive and sensor node
    per module, ``mit-can-emulated`` or ``odrive-can-emulated``; ``group_by``: one agent
    process per ``module`` or per module computer, ``stack``) and measure it (see the module
    docstring); with ``square`` (m), after the window the payload follows a square path of
    that side in the x-z plane, and how far its true pose strays from the square is kept."""
    figures = LoopFigures(seconds, realtime, clock=clock, hogs=hog_count,
                          calibration=calibration(), hardware=hardware, group_by=group_by,
                          square_m=square)
    if realtime:  # the measuring process must not be starved by the rig it measures
        from runtime.realtime import enable_realtime

        enable_realtime()
    live = LiveRig(rig_file, port=port, realtime=realtime, group_by=group_by, clock=clock,
                   hardware=hardware)
    rig = live.rig
    try:
        with hogs(hog_count):
            live.start()
            bus, observer, procs = live.open(), live.observer, live.procs
            if clock == "sim":  # however slowly the rig's time runs here
                live.wait_lifted(timeout=60.0)
            time.sleep(settle)
            start_cpu = {n: _cpu_seconds(c.process.pid) for n, c in procs.children.items()}
            start_steps = _steps(_stats(bus, rig.name, live.modules, 0.0), live.groups)
            t0 = time.monotonic()
            time.sleep(seconds)
            elapsed = time.monotonic() - t0
            cpu = {n: _cpu_seconds(c.process.pid) - start_cpu[n]
                   for n, c in procs.children.items()}
            sim = _ask(bus, keys.sim_stats(rig.name))
            figures.realtime_factor = sim.get("realtime_factor", 0.0)
            # the agents time their steps on the clock they follow
            window = elapsed * (figures.realtime_factor if clock == "sim" else 1.0)
            stats_after = _stats(bus, rig.name, live.modules, window, sim)
            steps = _steps(stats_after, live.groups)
            figures.cpu = {n: 100.0 * c / elapsed for n, c in cpu.items()}
            figures.cpu_per_step_us = {
                n: 1e6 * cpu[n] / (steps[n] - start_steps[n]) for n in cpu
                if steps.get(n, 0.0) > start_steps.get(n, 0.0)}
            data = stats_after["coordinator"]
            if data:
                figures.cycle_us = [data["cycle_p50_us"], data["cycle_p99_us"],
                                    data["cycle_p999_us"], data["cycle_max_us"]]
                figures.qp_hz = data["qp_hz"]
                figures.cycle_parts_us = {k.removesuffix("_p50_us"): v for k, v in data.items()
                                          if k.endswith("_p50_us") and k != "cycle_p50_us"}
            for module_id in rig.module_ids:
                stats = stats_after.get(f"agent-{module_id}", {})
                if "can_bus_load" in stats:
                    figures.bus_load[module_id] = stats["can_bus_load"]
                    figures.bus_budget[module_id] = _budget(rig, module_id, hardware)
                if "loop_hz" in stats:
                    figures.loop_hz[module_id] = stats["loop_hz"]
                    figures.loop_interval_ms[module_id] = [
                        stats["interval_p50_ms"], stats["interval_p99_ms"],
                        stats["interval_p999_ms"], stats["interval_max_ms"]]
            trips = []
            for module_id in rig.module_ids:
                sent = {s.message.seq: s.message.stamp
                        for s in observer.since(observer.states, t0, module_id)}
                for seen in observer.since(observer.setpoints, t0, module_id):
                    stamp = sent.get(seen.message.state_seq)
                    if stamp:
                        trips.append((seen.wall - stamp) * 1e3)
            figures.round_trip_ms = percentiles(trips)
            _count_trips(figures, observer, rig.module_ids, t0)
            status = observer.latest_status()
            figures.settled_error_mm = status.pose_error * 1e3 if status else float("nan")
            figures.processes, figures.modules = len(procs.children), len(live.modules)
            if square > 0.0:
                figures.path_error_mm = _square(live, square)
    finally:
        live.stop()
    return figures


def distance_to_square(points: Any, centre: Any, side: float) -> Any:
    """Each point's distance (m) from the outline of the square of ``side`` about ``centre``
    in the x-z plane, its y off the centre counted too (numpy arrays: points n x 3)."""
    import numpy as np

    d = np.asarray(points) - np.asarray(centre)
    h = side / 2.0
    ax, az = np.abs(d[:, 0]), np.abs(d[:, 2])
    outside = np.hypot(np.maximum(ax - h, 0.0), np.maximum(az - h, 0.0))
    inside = np.minimum(h - ax, h - az)  # to the nearest side, from within
    return np.hypot(np.where((ax <= h) & (az <= h), inside, outside), d[:, 1])


def square_errors(points: Any, centre: Any, side: float, tolerance: float = 0.05) -> Any:
    """How far the true positions ``points`` (n x 3, in order) of a square path of ``side``
    about ``centre`` (``path --square``: from the centre to the first corner, -x -z, then
    round) stray from the square, from when they first came within ``tolerance`` of that
    corner; ValueError if they never did."""
    import numpy as np

    points = np.asarray(points)
    corner = np.asarray(centre) + np.array([-side / 2.0, 0.0, -side / 2.0])
    near = np.linalg.norm(points - corner, axis=1) < tolerance
    if not near.any():
        raise ValueError(f"the payload never came within {tolerance * 1e3:.0f} mm of the "
                         f"square's first corner {corner.round(3).tolist()}")
    return distance_to_square(points[int(np.argmax(near)):], centre, side)


def _square(live: LiveRig, side: float) -> list[float]:
    """Follow a square of ``side`` in the x-z plane about where the payload is held; how far
    its true pose strayed from it (mm, p50 and max)."""
    import numpy as np

    from co3mandr.rig.client import RigClient

    centre = np.asarray(live.rig.control.hold_position)
    with RigClient(live.rig.name, [live.procs.hub]) as client:
        reply = client.send("path", {"square": side, "plane": "xz"})
        started = time.monotonic()
        outcome = client.follow_reply(reply)
        if not outcome.ok:
            raise RuntimeError(f"the square path did not end well: {outcome.message}")
    points = [p.message.position for p in live.observer.since(live.observer.poses, started)]
    off = square_errors(points, centre, side) * 1e3
    return [float(np.median(off)), float(off.max())]


def _count_trips(figures: LoopFigures, observer: Any, module_ids: tuple[str, ...],
                 since: float) -> None:
    """Count the trips of the window (see :class:`LoopFigures`) from what the observer saw."""
    trips = {"module FAULT": 0, "module SAFE": 0, "coordinator SAFE": 0, "module out": 0}
    for module_id in module_ids:
        before = None
        for seen in observer.since(observer.states, since, module_id):
            mode = seen.message.mode
            if mode is not before and before is not None:
                if str(mode) in ("FAULT", "SAFE"):
                    trips[f"module {mode}"] += 1
                elif str(mode) == "HOLD":
                    figures.hold_flips += 1
            before = mode
    before_mode, out_seen = None, set()
    for seen in observer.since(observer.status, since):
        status = seen.message
        if str(status.mode) == "SAFE" and before_mode is not None and \
                str(before_mode) != "SAFE":
            trips["coordinator SAFE"] += 1
        before_mode = status.mode
        out_seen |= set(status.out)
        figures.late_cycles = max(figures.late_cycles, status.late_cycles)
    trips["module out"] = len(out_seen)
    figures.false_trips = trips


def _budget(rig: Any, module_id: str, hardware: str) -> float:
    """A module's computed worst-case load of a 1 Mbit/s bus of its own."""
    from agents.backends import abilities
    from schemas.can.budget import module_traffic
    from schemas.can.mit import DRIVE_MODELS

    options = rig.module(module_id).hardware_options
    model = DRIVE_MODELS.get(str(options.get("model", "ak80-9")))
    traffic = module_traffic(module_id, abilities(hardware).drive, options, rig.rates.tension,
                             model.reply_bytes if model else 8)
    return traffic.bits_per_second / 1e6


def format_loop(f: LoopFigures) -> str:
    """The figures as Markdown tables."""
    lines = [format_calibration(f.calibration),
             f"rig measured for {f.seconds:.0f} s on the {f.clock} clock with {f.hogs} CPU "
             f"hog{'' if f.hogs == 1 else 's'} beside it, realtime "
             f"{'on' if f.realtime else 'off'}: real-time factor {f.realtime_factor:.2f}, "
             f"pose error {f.settled_error_mm:.1f} mm",
             f"false trips while holding: {sum(f.false_trips.values())} ("
             + ", ".join(f"{k} {v}" for k, v in f.false_trips.items()) + f"); ACTIVE -> HOLD "
             f"flips {f.hold_flips}; coordinator cycles late since its start {f.late_cycles}",
             "",
             "| what | rate | p50 | p99 | p99.9 | max |", "|---|---:|---:|---:|---:|---:|"]
    for module_id, q in sorted(f.loop_interval_ms.items()):
        lines.append(f"| tension loop {module_id}, interval ms | {f.loop_hz[module_id]:.1f} Hz | "
                     + " | ".join(f"{x:.2f}" for x in q) + " |")
    lines.append(f"| coordinator cycle, us | {f.qp_hz:.0f} Hz | "
                 + " | ".join(f"{x:.0f}" for x in f.cycle_us) + " |")
    lines.append("| round trip state -> setpoint, ms | | "
                 + " | ".join(f"{x:.2f}" for x in f.round_trip_ms) + " |")
    lines += ["", "| process | CPU % of one core | CPU per step, us |", "|---|---:|---:|"]
    for name, cpu in f.cpu.items():
        per = f.cpu_per_step_us.get(name)
        lines.append(f"| {name} | {cpu:.0f} | {'' if per is None else f'{per:.0f}'} |")
    lines.append(f"| whole rig | {sum(f.cpu.values()):.0f} | |")
    if f.bus_load:
        lines += ["", f"| module ({f.hardware}) | its bus's load, measured | the budget's "
                  "worst case |", "|---|---:|---:|"]
        lines += [f"| {m} | {load:.0%} | {f.bus_budget.get(m, float('nan')):.0%} |"
                  for m, load in sorted(f.bus_load.items())]
    return "\n".join(lines)
