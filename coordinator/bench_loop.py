"""``co3mandr bench loop``: timing and CPU of a running local rig, measured from outside.

It launches the sim, one agent per module and the coordinator, lets the payload lift and hold,
then for a window records: every agent's tension-loop steps (the wall stamps of the actuator
commands it sends, one per step), the coordinator's cycle times (its ``stats`` command), the
round trip from a module state's publication to the arrival of the setpoint that answers it
(matched by ``state_seq``), and each process's CPU from /proc.
"""

from __future__ import annotations

import os
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from coordinator.launch import RigProcesses, free_port
from coordinator.observe import RigObserver
from coordinator.service import percentiles
from schemas import keys
from schemas.bus import Bus
from schemas.messages import ActuatorCommand, OperatorCommand, OperatorReply
from schemas.rig import load_rig
from schemas.session import endpoint, open_session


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


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def bench_loop(rig_file: str, seconds: float = 10.0, settle: float = 6.0,
               realtime: bool = False, port: int | None = None) -> LoopFigures:
    """Run a local rig and measure it (see the module docstring)."""
    rig = load_rig(rig_file)
    port = port or free_port()
    if realtime:  # the measuring process must not be starved by the rig it measures
        from schemas.session import enable_realtime

        enable_realtime()
    bus = Bus(open_session([endpoint(port)], []))
    observer = RigObserver(bus, rig.name)
    steps: dict[str, list[float]] = defaultdict(list)
    recording = [False]

    def on_command(command: ActuatorCommand, _key: str) -> None:
        if recording[0]:
            steps[command.id].append(command.stamp)

    bus.subscribe(keys.sim_command(rig.name), ActuatorCommand, on_command, inline=True)
    procs = RigProcesses(rig_file, port, None, realtime)
    figures = LoopFigures(seconds, realtime)
    try:
        procs.start_sim()
        for module_id in rig.module_ids:
            procs.start_agent(module_id)
        procs.start_coordinator()
        time.sleep(settle)
        start_cpu = {n: _cpu_seconds(c.process.pid) for n, c in procs.children.items()}
        t0 = time.monotonic()
        recording[0] = True
        time.sleep(seconds)
        recording[0] = False
        elapsed = time.monotonic() - t0
        figures.cpu = {n: 100.0 * (_cpu_seconds(c.process.pid) - start_cpu[n]) / elapsed
                       for n, c in procs.children.items()}
        replies = bus.query(keys.coordinator_cmd(rig.name, "stats"),
                            OperatorCommand("stats").encode(), timeout=3.0)
        if replies:
            data = OperatorReply.decode(replies[0]).data
            figures.cycle_us = [data["cycle_p50_us"], data["cycle_p99_us"],
                                data["cycle_p999_us"], data["cycle_max_us"]]
            figures.qp_hz = data["qp_hz"]
        for module_id, stamps in steps.items():
            s = np.sort(np.asarray(stamps))
            if s.size > 2:
                figures.loop_hz[module_id] = (s.size - 1) / (s[-1] - s[0])
                figures.loop_interval_ms[module_id] = percentiles(list(np.diff(s) * 1e3))
        trips = []
        for module_id in rig.module_ids:
            sent = {s.message.seq: s.message.stamp  # type: ignore[attr-defined]
                    for s in observer.since(observer.states, t0, module_id)}
            for seen in observer.since(observer.setpoints, t0, module_id):
                stamp = sent.get(seen.message.state_seq)  # type: ignore[attr-defined]
                if stamp:
                    trips.append((seen.wall - stamp) * 1e3)
        figures.round_trip_ms = percentiles(trips)
        status = observer.latest_status()
        figures.settled_error_mm = status.pose_error * 1e3 if status else float("nan")
    finally:
        procs.stop_all()
        bus.close()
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
