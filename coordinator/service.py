"""``co3mandr coordinator run``: the rig's coordinator process.

Its asyncio loop takes module liveliness, info and states, the sim's true pose (as motion
capture) and e-stops, and runs a QP cycle of :class:`~coordinator.core.CoordinatorCore` at the
QP rate, paced by the arrival of module states (so that each cycle works on fresh states and
answers them at once); a slow timer keeps cycling when no state arrives, so that lost modules
are still dropped. One coordinator per rig: a coordinator that finds a live coordinator token
waits in STANDBY, without commanding, until that token goes.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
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
        self._last_cycle = -1.0
        self._setpoints: dict[str, Publisher] = {}
        self._payload = bus.publisher(keys.payload_state(rig.name))
        self._status = bus.publisher(keys.coordinator_status(rig.name))
        self._token: Any = None
        self._queried: dict[str, float] = {}
        self._inbox: dict[str, tuple[ModuleState, float]] = {}
        self._cycle_pending = False
        self._trigger_t = 0.0

    # ------------------------------------------------------------------ wiring

    def start(self) -> None:
        rig = self.rig.name
        self.bus.liveliness(keys.alive_module(rig), self._on_module_token)
        self.bus.subscribe(f"{keys.PREFIX}/{rig}/module/*/info", ModuleInfo, self._on_info)
        self.bus.subscribe(keys.module_state(rig), ModuleState, self._on_state, inline=True)
        self.bus.subscribe(keys.sim_pose(rig), SimPose, self._on_pose)
        self.bus.subscribe(keys.estop(rig), EStop, lambda e, _k: self.core.on_estop(e.engage))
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

    def _on_module_token(self, key: str, alive: bool) -> None:
        module_id = key.rsplit("/", 1)[-1]
        log.info("module %s token %s", module_id, "alive" if alive else "gone")
        self.core.on_alive(module_id, alive)
        if alive:
            self._ask_info(module_id)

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
        problem = self.core.on_info(info)
        if problem:
            log.error("%s: not a member", problem)

    def _on_pose(self, pose: SimPose, _key: str) -> None:
        self.core.on_mocap(pose.position, pose.quaternion, pose.velocity,
                           pose.angular_velocity, time.monotonic())

    def _on_state(self, state: ModuleState, _key: str) -> None:
        """On zenoh's thread: keep the newest state; wake the loop when a cycle is due (one
        hand-over per cycle, not one per state)."""
        now = time.monotonic()
        self._inbox[state.id] = (state, now)
        if now - self._last_cycle >= self.period * 0.95 and not self._cycle_pending:
            self._cycle_pending = True
            self._trigger_t = now
            loop = self.bus.loop
            assert loop is not None
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(self._due)

    def _due(self) -> None:
        self._cycle_pending = False
        self.cycle(time.monotonic(), self._trigger_t)

    def _take_inbox(self) -> None:
        for module_id in list(self._inbox):
            state, t = self._inbox.pop(module_id)
            member = self.core.members.get(module_id)
            if member is not None and member.info is None and member.alive:
                self._ask_info(module_id)
            self.core.on_state(state, t)

    # ------------------------------------------------------------------ the cycle

    def cycle(self, now: float, inputs_t: float | None = None) -> None:
        """One QP cycle: solve, publish the setpoints and the payload state. The cycle time
        runs from ``inputs_t``, the arrival of the state that made the cycle due."""
        self._take_inbox()
        if not self.commanding:
            return
        self._last_cycle = now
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
        self.cycle_us.append((time.monotonic() - (inputs_t or now)) * 1e6)
        self.cycle_t.append(now)

    def qp_hz(self) -> float:
        """Cycles per second over the last second."""
        if len(self.cycle_t) < 2:
            return 0.0
        last = self.cycle_t[-1]
        recent = [t for t in list(self.cycle_t)[-2000:] if last - t <= 1.0]
        span = recent[-1] - recent[0]
        return (len(recent) - 1) / span if span > 0 else 0.0

    async def timers(self) -> None:
        """Status at the status rate; a cycle when states stop arriving (modules gone)."""
        status_every = 1.0 / self.rig.rates.status
        next_status = time.monotonic()
        while True:
            await asyncio.sleep(min(0.01, status_every))
            now = time.monotonic()
            if not self.commanding:
                continue
            if now - self._last_cycle > 2.5 * self.period:
                self.cycle(now)
            if now >= next_status:
                next_status = now + status_every
                recent = list(self.cycle_us)[-500:]
                self._status.put(self.core.status(now, self.qp_hz(),
                                                  percentiles(recent, (50,))[0]))

    # ------------------------------------------------------------------ operator commands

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
            s = self.core.status(now, self.qp_hz())
            return OperatorReply(ok=True, message=f"{s.mode} with {len(s.members)} modules",
                                 data={"members": ",".join(s.members)}).encode()
        if name == "stats":
            p50, p99, p999, worst = percentiles(self.cycle_us)
            return OperatorReply(ok=True, data={
                "cycle_p50_us": p50, "cycle_p99_us": p99, "cycle_p999_us": p999,
                "cycle_max_us": worst, "cycles": float(len(self.cycle_us)),
                "qp_hz": self.qp_hz(), "invalid": float(self.bus.invalid)}).encode()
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
            asyncio_loop.call_soon_threadsafe(self.core.move_to, goal, now, speed)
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
    timers = asyncio.create_task(coordinator.timers())
    try:
        await asyncio.wait_for(stop.wait(), timeout=duration)
    except TimeoutError:
        pass
    finally:
        timers.cancel()
        bus.close()
    p50, p99, _, worst = percentiles(coordinator.cycle_us)
    log.info("coordinator stopped: %d cycles, cycle p50 %.0f us p99 %.0f us max %.0f us",
             len(coordinator.cycle_us), p50, p99, worst)
    return 0
