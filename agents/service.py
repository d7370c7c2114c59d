"""``co3mandr agent``: one module's process.

The module's tension-loop thread owns its :class:`~agents.core.AgentCore` (see
:mod:`runtime.threads` for the threading model): each hardware frame runs one step
where it arrives (read, update, write), after draining what came since the last frame
(setpoints, e-stops, the coordinator's token, the loop's requests). No frame within the read
timeout still wakes it, to run the frame watchdog and the requests. The asyncio loop holds
the lifecycle: start, the signals, the clean stop.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from collections.abc import Awaitable, Callable, Mapping, Sequence
from typing import Any

import numpy as np

from agents import hardware as hw
from agents.backends import abilities, backends_with
from agents.core import AgentCore, module_info
from agents.hardware import Command, Frame, Hardware
from agents.vehicle import BaseDriver
from agents.vehicle import create as create_vehicle
from runtime.bridge import Bridge, open_bridge
from runtime.lifecycle import Service
from runtime.security import Security
from runtime.threads import Mailbox
from schemas import keys
from schemas.errors import SchemaError
from schemas.link import LOCKSTEP_WAIT, checked_clock
from schemas.messages import (
    EStop,
    ModuleMode,
    ModuleState,
    ModuleStates,
    OperatorCommand,
    OperatorReply,
    TensionSetpoint,
    TensionSetpoints,
)
from schemas.rig import Rig

log = logging.getLogger("co3mandr.agent")
READ_TIMEOUT = 0.02  # s: with no frame, the loop still wakes this often (watchdog, requests)
RARE_EVERY = 4
"""Setpoints are drained every step (drained every other one, at the state rate, their age
read 1 ms later flipped a module between ACTIVE and HOLD four times as often here: HOLD comes
after 6 ms); the coordinator's token, e-stops and requests every RARE_EVERY-th step (4 ms at
1 kHz: well inside the 50 ms in which a module must be SAFE)."""
"""The backends that can step on the sim's clock (the emulated drives answer its lockstep)."""
SIM_CLOCK_FRAME_TIMEOUT = 4 * LOCKSTEP_WAIT
"""s of wall clock without a frame before a loop on the sim's clock faults: the lockstep sim
may wait up to LOCKSTEP_WAIT for a silent process before it steps on."""
STATS_WINDOW = 60000  # tension-loop step times kept for the stats query (a minute at 1 kHz)
STATS_POLL = 0.05  # s between two looks for stats queries (answered off the tension loop)


class ModeLog:
    """What the loop logs of its mode changes: every one, but the flips between ACTIVE and
    HOLD (a setpoint late by a few ms on a loaded machine: HOLD comes after 6 ms) at most once
    every ``every`` s, with how many there were (hundreds a second were logged here, each
    costing the loop a formatted line)."""

    FLIPS = frozenset({ModuleMode.ACTIVE, ModuleMode.HOLD})

    def __init__(self, every: float = 1.0) -> None:
        self.every = every
        self.flips = 0  # ACTIVE <-> HOLD flips not logged yet
        self._logged = -math.inf

    def line(self, before: ModuleMode, after: ModuleMode, now: float) -> str | None:
        """The words to log for a change from ``before`` to ``after`` at monotonic ``now``,
        or None to stay quiet."""
        if {before, after} <= self.FLIPS:
            self.flips += 1
            if now - self._logged < self.every:
                return None
            words = f"{before} -> {after}" + (
                f" ({self.flips} flips between ACTIVE and HOLD since the last said: setpoints "
                f"late)" if self.flips > 1 else "")
        else:
            words = f"{before} -> {after}"
        self._logged, self.flips = now, 0
        return words


class StepTimes:
    """The newest ``size`` step times in a ring: written by the tension loop (a store and a
    count per step), read by another thread (a copy, oldest first, without the two oldest,
    where a write that runs meanwhile lands)."""

    def __init__(self, size: int) -> None:
        self._ring = np.zeros(size)
        self.count = 0

    def append(self, t: float) -> None:
        """One step's time (the tension loop only)."""
        self._ring[self.count % len(self._ring)] = t
        self.count += 1

    def snapshot(self) -> np.ndarray:
        """The kept times, oldest first (any thread)."""
        n, size = self.count, len(self._ring)
        if n <= size:
            return self._ring[:n].copy()
        k = n % size
        return np.concatenate((self._ring[k:], self._ring[:k]))[2:]


LOCKED = Command(current=0.0, brake=True)
"""A stopped module's command, every period: its drum held."""


def clock_options(module_id: str, backend: str, options: Mapping[str, Any] | None,
                  clock: str) -> Mapping[str, Any] | None:
    """A module's hardware options for the clock it steps on: on the sim's (``sim``) its
    backend must follow it (ValueError naming the ones that do), and an emulated drive's
    then answers the sim's steps (``lockstep``)."""
    if clock != "sim":
        return options
    found = abilities(backend)
    if not found.sim_clock:
        raise ValueError(f"module {module_id}: --clock sim steps modules on the sim's frames "
                         f"(hardware {' or '.join(backends_with(sim_clock=True))}), not on "
                         f"{backend!r}")
    return {**(options or {}), "lockstep": True} if found.emulated else options


class Agent(Service):
    """One module's agent: ``async with Agent(rig, module_id, bridge) as agent: await
    agent.run()``. ``hardware``: its hardware already made (a port of a module computer's
    shared bus), else made from ``backend`` and ``options``. ``batched``: a module computer
    steps it (:meth:`step`) and carries its states and setpoints in its batches
    (:meth:`give`), so it has no state publisher or batch inbox of its own.

    Its tension loop is :meth:`step`: a frame in, the period's command and the state to
    publish out; its own loop (a module alone) reads and writes its hardware around it."""

    def __init__(self, rig: Rig, module_id: str, bridge: Bridge, backend: str | None = None,
                 options: Mapping[str, Any] | None = None, clock: str = "wall",
                 hardware: Hardware | None = None, batched: bool = False) -> None:
        super().__init__(bridge)
        checked_clock(clock)
        self.rig = rig
        self.clock = clock
        self.frame_timeout = rig.safety.frame_timeout if clock == "wall" else \
            max(rig.safety.frame_timeout, SIM_CLOCK_FRAME_TIMEOUT)
        self.loop_now = time.monotonic()  # the tension loop's clock at its last step
        self.spec = rig.module(module_id)
        self.name = f"agent-{module_id}"
        self.core = AgentCore(rig, self.spec)
        self.backend = backend or self.spec.hardware
        options = clock_options(module_id, self.backend, options, clock)
        self.hardware = hardware or hw.create(self.backend, rig, self.spec, bridge, options)
        self.info = module_info(rig, module_id, self.backend, stamp=time.time())
        self.mailbox = Mailbox()
        self.steps = 0
        self.stopped = False  # the drum was locked for good on a stop
        self.step_times = StepTimes(STATS_WINDOW)
        self._halt = threading.Event()
        self._state_every = max(1, round(rig.rates.tension / rig.rates.state))
        self._token: Any = None
        self._polls = 0
        self.batched = batched
        self._publish: Callable[[ModuleState], None] = _unset
        self._given: list[TensionSetpoint] = []
        vehicle = create_vehicle(rig, self.spec, bridge)
        self.base = None if vehicle is None else BaseDriver(
            rig, self.spec, bridge, vehicle, lambda: self.core.commanding.epoch,
            self.core.on_base_motion, lambda: self.loop_now, self._base_moving)
        """Its mobile base's driver (None: it stands where it was set down)."""

    def _base_moving(self) -> bool:
        """Whether the module's IMU says its base moves (only a crew's base is watched)."""
        s = self.core.stillness
        return s is not None and s.moving

    def start(self) -> None:
        """Answer the info queryable, take setpoints, tokens and e-stops, open the hardware,
        publish the info and declare the module's token (last: a module is announced only
        once it can answer)."""
        rig, mid, b = self.rig.name, self.spec.id, self.bridge
        b.answer(keys.module_info(rig, mid), self.info.encode())
        self._coordinators = b.tokens(keys.alive_coordinator(rig))
        self._setpoints = b.inbox(keys.module_setpoint(rig, mid), TensionSetpoint, 16)
        computer = self.spec.computer
        self._batches = None if self.batched or not computer else \
            b.inbox(keys.computer_setpoints(rig, computer), TensionSetpoints, 16)
        self._estops = b.inbox(keys.estop(rig), EStop, 16)
        self._stats = b.queries(keys.module_stats(rig, mid))
        self._resets = b.queries(keys.module_reset(rig, mid))
        if not self.batched:
            self._publish = b.publisher(keys.module_state(rig, mid)).put
        self.hardware.open()
        self.hardware.arm()
        if self.base is not None:
            self.base.start()
        b.publisher(keys.module_info(rig, mid)).put(self.info)
        self._token = b.token(keys.alive_module(rig, mid))
        log.info("agent %s of rig %s up (%s hardware)", mid, rig, self.backend)

    def tasks(self) -> dict[str, Awaitable[object]]:
        """The tension loop, on its own thread; the stats queries, answered on the asyncio
        loop (their statistics cost milliseconds the tension loop has not got)."""
        return {"tension-loop": self.thread(self._loop, f"tension-{self.spec.id}"),
                **self.query_tasks()}

    def query_tasks(self, stats: bool = True) -> dict[str, Awaitable[object]]:
        """The tasks beside the tension loop: the stats queries' answers (``stats``; a
        module computer answers all its modules' in one task), and its mobile base's driver,
        if it has one."""
        out: dict[str, Awaitable[object]] = {}
        if stats:
            out["stats"] = serve_stats([self], self._halt)
        if self.base is not None:
            out["base"] = self.base.run(self._halt)
        return out

    def answer_stats(self) -> None:
        """Answer the stats queries that came (on the asyncio loop)."""
        self._stats.drain(self._answer_stats)

    def halt(self) -> None:
        """End the tension loop."""
        self._halt.set()

    def give(self, setpoint: TensionSetpoint) -> None:
        """A setpoint for this module from its computer's batch, taken at the next step (on
        the loop's thread)."""
        self._given.append(setpoint)

    def publish(self, state: ModuleState) -> None:
        """Put a state on the module's own key (not for a batched module)."""
        self._publish(state)

    def withdraw(self) -> None:
        """Leave the rig at once (its token goes; its drive's watchdog holds the drum): a
        module whose loop failed."""
        if self._token is not None:
            self._token.undeclare()
            self._token = None

    # ------------------------------------------------------------------ the tension loop

    def _take_inputs(self, now: float) -> None:
        core = self.core
        self._polls += 1
        for setpoint in self._setpoints.drain():
            core.on_setpoint(setpoint, now)
        if self._given:
            for setpoint in self._given:
                core.on_setpoint(setpoint, now)
            self._given.clear()
        if self._batches is not None:  # a module of a computer, in a process of its own
            mid = self.spec.id
            for batch in self._batches.drain():
                for setpoint in batch.setpoints:
                    if setpoint.id == mid:
                        core.on_setpoint(setpoint, now)
        if self._polls % RARE_EVERY:
            return
        for key, alive in self._coordinators.drain():
            epoch = _epoch_of(key)
            if epoch is not None:
                core.on_coordinator(epoch, alive, now, time.time())
        for estop in self._estops.drain():
            core.on_estop(estop.engage)
        # on this thread (the core is this loop's), on its clock now
        self._resets.drain(lambda _key, _payload: self._answer_reset(now))
        self.mailbox.drain()

    def _loop(self) -> None:
        """Read, update, write, once per hardware frame (the tension-loop thread)."""
        read, write, step, publish = self.hardware.read, self.hardware.write, self.step, \
            self._publish
        self.begin_loop()
        try:
            while not self._halt.is_set():
                command, state = step(read(READ_TIMEOUT), time.monotonic())
                if command is not None:
                    write(command)
                if state is not None:
                    publish(state)
        finally:
            self.hardware.close()

    def begin_loop(self) -> None:
        """Ready the tension loop's own state (on its thread, before its first step)."""
        self._last_mode = self.core.mode
        self._mode_log = ModeLog()
        self._last_frame: float | None = None  # monotonic
        self._now = 0.0

    def step(self, frame: Frame | None, mono: float
             ) -> tuple[Command | None, ModuleState | None]:
        """One pass of the tension loop at ``mono`` (the monotonic clock), with the hardware's
        frame or None (none came within the read timeout): take the inputs, then update, or
        run the frame watchdog. Returns the period's command for the drive (None: nothing to send)
        and the state to publish (None: not this pass). The loop's ``now`` is the monotonic
        clock, or on the sim's clock the frame's own time; the frame watchdog is on the
        monotonic clock either way."""
        core = self.core
        if frame is not None:
            self._last_frame = mono
            self._now = frame.t if self.clock == "sim" else mono
        elif self.clock != "sim":
            self._now = mono
        now = self._now
        self._take_inputs(now)
        if self.stopped:
            return LOCKED, None
        if frame is None:
            last = self._last_frame
            if last is None or mono - last <= self.frame_timeout:
                return None, None
            state = core.frames_lost(time.time())
            if self._last_mode is not ModuleMode.FAULT:
                log.error("module %s: no hardware frame for %.0f ms: FAULT",
                          self.spec.id, self.frame_timeout * 1e3)
            self._last_mode = state.mode
            return None, state
        command = core.update(frame, now)
        self.loop_now = now
        self.step_times.append(now)
        self.steps += 1
        last_mode, published = self._last_mode, None
        if self.steps % self._state_every == 0 or core.mode is not last_mode:
            published = core.state(time.time())
            if core.mode is not last_mode:
                words = self._mode_log.line(last_mode, core.mode, mono)
                if words is not None:
                    log.info("module %s: %s%s", self.spec.id, words,
                             f" ({', '.join(core.faults)})" if core.faults else "")
        self._last_mode = core.mode
        return command, published

    def _answer_reset(self, now: float) -> bytes:
        """A fault reset (``co3mandr reset``): done, or refused with the causes still there."""
        was = self.core.mode
        refused = self.core.reset(now)
        if refused:
            return OperatorReply(ok=False, message=f"{self.spec.id}: {refused}").encode()
        if was is ModuleMode.FAULT:
            log.info("module %s: fault reset: FAULT -> %s", self.spec.id, self.core.mode)
        return OperatorReply(ok=True, message=f"{self.spec.id}: "
                             + ("reset" if was is ModuleMode.FAULT else "no fault")).encode()

    def _answer_stats(self, _key: str, payload: bytes) -> bytes:
        """The tension loop's step intervals over the last ``args.window`` s (default: all
        kept), its mode and counts and the hardware's, for ``co3mandr/R/module/ID/stats``
        (on the asyncio loop: what it reads of the loop's are single values)."""
        window = math.inf
        if payload:
            try:
                window = float(OperatorCommand.decode(payload).args.get("window", math.inf))
            except (SchemaError, TypeError, ValueError) as exc:
                return OperatorReply(ok=False, message=f"stats: {exc}").encode()
        times = self.step_times.snapshot()
        if times.size:
            times = times[times >= times[-1] - window]
        intervals = np.diff(times) * 1e3
        data: dict[str, Any] = {"steps": float(self.steps), "mode": str(self.core.mode),
                                "rejected": float(self.core.rejected),
                                "invalid": float(self.bridge.invalid)}
        counts = getattr(self.hardware, "counts", None)
        if counts is not None:
            data.update(counts())
        if intervals.size:
            p50, p99, p999 = np.percentile(intervals, (50, 99, 99.9))
            data.update(interval_p50_ms=float(p50), interval_p99_ms=float(p99),
                        interval_p999_ms=float(p999), interval_max_ms=float(intervals.max()),
                        loop_hz=float(1e3 / intervals.mean()))
        return OperatorReply(ok=True, data=data).encode()

    # ------------------------------------------------------------------ the clean stop

    def _begin_leave(self) -> bool:
        core = self.core
        handed_over = core.mode in (ModuleMode.ACTIVE, ModuleMode.HOLD) and \
            core.coordinator_alive
        if handed_over:
            core.announce_leave()
        return handed_over

    def _leave_now(self) -> None:
        self.core.leave()
        self.withdraw()

    def _lock(self) -> None:
        self.stopped = True  # from this step on, every command is LOCKED

    async def finish(self) -> None:
        """A clean stop: ask the coordinator to ramp this module's share out, drop out of the
        rig (token), then let the rest of the tension down and go slack. With no live
        coordinator to take its share, the cable stays locked instead. (A killed agent's
        drive brakes on its own watchdog.)"""
        handed_over = await self._call(self._begin_leave)
        if not handed_over:
            self.withdraw()
            await self._call(self._lock)
            return
        await self._after(self.rig.safety.ramp_in + 0.1)
        # one step of the tension thread: from here it ignores setpoints and lets its share
        # down, and it is out of the rig (a stall between the two would let the module go
        # SAFE, locked, while the others still move the payload)
        await self._call(self._leave_now)
        for _ in range(200):
            if await self._call(lambda: self.core.left or self.core.mode is ModuleMode.FAULT):
                break
            await asyncio.sleep(0.01)

    async def _after(self, seconds: float) -> None:
        """Wait ``seconds`` of the tension loop's clock (on the sim's clock, however slowly it
        runs; at most ten times as long on the wall clock)."""
        start, begun = self.loop_now, time.monotonic()
        while self.loop_now - start < seconds and time.monotonic() - begun < 10.0 * seconds:
            await asyncio.sleep(0.01)

    async def _call(self, job: Any) -> Any:
        return await asyncio.wait_for(self.mailbox.call(job), timeout=2.0)


def _unset(_state: ModuleState) -> None:
    raise RuntimeError("start() first: no state publisher yet")


async def serve_stats(agents: Sequence[Agent], halt: threading.Event) -> None:
    """Answer the agents' stats queries every :data:`STATS_POLL` s until ``halt``: one task
    for a module computer's modules (one wake-up a poll, not one each)."""
    while not halt.is_set():
        for agent in agents:
            agent.answer_stats()
        await asyncio.sleep(STATS_POLL)


def _epoch_of(key: str) -> int | None:
    try:
        return keys.parse(key).epoch
    except ValueError:  # a token that is not a coordinator's epoch: not a coordinator
        return None


def batched_computer(rig: Rig, module_ids: list[str], shared: object | None) -> str:
    """The rig file's ``computer`` whose modules' wire a process batches: theirs when they
    step in one loop (on ``shared`` hardware) and are all of that one computer, else ""."""
    computers = {rig.module(m).computer for m in module_ids}
    return computers.pop() if shared is not None and len(computers) == 1 else ""


class ModuleComputer(Service):
    """Several modules in one process (the modules of one module computer): one
    :class:`Agent` each, with its own state, setpoints, token and mode, sharing the process's
    zenoh session. With ``shared`` hardware (one loop for all of them: the sim's
    :class:`~agents.sim_hardware.SimBus`, or their CAN drives' and sensor nodes' buses,
    :class:`~agents.can.computer.CanComputer`) one tension-loop thread steps every module on
    each of the bus's frames, at the cost of one (:meth:`Agent.step`, one
    :meth:`~agents.hardware.SharedHardware.cycle` a period); else (a lab's backend) each
    module has a loop thread of its own. With one loop for modules that are all of one
    ``computer`` of the rig file (:func:`batched_computer`: its agents made ``batched``),
    their wire is batched too: their states of a pass go out in one ModuleStates, and their
    setpoints come in one TensionSetpoints a cycle (each module still takes setpoints on its
    own key). A module whose loop fails is logged and drops out of the rig
    (:meth:`Agent.withdraw`: its token goes; its drive's watchdog holds its drum); the others
    go on."""

    name = "module-computer"

    def __init__(self, agents: list[Agent], bridge: Bridge,
                 shared: hw.SharedHardware | None = None) -> None:
        super().__init__(bridge)
        self.agents = agents
        self.shared = shared
        self.computer = batched_computer(agents[0].rig, [a.spec.id for a in agents], shared)
        unbatched = [a.spec.id for a in agents if a.batched != bool(self.computer)]
        if unbatched:
            raise ValueError(f"modules {', '.join(unbatched)}: made batched={not self.computer}"
                             f" for a computer that {'batches' if self.computer else 'does not'}")
        self._halted: asyncio.Event | None = None
        self._halt = threading.Event()

    def start(self) -> None:
        """Open the shared bus, if any; the computer's batches, if it has them; start every
        module."""
        self._halted = asyncio.Event()
        if self.shared is not None:
            self.shared.open()
        if self.computer:
            rig, b = self.agents[0].rig.name, self.bridge
            self._batches = b.inbox(keys.computer_setpoints(rig, self.computer),
                                    TensionSetpoints, 16)
            self._batch = b.publisher(keys.computer_states(rig, self.computer))
        for agent in self.agents:
            agent.start()

    def tasks(self) -> dict[str, Awaitable[object]]:
        """The tension loop (one for all, or each module's on its own thread, each failing
        alone: the wrappers count as threads, they end when the threads are halted, not
        cancelled) and every module's queries."""
        out: dict[str, Awaitable[object]] = {}
        if self.shared is not None:
            log.info("modules %s: one tension loop (%s)", ", ".join(self.shared.module_ids),
                     type(self.shared).__name__)
            out["tension-loop"] = self.thread(self._loop, "tension-computer")
            out["stats"] = serve_stats(self.agents, self._halt)
            for agent in self.agents:
                for name, task in agent.query_tasks(stats=False).items():
                    out[f"{agent.spec.id}:{name}"] = task
            return out
        for agent in self.agents:
            for name, task in agent.tasks().items():
                future = asyncio.ensure_future(self._alone(agent, task))
                self._threads.add(future)
                out[f"{agent.spec.id}:{name}"] = future
        return out

    def _loop(self) -> None:
        """Each pass: one cycle of the shared bus (the last pass's commands out, the next
        frames in), then every module's step with its frame or None (:meth:`Agent.step`),
        its state batched or put on its own key."""
        assert self.shared is not None
        cycle = self.shared.cycle
        running = {agent.spec.id: agent for agent in self.agents}  # a failed one leaves it
        computer = self.computer
        commands: dict[str, Command] = {}
        for agent in self.agents:
            agent.begin_loop()
        try:
            while not self._halt.is_set():
                frames = cycle(commands, READ_TIMEOUT)
                commands = {}
                mono = time.monotonic()
                if computer:
                    for batch in self._batches.drain():
                        for setpoint in batch.setpoints:
                            owner = running.get(setpoint.id)
                            if owner is not None:
                                owner.give(setpoint)
                states = []
                for module_id, agent in tuple(running.items()):
                    try:
                        command, state = agent.step(frames.get(module_id), mono)
                    except Exception:
                        log.exception("module %s: its tension loop failed; it leaves the rig "
                                      "and the other modules go on", module_id)
                        del running[module_id]  # stepped no more, handed no setpoints
                        agent.withdraw()
                        continue
                    if command is not None:
                        commands[module_id] = command
                    if state is not None:
                        if computer:
                            states.append(state)
                        else:
                            agent.publish(state)
                if states:
                    self._batch.put(ModuleStates(computer=computer, states=tuple(states)))
            if commands:
                cycle(commands, 0.0)  # the last pass's commands go out too
        finally:
            self.shared.close()

    async def _alone(self, agent: Agent, task: Awaitable[object]) -> None:
        try:
            await task
        except Exception:
            log.exception("module %s: its tension loop died; the other modules go on",
                          agent.spec.id)
            agent.withdraw()
            assert self._halted is not None
            await self._halted.wait()  # not done: the others run until the process stops

    def halt(self) -> None:
        """End every tension loop."""
        self._halt.set()
        for agent in self.agents:
            agent.halt()
        if self._halted is not None:
            self._halted.set()

    async def finish(self) -> None:
        """Every module's clean stop, together."""
        await asyncio.gather(*(agent.finish() for agent in self.agents),
                             return_exceptions=True)


def shared_hardware(rig: Rig, module_ids: list[str], backend: str | None, bridge: Bridge,
                    options: Mapping[str, Any] | None, clock: str = "wall"
                    ) -> hw.SharedHardware | None:
    """One loop for all of a module computer's modules, when every one of them is on one
    backend that has it: the sim's link (its abilities' ``shared_bus``:
    :class:`~agents.sim_hardware.SimBus`), or a CAN drive's (its abilities' ``drive``: each
    module's own :class:`~agents.can.hardware.CanHardware`, cycled together by
    :class:`~agents.can.computer.CanComputer`, issue 33)."""
    names = {backend or rig.module(m).hardware for m in module_ids}
    if len(module_ids) < 2 or len(names) != 1:
        return None
    name = names.pop()
    able = abilities(name)
    if able.shared_bus:
        from agents.sim_hardware import SimBus

        merged = {**rig.module(module_ids[0]).hardware_options, **(options or {})}
        return SimBus(rig, module_ids, bridge, merged)
    if able.drive:
        from agents.can.computer import CanComputer
        from agents.can.hardware import CanHardware
        from agents.can.sensors import CanSensors

        made = {}
        for module_id in module_ids:
            spec = rig.module(module_id)
            made[module_id] = hw.create(name, rig, spec, bridge,
                                        clock_options(module_id, name, options, clock))
        if all(isinstance(h, CanHardware) and isinstance(h.sensors, CanSensors)
               for h in made.values()):
            return CanComputer(made, rig.rates.tension)  # type: ignore[arg-type]
        return None  # sensors off the CAN buses (or a lab's backend): a loop per module
    return None


async def run_agent(rig: Rig, module_ids: str | list[str], backend: str | None,
                    listen: list[str], connect: list[str], config_file: str | None = None,
                    duration: float | None = None,
                    options: Mapping[str, Any] | None = None,
                    security: Security | None = None, clock: str = "wall") -> int:
    """Run one module's agent (or, for a list, the modules of one computer) until
    SIGINT/SIGTERM or ``duration`` seconds (``security``: a secured rig's TLS and access
    control; ``clock``: ``sim`` to step on the sim's time)."""
    from runtime.lifecycle import serve


    ids = [module_ids] if isinstance(module_ids, str) else list(module_ids)
    bridge = open_bridge(listen, connect, config_file=config_file, security=security)
    shared = shared_hardware(rig, ids, backend, bridge, options, clock)
    batched = bool(batched_computer(rig, ids, shared))
    agents = [Agent(rig, module_id, bridge, backend, options, clock,
                    hardware=shared.port(module_id) if shared else None, batched=batched)
              for module_id in ids]
    service: Service = agents[0] if len(agents) == 1 else ModuleComputer(agents, bridge, shared)
    await serve(service, duration)
    for agent in agents:
        log.info("agent %s stopped after %d steps", agent.spec.id, agent.steps)
    return 0

