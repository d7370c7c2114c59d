"""``co3mandr agent``: one module's process.

Each hardware frame runs one tension-loop step where it arrives, on the hardware backend's
thread (the hardware is the clock): no hand-over to another thread per step, which on this kind
of machine cost more CPU than the step itself. Setpoints are taken on zenoh's thread as well;
the asyncio loop holds the rest (the coordinator's token, e-stops, the frame watchdog, the
clean stop). One lock guards the module's core between them.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
import threading
import time

from agents import hardware as hw
from agents.core import AgentCore, Command, Frame, module_info
from schemas import keys
from schemas.bus import Bus
from schemas.messages import EStop, ModuleMode, TensionSetpoint
from schemas.rig import Rig

log = logging.getLogger("co3mandr.agent")
FRAME_TIMEOUT = 0.5  # s without a hardware frame: a sensor fault (the VM stalls up to ~0.12 s;
# meanwhile the drive's own watchdog has braked the drum after 0.1 s)


class Agent:
    """The process around an :class:`AgentCore`."""

    def __init__(self, rig: Rig, module_id: str, bus: Bus, backend: str) -> None:
        self.rig = rig
        self.spec = rig.module(module_id)
        self.core = AgentCore(rig, self.spec)
        self.bus = bus
        self.hardware = hw.create(backend, rig, self.spec, bus)
        self.info = module_info(rig, module_id, backend, stamp=time.time())
        self._state_pub = bus.publisher(keys.module_state(rig.name, module_id))
        self._last_mode = ModuleMode.STANDBY
        self._last_frame: float | None = None  # no frame yet: waiting for the hardware
        self.steps = 0
        self.lock = threading.Lock()
        self.stopped = False  # the drum was locked for good on a stop
        self._state_every = max(1, round(rig.rates.tension / rig.rates.state))

    def start(self) -> None:
        """Answer the info queryable, take setpoints, tokens and e-stops, start the hardware's
        frames, publish the info and declare the module's liveliness token (last: a module is
        announced only once it can answer)."""
        rig, mid = self.rig.name, self.spec.id
        info_wire = self.info.encode()
        self.bus.queryable(keys.module_info(rig, mid), lambda _k, _p: info_wire)
        self.bus.liveliness(keys.alive_coordinator(rig), self._on_coordinator, inline=True)
        self.bus.subscribe(keys.module_setpoint(rig, mid), TensionSetpoint, self._on_setpoint,
                           inline=True)
        self.bus.subscribe(keys.estop(rig), EStop, self._on_estop)
        self.hardware.start(self.on_frame)
        self.bus.publisher(keys.module_info(rig, mid)).put(self.info)
        self.token = self.bus.token(keys.alive_module(rig, mid))

    def _on_coordinator(self, _key: str, alive: bool) -> None:
        with self.lock:
            self.core.on_coordinator(alive)

    def _on_setpoint(self, setpoint: TensionSetpoint, _key: str) -> None:
        with self.lock:
            self.core.on_setpoint(setpoint, time.monotonic())

    def _on_estop(self, estop: EStop, _key: str) -> None:
        with self.lock:
            self.core.on_estop(estop.engage)

    async def leave(self, timeout: float = 2.0) -> None:
        """A clean stop: ask the coordinator to ramp this module's share out, drop out of the
        rig (token), then let the rest of the tension down and go slack before the process
        ends. A killed agent's drive brakes instead."""
        with self.lock:
            handed_over = self.core.mode in (ModuleMode.ACTIVE, ModuleMode.HOLD) and \
                self.core.coordinator_alive
            if handed_over:
                self.core.announce_leave()
        if handed_over:
            await asyncio.sleep(self.rig.safety.ramp_in + 0.1)
        self.token.undeclare()
        with self.lock:
            if not handed_over:  # nobody takes its share: the cable stays locked, not dropped
                self.stopped = True
                self.hardware.send(Command(current=0.0, brake=True))
                return
            self.core.leave()
        for _ in range(int(timeout / 0.01)):
            if self.core.left or self._last_frame is None:
                break
            await asyncio.sleep(0.01)

    def on_frame(self, frame: Frame) -> None:
        """One tension-loop step, on the frame's arrival (on the hardware's thread)."""
        now = time.monotonic()
        with self.lock:
            if self.stopped:
                return
            self._last_frame = now
            command, state = self.core.step(frame, now, stamp=time.time())
            self.hardware.send(command)
        self.steps += 1
        if self.steps % self._state_every == 0 or state.mode is not self._last_mode:
            self._state_pub.put(state)
        self._last_mode = state.mode

    async def watchdog(self) -> None:
        """A module without frames is in FAULT: say so, since its states stop with them."""
        while True:
            await asyncio.sleep(0.02)
            last = self._last_frame
            if last is not None and time.monotonic() - last > FRAME_TIMEOUT:
                with self.lock:
                    if "sensor: no frame" not in self.core.faults:
                        log.error("module %s: no hardware frame for %.0f ms: FAULT",
                                  self.spec.id, FRAME_TIMEOUT * 1e3)
                    self.core.fault("sensor: no frame")
                    self.core.mode = ModuleMode.FAULT


async def run_agent(rig: Rig, module_id: str, backend: str, listen: list[str],
                    connect: list[str], config_file: str | None = None,
                    duration: float | None = None) -> int:
    """Run one module's agent until SIGINT/SIGTERM or ``duration`` seconds."""
    from schemas.session import open_session

    loop = asyncio.get_running_loop()
    session = open_session(listen, connect, config_file=config_file)
    bus = Bus(session, loop)
    agent = Agent(rig, module_id, bus, backend)
    agent.start()
    log.info("agent %s of rig %s up (%s hardware)", module_id, rig.name, backend)
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    watchdog = asyncio.create_task(agent.watchdog())
    try:
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), timeout=duration)
        await agent.leave()
    finally:
        watchdog.cancel()
        bus.close()
    log.info("agent %s stopped after %d steps", module_id, agent.steps)
    return 0
