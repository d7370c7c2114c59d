"""Watching a running rig: ``co3mandr coordinator status`` and the launcher's status line."""

from __future__ import annotations

import json
import threading
import time

from schemas import keys
from schemas.bus import Bus
from schemas.messages import CoordinatorStatus


def format_status(s: CoordinatorStatus, width: int = 0) -> str:
    """One line: mode, members and their tensions and modes, pose error, loop rates."""
    members = " ".join(f"{m}={t:.0f}N" + (f"({mode[0]})" if mode != "ACTIVE" else "")
                       for m, t, mode in zip(s.members, s.tensions,
                                             s.modes or ("ACTIVE",) * len(s.members),
                                             strict=True))
    line = (f"{s.mode} | {members or 'no modules'} | pose err {s.pose_error * 1000:.0f} mm "
            f"at z {s.position[2]:.3f} m | residual {max(abs(r) for r in s.residual):.1f} "
            f"{'ok' if s.feasible else 'INFEASIBLE'} | QP {s.qp_hz:.0f} Hz, cycle "
            f"{s.cycle_us:.0f} us, solve {s.solve_us:.0f} us" +
            (f" | tension loops {min(s.loop_hz):.0f}-{max(s.loop_hz):.0f} Hz"
             if s.loop_hz else ""))
    return line[:width] if width > 0 else line


class StatusWatcher:
    """The newest CoordinatorStatus of a rig (thread-safe; zenoh's thread writes it)."""

    def __init__(self, bus: Bus, rig: str) -> None:
        self.latest: CoordinatorStatus | None = None
        self.received = 0
        self._event = threading.Event()
        bus.subscribe(keys.coordinator_status(rig), CoordinatorStatus, self._on_status)

    def _on_status(self, status: CoordinatorStatus, _key: str) -> None:
        self.latest = status
        self.received += 1
        self._event.set()

    def wait(self, timeout: float) -> CoordinatorStatus | None:
        """The next status to arrive within ``timeout`` s (None if none does)."""
        self._event.clear()
        self._event.wait(timeout)
        return self.latest if self._event.is_set() else None


def watch(rig: str, connect: list[str], live: bool, as_json: bool, timeout: float) -> int:
    """Print the rig's status once (or live until Ctrl-C); exit 1 if no coordinator answers."""
    from schemas.session import open_session

    bus = Bus(open_session([], connect))
    watcher = StatusWatcher(bus, rig)
    try:
        status = watcher.wait(timeout)
        if status is None:
            print(f"no coordinator status from rig {rig} within {timeout:.1f} s "
                  f"(connected to {', '.join(connect) or 'nothing'})")
            return 1
        while True:
            print(json.dumps(status.to_dict()) if as_json else format_status(status),
                  flush=True)
            if not live:
                return 0
            time.sleep(0.5)
            status = watcher.wait(timeout)
            if status is None:
                print("the coordinator went silent")
                return 1
    except KeyboardInterrupt:
        return 0
    finally:
        bus.close()
