"""``co3mandr coordinator run``: the rig's coordinator process.

A thread of its own runs the QP cycle of :class:`~coordinator.core.CoordinatorCore` at the QP
rate on ``time.sleep`` deadlines; each cycle drains the module states and motion-capture poses
that wait in zenoh's buffers, so that no Python runs per incoming state. The asyncio loop takes
module liveliness, info and e-stops, answers operator commands and publishes the status; one
lock guards the core between them. One coordinator per rig: a coordinator that finds a live
coordinator token waits in STANDBY, without commanding, until that token goes.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
import threading
import time
from collections import deque
from typing import Any

import numpy as np

from coordinator.core import CoordinatorCore
from schemas import keys
from schemas.bus import Bus, Publisher
from schemas.errors import SchemaError
from schemas.messages import (
    CoordinatorMode,
    EStop,
    ModuleInfo,
    ModuleState,
    OperatorCommand,
    OperatorReply,
    SimPose,
)
from schemas.rig import Rig

log = logging.getLogger("co3mandr.coordinator")
STATS_WINDOW = 20000  # cycles kept for the loop statistics


def percentiles(values: Any, points: tuple[float, ...] = (50, 99, 99.9)) -> list[float]:
    """Percentiles of ``values`` (empty: zeros)."""
    array = np.asarray(list(values), dtype=float)
    if array.size == 0:
        return [0.0 for _ in points] + [0.0]
    return [float(np.percentile(array, p)) for p in points] + [float(array.max())]


class Coordinator:
    """The process around a :class:`CoordinatorCore`."""

    def __init__(self, rig: Rig, bus: Bus, backend: str | None = None,
                 pose_source: str | None = None, qp_rate: float | None = None) -> None:
        self.rig = rig
        self.bus = bus
        self.epoch = time.time_ns() // 1_000_000  # higher than any earlier coordinator's
        self.core = CoordinatorCore(rig, self.epoch, backend, pose_source)
        self.period = 1.0 / (qp_rate or rig.rates.qp)
        self.commanding = False
        self.cycle_us: deque[float] = deque(maxlen=STATS_WINDOW)
        self.cycle_t: deque[float] = deque(maxlen=STATS_WINDOW)
        self._setpoints: dict[str, Publisher] = {}
        self._payload = bus.publisher(keys.payload_state(rig.name))
        self._status = bus.publisher(keys.coordinator_status(rig.name))
        self._token: Any = None
        self._queried: dict[str, float] = {}
        self.lock = threading.Lock()  # the core, between the cycle thread and the loop
        self._states = bus.channel(keys.module_state(rig.name), ModuleState, 4096)
        self._poses = bus.channel(keys.sim_pose(rig.name), SimPose, 64)

    # ------------------------------------------------------------------ wiring

    def start(self) -> None:
        """Take module tokens, infos and e-stops, answer operator commands and watch the
        rig's coordinator token (taking the rig is ``take_rig``)."""
        rig = self.rig.name
        self.bus.liveliness(keys.alive_module(rig), self._on_module_token, inline=True)
        self.bus.subscribe(f"{keys.PREFIX}/{rig}/module/*/info", ModuleInfo, self._on_info)
        self.bus.subscribe(keys.estop(rig), EStop, self._on_estop)
        self.bus.queryable(keys.coordinator_cmd(rig), self._answer)
        self.bus.liveliness(keys.alive_coordinator(rig), self._on_coordinator_token)

    def take_rig(self) -> bool:
        """Declare the coordinator token unless another coordinator holds it."""
        if self.commanding:
            return True
        if self.bus.tokens_alive(keys.alive_coordinator(self.rig.name), timeout=0.5):
            self.core.mode = CoordinatorMode.STANDBY
            return False
        self._token = self.bus.token(keys.alive_coordinator(self.rig.name))
        self.commanding = True
        log.info("coordinator epoch %d commands rig %s", self.epoch, self.rig.name)
        return True

    def _on_coordinator_token(self, _key: str, alive: bool) -> None:
        if not alive and not self.commanding:
            log.info("the rig's coordinator token went: taking the rig")
            asyncio.get_running_loop().call_later(0.01, self.take_rig)

    def _on_estop(self, estop: EStop, _key: str) -> None:
        with self.lock:
            self.core.on_estop(estop.engage)

    def _on_module_token(self, key: str, alive: bool) -> None:
        """On zenoh's thread: a module that is gone is out of the very next cycle."""
        module_id = key.rsplit("/", 1)[-1]
        with self.lock:
            self.core.on_alive(module_id, alive)
        log.info("module %s token %s", module_id, "alive" if alive else "gone")
        if alive and self.bus.loop is not None:
            with contextlib.suppress(RuntimeError):
                self.bus.loop.call_soon_threadsafe(self._ask_info, module_id)

    def _ask_info(self, module_id: str) -> None:
        """Fetch a module's info from its queryable (off the loop: a get blocks)."""
        loop = asyncio.get_running_loop()
        now = time.monotonic()
        if now - self._queried.get(module_id, -1.0) < 0.5:
            return
        self._queried[module_id] = now

        def fetch() -> None:
            for payload in self.bus.query(keys.module_info(self.rig.name, module_id), timeout=1.0):
                try:
                    info = ModuleInfo.decode(payload)
                except SchemaError as exc:
                    log.warning("module %s: invalid info: %s", module_id, exc)
                    continue
                loop.call_soon_threadsafe(self._on_info, info, "")

        loop.run_in_executor(None, fetch)

    def _on_info(self, info: ModuleInfo, _key: str) -> None:
        log.debug("module %s: info received", info.id)
        with self.lock:
            problem = self.core.on_info(info)
        if problem:
            log.error("%s: not a member", problem)

    # ------------------------------------------------------------------ the cycle

    def run_cycles(self, stop: threading.Event) -> None:
        """The QP loop, on its own thread on absolute ``time.sleep`` deadlines (never busy):
        each cycle drains the states and poses that arrived since the last one (they wait in
        zenoh's buffers, so no Python runs per state), solves and publishes."""
        deadline = time.monotonic()
        while not stop.is_set():
            deadline += self.period
            delay = deadline - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif -delay > 5 * self.period:  # a stall: start afresh rather than race
                deadline = time.monotonic()
            with self.lock:
                self.cycle(time.monotonic())

    def _take_inputs(self, now: float) -> None:
        loop = self.bus.loop
        for state in self._states.drain():
            member = self.core.members.get(state.id)
            if member is not None and member.info is None and member.alive and loop:
                with contextlib.suppress(RuntimeError):
                    loop.call_soon_threadsafe(self._ask_info, state.id)
            self.core.on_state(state, now)
        poses = self._poses.drain()
        if poses:
            p = poses[-1]
            self.core.on_mocap(p.position, p.quaternion, p.velocity, p.angular_velocity, now)

    def cycle(self, now: float) -> None:
        """One QP cycle: take the new inputs, solve, publish the setpoints and the payload
        state (the caller holds the lock)."""
        self._take_inputs(now)
        if not self.commanding:
            return
        out = self.core.cycle(now)
        for module_id in out.joined:
            log.info("module %s joined: ramping in over %.1f s", module_id,
                     self.rig.safety.ramp_in)
        for module_id in out.left:
            log.warning("module %s left: out of the QP", module_id)
        for sp in out.setpoints:
            pub = self._setpoints.get(sp.id)
            if pub is None:
                pub = self._setpoints[sp.id] = self.bus.publisher(
                    keys.module_setpoint(self.rig.name, sp.id))
            pub.put(sp)
        if out.payload is not None:
            self._payload.put(out.payload)
        self.cycle_us.append((time.monotonic() - now) * 1e6)
        self.cycle_t.append(now)

    def qp_hz(self) -> float:
        """Cycles per second over the last second (the caller holds the lock)."""
        if len(self.cycle_t) < 2:
            return 0.0
        last = self.cycle_t[-1]
        recent = [t for t in list(self.cycle_t)[-2000:] if last - t <= 1.0]
        span = recent[-1] - recent[0]
        return (len(recent) - 1) / span if span > 0 else 0.0

    async def publish_status(self) -> None:
        """CoordinatorStatus at the status rate."""
        while True:
            await asyncio.sleep(1.0 / self.rig.rates.status)
            if self.commanding:
                with self.lock:
                    recent = list(self.cycle_us)[-500:]
                    status = self.core.status(time.monotonic(), self.qp_hz(),
                                              percentiles(recent, (50,))[0])
                self._status.put(status)

    # ------------------------------------------------------------------ operator commands

    def _move_to(self, goal: tuple[float, float, float], now: float,
                 speed: float | None) -> None:
        with self.lock:
            self.core.move_to(goal, now, speed)

    def _answer(self, key: str, payload: bytes) -> bytes:
        name = key.rsplit("/", 1)[-1]
        try:
            command = OperatorCommand.decode(payload) if payload else OperatorCommand(name)
        except SchemaError as exc:
            return OperatorReply(ok=False, message=str(exc)).encode()
        if command.command != name:
            return OperatorReply(ok=False, message=f"command {command.command!r} sent to "
                                 f"{key}").encode()
        now = time.monotonic()
        if name == "status":
            with self.lock:
                s = self.core.status(now, self.qp_hz())
            return OperatorReply(ok=True, message=f"{s.mode} with {len(s.members)} modules",
                                 data={"members": ",".join(s.members)}).encode()
        if name == "stats":
            with self.lock:
                samples, qp_hz = list(self.cycle_us), self.qp_hz()
            p50, p99, p999, worst = percentiles(samples)
            return OperatorReply(ok=True, data={
                "cycle_p50_us": p50, "cycle_p99_us": p99, "cycle_p999_us": p999,
                "cycle_max_us": worst, "cycles": float(len(self.cycle_us)),
                "qp_hz": qp_hz, "invalid": float(self.bus.invalid)}).encode()
        if name == "move":
            position = command.args.get("position")
            if not (isinstance(position, list) and len(position) == 3):
                return OperatorReply(ok=False, message="move needs args.position = [x, y, z] "
                                     "(m)").encode()
            speed = command.args.get("speed")
            if speed is not None and not (isinstance(speed, float) and speed > 0.0):
                return OperatorReply(ok=False, message="args.speed must be > 0 m/s").encode()
            goal = (float(position[0]), float(position[1]), float(position[2]))
            asyncio_loop = self.bus.loop
            assert asyncio_loop is not None
            asyncio_loop.call_soon_threadsafe(self._move_to, goal, now, speed)
            return OperatorReply(ok=True, message=f"moving to {goal}").encode()
        return OperatorReply(ok=False, message=f"unknown command {name!r}; use status, stats, "
                             "move").encode()


async def run_coordinator(rig: Rig, listen: list[str], connect: list[str],
                          config_file: str | None = None, duration: float | None = None,
                          backend: str | None = None, pose_source: str | None = None,
                          qp_rate: float | None = None) -> int:
    """Run the coordinator until SIGINT/SIGTERM or ``duration`` seconds."""
    from schemas.session import open_session

    loop = asyncio.get_running_loop()
    bus = Bus(open_session(listen, connect, config_file=config_file), loop)
    coordinator = Coordinator(rig, bus, backend, pose_source, qp_rate)
    coordinator.start()
    await asyncio.sleep(0.3)  # let the liveliness history arrive
    if not coordinator.take_rig():
        log.warning("another coordinator commands rig %s: standing by", rig.name)
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    status = asyncio.create_task(coordinator.publish_status())
    halt = threading.Event()
    cycles = threading.Thread(target=coordinator.run_cycles, args=(halt,), name="qp",
                              daemon=True)
    cycles.start()
    try:
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), timeout=duration)
    finally:
        halt.set()
        cycles.join(timeout=2.0)
        status.cancel()
        bus.close()
    p50, p99, _, worst = percentiles(coordinator.cycle_us)
    log.info("coordinator stopped: %d cycles, cycle p50 %.0f us p99 %.0f us max %.0f us",
             len(coordinator.cycle_us), p50, p99, worst)
    return 0
