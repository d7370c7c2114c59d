"""A passive observer of a running rig: records what goes over the wire, for the loop
benchmark and the multi-process tests. It subscribes and never publishes."""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from runtime.bridge import Bridge
from schemas import keys
from schemas.messages import CoordinatorStatus, ModuleState, SimPose, TensionSetpoint

HISTORY = 60000  # messages kept per stream


@dataclass(frozen=True, slots=True)
class Seen:
    """A message and when it arrived here (monotonic and wall clock)."""

    mono: float
    wall: float
    message: object


class RigObserver:
    """Records module states, setpoints, the true pose and the coordinator's status."""

    def __init__(self, bus: Bridge, rig: str, states: bool = True, setpoints: bool = True,
                 poses: bool = True, history: int = HISTORY) -> None:
        self.lock = threading.Lock()
        self.history = history
        self.states: dict[str, deque[Seen]] = {}
        self.setpoints: dict[str, deque[Seen]] = {}
        self.poses: deque[Seen] = deque(maxlen=history)
        self.status: deque[Seen] = deque(maxlen=history)
        if states:
            bus.subscribe(keys.module_state(rig), ModuleState,
                          lambda m, _k: self._add(self.states, m.id, m))
        if setpoints:
            bus.subscribe(f"{keys.PREFIX}/{rig}/module/*/setpoint", TensionSetpoint,
                          lambda m, _k: self._add(self.setpoints, m.id, m))
        if poses:
            bus.subscribe(keys.sim_pose(rig), SimPose,
                          lambda m, _k: self._append(self.poses, m))
        bus.subscribe(keys.coordinator_status(rig), CoordinatorStatus,
                      lambda m, _k: self._append(self.status, m))

    def _append(self, queue: deque[Seen], message: object) -> None:
        queue.append(Seen(time.monotonic(), time.time(), message))

    def _add(self, table: dict[str, deque[Seen]], module_id: str, message: object) -> None:
        queue = table.get(module_id)
        if queue is None:
            with self.lock:
                queue = table.setdefault(module_id, deque(maxlen=self.history))
        self._append(queue, message)

    # ------------------------------------------------------------------ queries

    def pose(self) -> SimPose | None:
        """The newest true pose."""
        return self.poses[-1].message if self.poses else None  # type: ignore[return-value]

    def latest_status(self) -> CoordinatorStatus | None:
        """The newest coordinator status."""
        return self.status[-1].message if self.status else None  # type: ignore[return-value]

    def next_status(self, after: float, timeout: float) -> Seen | None:
        """The newest coordinator status, once one has arrived after monotonic time ``after``
        (None if none does within ``timeout`` s)."""
        arrived = self.wait_until(lambda: bool(self.status) and self.status[-1].mono > after,
                                  timeout)
        return self.status[-1] if arrived else None

    def latest_state(self, module_id: str) -> ModuleState | None:
        """A module's newest state."""
        queue = self.states.get(module_id)
        return queue[-1].message if queue else None  # type: ignore[return-value]

    def since(self, table: dict[str, deque[Seen]] | deque[Seen], t: float,
              module_id: str | None = None) -> list[Seen]:
        """Messages that arrived at or after monotonic time ``t``."""
        queue = table if isinstance(table, deque) else table.get(module_id or "", deque())
        return [s for s in list(queue) if s.mono >= t]

    def wait_until(self, predicate: Callable[[], bool], timeout: float,
                   poll: float = 0.05) -> bool:
        """Poll ``predicate`` until it holds or ``timeout`` s pass (bounded)."""
        end = time.monotonic() + timeout
        for _ in range(int(timeout / poll) + 2):
            if predicate():
                return True
            if time.monotonic() >= end:
                break
            time.sleep(poll)
        return predicate()
