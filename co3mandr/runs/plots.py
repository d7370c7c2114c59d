"""``co3mandr plot RUN.mcap --out DIR``: PNG plots of a recorded run and a short summary.

``tensions.png`` (each module's measured tension and the coordinator's setpoint to it),
``position.png`` (the payload's estimated position and its target, per axis), ``modes.png``
(every module's mode and the coordinator's over time), ``qp.png`` (QP rate, cycle and solve
time) and ``summary.md`` (duration, modules, largest tension, largest position error, mode
changes, faults). :func:`run_figures` is pure (a run in, the summary's figures out).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from co3mandr.plotting import pyplot, save
from co3mandr.runs.record import Run

MAX_CHANGES = 40  # mode changes listed in the summary
BLIP = 0.05  # s: a HOLD this short and back to ACTIVE is a late setpoint, counted, not listed


def _single(run: Run, topic: str) -> list[tuple[float, dict[str, Any]]]:
    return next(iter(run.of(topic).values()), [])


def run_figures(run: Run) -> dict[str, Any]:
    """The summary's figures: duration, modules, largest tension (and whose), largest
    position error, the mode changes and the faults seen."""
    states = run.per_module("module/state")
    status = _single(run, "coordinator/status")
    duration = (run.messages[-1][0] - run.messages[0][0]) / 1e9 if run.messages else 0.0
    largest = max(((m["tension"], module_id) for module_id, series in states.items()
                   for _, m in series), default=(float("nan"), ""))
    errors = [(t, m["pose_error"]) for t, m in status if m.get("pose_error") is not None]
    worst = max(errors, key=lambda e: e[1], default=(float("nan"), float("nan")))
    arrived = next((t for t, m in status if m.get("arrived")), None)
    tracking = max((e for e in errors if arrived is not None and e[0] >= arrived),
                   key=lambda e: e[1], default=(float("nan"), float("nan")))
    changes: list[tuple[float, str, str, str]] = []
    faults: dict[str, tuple[float, str]] = {}
    for module_id, series in sorted(states.items()):
        last = None
        for t, m in series:
            if m["mode"] != last:
                if last is not None:
                    changes.append((t, module_id, last, m["mode"]))
                last = m["mode"]
            for fault in m.get("faults", []):
                faults.setdefault(f"{module_id}: {fault}", (t, module_id))
    last = None
    for t, m in status:
        if m["mode"] != last:
            if last is not None:
                changes.append((t, "coordinator", last, m["mode"]))
            last = m["mode"]
        for out in m.get("out", []):
            faults.setdefault(f"out {out}", (t, "coordinator"))
    changes.sort()
    blips = _hold_blips(changes)
    return {"duration_s": duration, "messages": len(run.messages),
            "keys": len({m[1] for m in run.messages}), "complete": run.complete,
            "rig": run.rig_name, "modules": sorted(states),
            "max_tension_n": float(largest[0]), "max_tension_module": largest[1],
            "max_position_error_m": float(worst[1]), "max_position_error_at_s": float(worst[0]),
            "first_arrived_s": arrived, "max_tracking_error_m": float(tracking[1]),
            "max_tracking_error_at_s": float(tracking[0]),
            "mode_changes": [c for k, c in enumerate(changes) if k not in blips],
            "hold_blips": len(blips) // 2,
            "faults": sorted((t, name) for name, (t, _) in faults.items())}


def _hold_blips(changes: list[tuple[float, str, str, str]]) -> set[int]:
    """The indices of ACTIVE -> HOLD -> ACTIVE pairs of one module within :data:`BLIP`."""
    last: dict[str, int] = {}
    out: set[int] = set()
    for k, (t, who, a, b) in enumerate(changes):
        if a == "ACTIVE" and b == "HOLD":
            last[who] = k
        elif a == "HOLD" and b == "ACTIVE" and who in last and t - changes[last[who]][0] < BLIP:
            out.update((last.pop(who), k))
    return out


def summary_markdown(figures: dict[str, Any]) -> str:
    """``summary.md`` of :func:`run_figures`."""
    f = figures
    lines = [f"# Run of rig {f['rig']}", "",
             f"- duration: {f['duration_s']:.1f} s, {f['messages']} messages on {f['keys']} "
             f"keys" + ("" if f["complete"] else " (the recording was cut off: read up to "
                                                  "its last chunk)"),
             f"- modules: {', '.join(f['modules']) or 'none'}",
             f"- largest tension: {f['max_tension_n']:.1f} N ({f['max_tension_module']})",
             f"- largest position error: {f['max_position_error_m'] * 1000:.1f} mm at "
             f"{f['max_position_error_at_s']:.1f} s" + (
                 f"; once the payload first arrived ({f['first_arrived_s']:.1f} s): "
                 f"{f['max_tracking_error_m'] * 1000:.1f} mm at "
                 f"{f['max_tracking_error_at_s']:.1f} s" if f["first_arrived_s"] is not None
                 else ""),
             f"- mode changes: {len(f['mode_changes'])}, besides {f['hold_blips']} HOLDs of "
             f"under {BLIP * 1000:.0f} ms (a setpoint late, then on time again)", ""]
    if f["mode_changes"]:
        lines += ["| t (s) | who | from | to |", "|---|---|---|---|"]
        lines += [f"| {t:.2f} | {who} | {a} | {b} |"
                  for t, who, a, b in f["mode_changes"][:MAX_CHANGES]]
        if len(f["mode_changes"]) > MAX_CHANGES:
            lines.append(f"| ... | {len(f['mode_changes']) - MAX_CHANGES} more | | |")
        lines.append("")
    lines.append("## Faults")
    lines.append("")
    lines += [f"- {t:.2f} s: {name}" for t, name in f["faults"]] or ["- none"]
    lines += ["", "Plots: tensions.png, position.png, modes.png, qp.png.", ""]
    return "\n".join(lines)


def plot_run(run: Run, out: Path) -> list[Path]:
    """Write the plots and ``summary.md`` into ``out``; the files written."""
    plt = pyplot()
    out.mkdir(parents=True, exist_ok=True)
    states = run.per_module("module/state")
    setpoints = run.per_module("module/setpoint")
    status = _single(run, "coordinator/status")
    payload = _single(run, "payload/state")
    written: list[Path] = []

    fig, ax = plt.subplots(figsize=(10, 5))
    for k, (module_id, series) in enumerate(sorted(states.items())):
        color = f"C{k % 10}"
        ax.plot([t for t, _ in series], [m["tension"] for _, m in series], color=color, lw=1,
                label=f"{module_id} measured")
        sent = setpoints.get(module_id, [])
        ax.plot([t for t, _ in sent], [m["tension"] for _, m in sent], color=color, lw=0.8,
                ls="--", label=f"{module_id} commanded")
    ax.set(xlabel="time (s)", ylabel="cable tension (N)",
           title=f"{run.rig_name}: tensions, measured and commanded")
    ax.legend(fontsize=7, ncol=2)
    written.append(out / "tensions.png")
    save(fig, written[-1])

    fig, axes = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    for k, name in enumerate("xyz"):
        axes[k].plot([t for t, _ in payload], [m["position"][k] for _, m in payload], lw=1,
                     label="estimate")
        axes[k].plot([t for t, _ in status], [m["target"][k] for _, m in status], lw=1,
                     ls="--", label="target")
        axes[k].set(ylabel=f"{name} (m)")
    axes[0].legend(fontsize=8)
    axes[0].set_title(f"{run.rig_name}: the payload's position and its target")
    axes[-1].set(xlabel="time (s)")
    written.append(out / "position.png")
    save(fig, written[-1])

    fig, ax = plt.subplots(figsize=(10, 1.2 + 0.45 * (len(states) + 1)))
    rows = sorted(states)
    palette = {"STANDBY": "0.8", "IDLE": "0.8", "BACKUP": "0.8", "ACTIVE": "tab:green",
               "HOLD": "tab:orange", "SAFE": "tab:red", "FAULT": "black"}
    for row, series in enumerate([states[m] for m in rows] + [status]):
        if not series:
            continue
        t = [s for s, _ in series] + [series[-1][0]]
        modes = [m["mode"] for _, m in series]
        start = 0
        for i in range(1, len(modes) + 1):
            if i == len(modes) or modes[i] != modes[start]:
                ax.barh(row, t[i] - t[start], left=t[start], height=0.6,
                        color=palette.get(modes[start], "tab:blue"))
                start = i
    ax.set(yticks=range(len(rows) + 1), yticklabels=[*rows, "coordinator"], xlabel="time (s)",
           title="modes: grey standby/idle, green active, orange hold, red safe, black fault")
    written.append(out / "modes.png")
    save(fig, written[-1])

    fig, (rate, cycle) = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    t = [s for s, _ in status]
    rate.plot(t, [m.get("qp_hz", np.nan) for _, m in status], lw=1)
    rate.set(ylabel="QP rate (Hz)", title=f"{run.rig_name}: the coordinator's QP")
    cycle.plot(t, [m.get("cycle_us", np.nan) for _, m in status], lw=1, label="cycle")
    cycle.plot(t, [m.get("solve_us", np.nan) for _, m in status], lw=1, label="solve")
    cycle.set(xlabel="time (s)", ylabel="time (us)")
    cycle.legend(fontsize=8)
    written.append(out / "qp.png")
    save(fig, written[-1])

    written.append(out / "summary.md")
    written[-1].write_text(summary_markdown(run_figures(run)))
    return written
