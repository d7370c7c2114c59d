"""``co3mandr bench loop``: timing and CPU of a running local rig, measured from outside.

It launches the sim, one agent per module and the coordinator, lets the payload lift and hold,
then for a window records: every agent's tension-loop step intervals (each agent times its own
steps; asked with its ``stats`` query over the window), the coordinator's cycle times (its
``stats`` command), the round trip from a module state's publication to the arrival of the
setpoint that answers it (matched by ``state_seq``), and each process's CPU from /proc.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from co3mandr.launch import LiveRig
from coordinator.service import percentiles
from runtime.bridge import Bridge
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
    settled_error_mm: float = 0.0


def _ask(bus: Bridge, key: str, args: dict[str, float] | None = None) -> dict[str, float]:
    name = key.rsplit("/", 1)[-1]
    replies = bus.query(key, OperatorCommand(name, args or {}).encode(), timeout=3.0)
    return OperatorReply.decode(replies[0]).data if replies else {}


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def bench_loop(rig_file: str, seconds: float = 10.0, settle: float = 6.0,
               realtime: bool = False, port: int | None = None) -> LoopFigures:
    """Run a local rig and measure it (see the module docstring)."""
    if realtime:  # the measuring process must not be starved by the rig it measures
        from runtime.realtime import enable_realtime

        enable_realtime()
    live = LiveRig(rig_file, port=port, realtime=realtime, group_by="module")
    rig = live.rig
    figures = LoopFigures(seconds, realtime)
    try:
        live.start()
        bus, observer, procs = live.open(), live.observer, live.procs
        time.sleep(settle)
        start_cpu = {n: _cpu_seconds(c.process.pid) for n, c in procs.children.items()}
        t0 = time.monotonic()
        time.sleep(seconds)
        elapsed = time.monotonic() - t0
        figures.cpu = {n: 100.0 * (_cpu_seconds(c.process.pid) - start_cpu[n]) / elapsed
                       for n, c in procs.children.items()}
        data = _ask(bus, keys.coordinator_cmd(rig.name, "stats"))
        if data:
            figures.cycle_us = [data["cycle_p50_us"], data["cycle_p99_us"],
                                data["cycle_p999_us"], data["cycle_max_us"]]
            figures.qp_hz = data["qp_hz"]
        for module_id in rig.module_ids:
            stats = _ask(bus, keys.module_stats(rig.name, module_id), {"window": elapsed})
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
        status = observer.latest_status()
        figures.settled_error_mm = status.pose_error * 1e3 if status else float("nan")
    finally:
        live.stop()
    return figures


def format_loop(f: LoopFigures) -> str:
    """The figures as Markdown tables."""
    lines = [f"rig measured for {f.seconds:.0f} s, realtime {'on' if f.realtime else 'off'}, "
             f"pose error {f.settled_error_mm:.1f} mm", "",
             "| what | rate | p50 | p99 | p99.9 | max |", "|---|---:|---:|---:|---:|---:|"]
    for module_id, q in sorted(f.loop_interval_ms.items()):
        lines.append(f"| tension loop {module_id}, interval ms | {f.loop_hz[module_id]:.1f} Hz | "
                     + " | ".join(f"{x:.2f}" for x in q) + " |")
    lines.append(f"| coordinator cycle, us | {f.qp_hz:.0f} Hz | "
                 + " | ".join(f"{x:.0f}" for x in f.cycle_us) + " |")
    lines.append("| round trip state -> setpoint, ms | | "
                 + " | ".join(f"{x:.2f}" for x in f.round_trip_ms) + " |")
    lines += ["", "| process | CPU % of one core |", "|---|---:|"]
    for name, cpu in f.cpu.items():
        lines.append(f"| {name} | {cpu:.0f} |")
    lines.append(f"| whole rig | {sum(f.cpu.values()):.0f} |")
    return "\n".join(lines)
