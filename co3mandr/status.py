"""Watching a running rig: ``co3mandr coordinator status`` and the launcher's status line."""

from __future__ import annotations

import json
import math
import time

from co3mandr.observe import RigObserver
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
            (f" | tension loops {min(s.loop_hz):.0f}-{max(s.loop_hz):.0f} Hz"
             if s.loop_hz else ""))
    if s.out:
        line += " | out: " + "; ".join(s.out)
    return line[:width] if width > 0 else line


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
