"""Watching a running rig: ``co3mandr coordinator status`` and the launcher's status line."""

from __future__ import annotations

import json
import math
import time

from co3mandr.rig.observe import RigObserver
from runtime.bridge import open_bridge
from runtime.security import Security
from schemas.messages import CoordinatorStatus


def format_status(s: CoordinatorStatus, width: int = 0) -> str:
    """One line: mode, members and their tensions and modes, pose error, loop rates."""
    members = " ".join(f"{m}={t:.0f}N" + (f"({mode[0]})" if mode != "ACTIVE" else "")
                       for m, t, mode in zip(s.members, s.tensions,
                                             s.modes or ("ACTIVE",) * len(s.members),
                                             strict=True))
    source = f" {s.source}" if s.source else ""
    line = (f"{s.mode}{source} | {members or 'no modules'} | pose err "
            f"{s.pose_error * 1000:.0f} mm "
            f"at z {s.position[2]:.3f} m | residual {max(abs(r) for r in s.residual):.1f} "
            f"{'ok' if s.feasible else 'INFEASIBLE'} | QP {s.qp_hz:.0f} Hz, cycle "
            f"{s.cycle_us:.0f} us, solve {s.solve_us:.0f} us" +
            (f", {s.late_cycles} cycles late" if s.late_cycles else "") +
            (f" | tension loops {min(s.loop_hz):.0f}-{max(s.loop_hz):.0f} Hz"
             if s.loop_hz else "") +
            (f" | {clock_words(s)}" if s.clock else ""))
    if s.out:
        line += " | out: " + "; ".join(s.out)
    if s.set_down and s.mode in ("SET_DOWN", "SAFE"):
        line += f" | {s.set_down}"
    return line[:width] if width > 0 else line


def clock_words(s: CoordinatorStatus) -> str:
    """The clock the rig follows and its real-time factor ("wall clock, real time x0.67";
    "" from a coordinator that does not say)."""
    if not s.clock:
        return ""
    return f"{s.clock} clock" + (f", real time x{s.realtime_factor:.2f}"
                                 if s.realtime_factor else "")


BEHIND = 0.9
"""A rig below this fraction of its real-time factor or of its rates is behind."""


def behind(s: CoordinatorStatus) -> str:
    """In words, how far the rig is behind real time or its rates ("" when it keeps time, or
    when the status does not say: an older coordinator's)."""
    if not s.qp_target or not s.loop_target or not s.qp_hz:
        return ""  # an older coordinator's, or one that has not cycled for a second yet
    measured = [hz for hz in s.loop_hz if hz > 0.0]  # 0: a member not measured yet
    loops = f"loops {min(measured):.0f} Hz of {s.loop_target:.0f}" if measured else ""
    qp = f"QP {s.qp_hz:.0f} Hz of {s.qp_target:.0f}"
    rates = ", ".join(x for x in (loops, qp) if x)
    slow_rates = s.qp_hz < BEHIND * s.qp_target or \
        (bool(measured) and min(measured) < BEHIND * s.loop_target)
    rtf = s.realtime_factor
    if s.clock == "sim":
        if slow_rates:
            return (f"the rig misses its rates on the sim clock ({rates}): a process does "
                    "not follow the sim's time")
        if 0.0 < rtf < BEHIND:
            return (f"this machine runs the rig at {rtf:.2f} of real time on the sim clock "
                    f"({rates} of its own time): right, but slower than real time")
        return ""
    if slow_rates or 0.0 < rtf < BEHIND:
        factor = f"at {rtf:.2f} of real time" if rtf > 0.0 else "behind its rates"
        return f"this machine runs the rig {factor}: {rates}; try --clock sim"
    return ""


def watch(rig: str, connect: list[str], live: bool, as_json: bool, timeout: float,
          security: Security | None = None) -> int:
    """Print the rig's status once (or live until Ctrl-C); exit 1 if no coordinator answers."""


    bus = open_bridge([], connect, mode="client", security=security)
    observer = RigObserver(bus, rig, states=False, setpoints=False, poses=False, history=2)
    try:
        seen = observer.next_status(-math.inf, timeout)
        if seen is None:
            print(f"no coordinator status from rig {rig} within {timeout:.1f} s "
                  f"(connected to {', '.join(connect) or 'nothing'})")
            return 1
        while True:
            status: CoordinatorStatus = seen.message
            print(json.dumps(status.to_dict()) if as_json else format_status(status),
                  flush=True)
            if not live:
                return 0
            time.sleep(0.5)
            seen = observer.next_status(seen.mono, timeout)
            if seen is None:
                print("the coordinator went silent")
                return 1
    except KeyboardInterrupt:
        return 0
    finally:
        bus.close()
