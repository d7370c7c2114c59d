"""A passive observer of a running rig: records what goes over the wire, for the loop
benchmark and the multi-process tests. It subscribes and never publishes.

It keeps each message as it arrived, with its arrival times, and decodes it only when it is
read: a four-module rig sends some 4,500 messages a second, and decoding each on zenoh's
thread cost this process, on the rig's own cores, more than reading the few a test looks at."""

from __future__ import annotations

import gc
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import msgpack

from runtime.bridge import Bridge
from schemas import keys
from schemas.codec import Message
from schemas.errors import SchemaError
from schemas.link import SimPose
from schemas.messages import CoordinatorStatus, ModuleState, TensionSetpoint

HISTORY = 60000  # messages kept per stream
FREEZE_EVERY = 4096
"""Messages kept between two ``gc.freeze()`` calls: the history is millions of small objects
without cycles (freed by their counts as the deques drop them), and the collector's full
passes over them stopped this process for 0.5 s at a time while it watched the 32-module rig,
so that what arrived then was stamped 0.5 s late (a round trip's p99 read 650 ms instead of
7 ms). Frozen, the collector leaves them alone."""


class Seen:
    """A message and when it arrived here (monotonic and wall clock); ``message`` decodes it
    on first use (None if it is not a valid message of its type: counted on the bridge).
    ``payload``: its bytes, or, for one of a batch (a module computer's), its map."""

    __slots__ = ("_bridge", "_cls", "_decoded", "_key", "_payload", "mono", "wall")

    def __init__(self, mono: float, wall: float, cls: type[Message],
                 payload: bytes | dict[str, Any], key: str, bridge: Bridge) -> None:
        self.mono, self.wall = mono, wall
        self._cls, self._payload, self._key, self._bridge = cls, payload, key, bridge
        self._decoded: Message | None = None

    @property
    def message(self) -> Any:
        if self._decoded is None:
            payload = self._payload
            if isinstance(payload, dict):
                try:
                    self._decoded = self._cls.from_dict(payload)
                except SchemaError as exc:
                    self._bridge.count_invalid(self._key, str(exc))
            else:
                self._decoded = self._bridge.decode(self._cls, payload, self._key)
        return self._decoded


class RigObserver:
    """Records module states, setpoints, the true pose and the coordinator's status."""

    def __init__(self, bus: Bridge, rig: str, states: bool = True, setpoints: bool = True,
                 poses: bool = True, history: int = HISTORY) -> None:
        self.lock = threading.Lock()
        self._kept = 0
        self.history = history
        self.states: dict[str, deque[Seen]] = {}
        self.setpoints: dict[str, deque[Seen]] = {}
        self.poses: deque[Seen] = deque(maxlen=history)
        self.status: deque[Seen] = deque(maxlen=history)
        self._bus = bus
        if states:
            self._keep(keys.module_state(rig), ModuleState, self.states)
            self._keep_batches(keys.computer_states(rig), "states", ModuleState, self.states)
        if setpoints:
            self._keep(f"{keys.PREFIX}/{rig}/module/*/setpoint", TensionSetpoint, self.setpoints)
            self._keep_batches(f"{keys.PREFIX}/{rig}/computer/*/setpoints", "setpoints",
                               TensionSetpoint, self.setpoints)
        if poses:
            self._keep(keys.sim_pose(rig), SimPose, self.poses)
        self._keep(keys.coordinator_status(rig), CoordinatorStatus, self.status)

    def _keep(self, key: str, cls: type[Message], into: dict[str, deque[Seen]] | deque[Seen]
              ) -> None:
        """Keep every message on ``key`` in ``into`` (a table by module id: the key's
        ``module/ID/...`` segment)."""
        bus, history, lock = self._bus, self.history, self.lock
        monotonic, wall = time.monotonic, time.time

        def keep(payload: bytes, key_expr: str) -> None:
            seen = Seen(monotonic(), wall(), cls, payload, key_expr, bus)
            self._count(1)
            if isinstance(into, deque):
                into.append(seen)
                return
            module_id = key_expr.split("/")[3]
            queue = into.get(module_id)
            if queue is None:
                with lock:
                    queue = into.setdefault(module_id, deque(maxlen=history))
            queue.append(seen)

        bus.subscribe_raw(key, keep)

    def _keep_batches(self, key: str, name: str, cls: type[Message],
                      into: dict[str, deque[Seen]]) -> None:
        """Keep each message of the batches on ``key`` (their list ``name``) in ``into`` by
        its module, as if it had come on its own key (each unpacked here, checked when
        read)."""
        bus, history, lock = self._bus, self.history, self.lock
        monotonic, wall = time.monotonic, time.time

        def keep(payload: bytes, key_expr: str) -> None:
            mono, now = monotonic(), wall()
            try:
                items = msgpack.unpackb(payload, raw=False)[name]
                ids = [item["id"] for item in items]
            except Exception as exc:  # any bad bytes or shape: msgpack raises many types
                bus.count_invalid(key_expr, f"not a batch of {cls.NAME} ({exc!r})")
                return
            for module_id, item in zip(ids, items, strict=True):
                queue = into.get(module_id)
                if queue is None:
                    with lock:
                        queue = into.setdefault(str(module_id), deque(maxlen=history))
                queue.append(Seen(mono, now, cls, item, key_expr, bus))
            self._count(len(items))

        bus.subscribe_raw(key, keep)

    def _count(self, n: int) -> None:
        """Count messages kept; freeze them all every :data:`FREEZE_EVERY` (zenoh's thread)."""
        before, self._kept = self._kept, self._kept + n
        if before // FREEZE_EVERY != self._kept // FREEZE_EVERY:
            gc.freeze()

    # ------------------------------------------------------------------ queries

    def pose(self) -> SimPose | None:
        """The newest true pose."""
        return self.poses[-1].message if self.poses else None

    def latest_status(self) -> CoordinatorStatus | None:
        """The newest coordinator status."""
        return self.status[-1].message if self.status else None

    def rig_time(self) -> float | None:
        """The rig's time now, s (:attr:`CoordinatorStatus.rig_time`): the newest status's;
        on the wall clock advanced by this machine's clock since it arrived (the rig's time
        flows while no status comes), on the sim's clock not (the rig stands still while its
        sim does). None before any status."""
        if not self.status:
            return None
        seen = self.status[-1]
        status: CoordinatorStatus | None = seen.message
        if status is None:
            return None
        if status.clock == "sim":
            return status.rig_time
        return status.rig_time + (time.monotonic() - seen.mono)

    def next_status(self, after: float, timeout: float) -> Seen | None:
        """The newest coordinator status, once one has arrived after monotonic time ``after``
        (None if none does within ``timeout`` s)."""
        arrived = self.wait_until(lambda: bool(self.status) and self.status[-1].mono > after,
                                  timeout)
        return self.status[-1] if arrived else None

    def latest_state(self, module_id: str) -> ModuleState | None:
        """A module's newest state."""
        queue = self.states.get(module_id)
        return queue[-1].message if queue else None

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
