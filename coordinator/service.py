"""``co3mandr coordinator run``: the rig's coordinator process.

The QP thread (a :class:`~runtime.threads.Paced` loop at the QP rate) owns the
:class:`~coordinator.core.CoordinatorCore`; see :mod:`runtime.threads`. Each cycle
drains what arrived since the last one (module states, infos and tokens, motion capture,
e-stops, the coordinator token, operator commands), cycles the core and puts one setpoint per
member, the payload state and, at the status rate, the status. One coordinator per rig: one
that finds a live coordinator token stands by (BACKUP, commanding nothing) until that token
goes, then takes the rig from the tensions the modules hold.
"""

from __future__ import annotations

import collections
import logging
import math
import threading
import time
from collections.abc import Awaitable, Callable
from typing import Any

from coordinator.commands import Commands
from coordinator.core import CoordinatorCore
from coordinator.rig_commands import RIG_COMMANDS
from runtime.bridge import Bridge, Publisher, Request, open_bridge
from runtime.lifecycle import Service
from runtime.security import Security
from runtime.threads import Paced, percentiles, rate
from schemas import keys
from schemas.errors import SchemaError
from schemas.link import CoordinatorCycle, SimClock, checked_clock
from schemas.messages import (
    CoordinatorStatus,
    EStop,
    MocapPose,
    ModuleInfo,
    OperatorCommand,
    OperatorReply,
    TensionSetpoint,
    TensionSetpoints,
)
from schemas.odometry import Odometry
from schemas.rig import Rig
from schemas.rows import OneState, StateBatch, StateRows, Values

log = logging.getLogger("co3mandr.coordinator")
CYCLE_PARTS = ("inputs", "core", "qp", "outputs")
"""A cycle's parts as its stats give them: taking the inputs (decoding the states and every
other message, each state into the core), the core's cycle (members, estimate, desired
wrench, QP, setpoints), the QP's solve within it, and the outputs (encoding and putting the
setpoints and the payload state)."""
STATS_WINDOW = 20000  # cycles kept for the loop statistics
INFO_RETRY = 0.5  # s between two requests for the info of one module
TOKEN_RECHECK = 1.0
"""s between two liveliness queries for a module whose states arrive while its token reads
gone: a token's end and its new start, across a link re-established after a stall, can arrive
in either order, and a module left out for that waits for its next token change."""
LIVELINESS_SETTLE = 0.3  # s for the liveliness history to arrive before taking the rig
STALL = 1.0
QUARANTINE = 0.2
"""After a stall of the coordinator's own longer than ``STALL`` s (SIGSTOP; zenoh's lease:
its links have gone), the states that arrive in the next ``QUARANTINE`` s are dropped: they
are the backlog its sockets kept while it stood still, stamped as new when read. Its modules
(in SAFE by then) rejoin from fresh states, each pinned at the tension it holds (a 32 N step
was seen after a 3 s freeze when the backlog's old tensions seeded the resumption). Shorter
stalls, which a loaded machine makes often, go on as before: a quarantine after a 0.15 s
starvation dropped every module and an emulated drive's watchdog faulted one."""


class Coordinator(Service):
    """The process around a :class:`CoordinatorCore`."""

    name = "coordinator"

    def __init__(self, rig: Rig, bridge: Bridge, backend: str | None = None,
                 pose_source: str | None = None, qp_rate: float | None = None,
                 clock: str = "wall") -> None:
        super().__init__(bridge)
        checked_clock(clock)
        self.rig = rig
        self.clock = clock
        self.realtime_factor = 0.0  # the sim's, from its clock (0: no sim heard)
        self.cycles = 0
        self.epoch = time.time_ns() // 1_000_000  # higher than any earlier coordinator's
        self.core = CoordinatorCore(rig, self.epoch, backend, pose_source)
        self.commands = Commands(self.core)
        self.pacer = Paced(1.0 / (qp_rate or rig.rates.qp), self.cycle)
        self.commanding = False
        self.cycle_us: collections.deque[float] = collections.deque(maxlen=STATS_WINDOW)
        self.parts_us: dict[str, collections.deque[float]] = {
            part: collections.deque(maxlen=STATS_WINDOW) for part in CYCLE_PARTS}
        """Each commanding cycle's parts, us (:data:`CYCLE_PARTS`)."""
        self.cycle_t: collections.deque[float] = collections.deque(maxlen=STATS_WINDOW)
        self._status_every = max(1, round((qp_rate or rig.rates.qp) / rig.rates.status))
        # by key builder and name: a module's setpoints or base orders, or a computer's batch
        self._publishers: dict[tuple[Callable[[str, str], str], str], Publisher] = {}
        self._computers = {m.id: m.computer for m in rig.modules if m.computer}
        """The module computer of each module that has one: its setpoints go out, and its
        states come in, batched per computer."""
        self._info_requests: dict[str, Request] = {}
        self._token_requests: dict[str, Request] = {}
        self._token_asked: dict[str, float] = {}
        self._asked: dict[str, float] = {}
        self._token: Any = None
        self._halt = threading.Event()
        self._now = time.monotonic()  # the cycle's clock, for the commands it answers
        self._last_cycle: float | None = None
        self._quarantine_until = -math.inf  # after a stall of its own: states not trusted

    def start(self) -> None:
        """Declare the inputs the QP thread drains and the outputs it puts."""
        rig, b = self.rig.name, self.bridge
        self._states = b.inbox(keys.module_state(rig), OneState, 4096)
        self._batches = b.inbox(keys.computer_states(rig), StateBatch, 1024)
        self._infos = b.inbox(f"{keys.PREFIX}/{rig}/module/*/info", ModuleInfo, 256)
        self._mocap = b.inbox(keys.mocap_pose(rig), MocapPose, 64)
        self._odometry = b.inbox(keys.module_odometry(rig), Odometry, 256)
        self._estops = b.inbox(keys.estop(rig), EStop, 16)
        self._module_tokens = b.tokens(keys.alive_module(rig))
        self._coordinator_tokens = b.tokens(keys.alive_coordinator(rig))
        self._commands = b.queries(keys.coordinator_cmd(rig))
        self._payload = b.publisher(keys.payload_state(rig))
        self._status = b.publisher(keys.coordinator_status(rig))
        self._ticks = b.waking_inbox(keys.sim_clock(rig), SimClock, 64)
        self._cycled = b.publisher(keys.coordinator_cycle(rig))

    def tasks(self) -> dict[str, Awaitable[object]]:
        """The QP loop, on its own thread."""
        return {"qp": self.thread(self._run, "qp")}

    def halt(self) -> None:
        """End the QP loop."""
        self._halt.set()
        self.pacer.stop()

    def _run(self) -> None:
        if self._halt.wait(LIVELINESS_SETTLE):
            return
        if not self.take_rig():
            log.warning("another coordinator commands rig %s: standing by", self.rig.name)
        if self.clock == "sim":
            self._follow_clock()
        else:
            self.pacer.run()

    def _follow_clock(self) -> None:
        """On the sim's clock: one cycle per QP period of simulated time, on the sim's ticks,
        each answered with a CoordinatorCycle once its setpoints are out."""
        period = self.pacer.period
        due = -math.inf
        silent_since = time.monotonic()
        while not self._halt.is_set():
            if not self._ticks.wait(0.1):
                if time.monotonic() - silent_since > 2.0:
                    log.warning("no tick from the sim's clock for 2 s (is the sim running, "
                                "with --clock sim?)")
                    silent_since = time.monotonic()
                continue
            ticks = self._ticks.drain()
            if not ticks:
                continue
            silent_since = time.monotonic()
            tick = ticks[-1]  # ticks missed while this process stood still are not replayed
            self.realtime_factor = tick.realtime_factor
            if tick.t >= due - 1e-9:
                self.cycle(tick.t)
                due = tick.t + period
            self._cycled.put(CoordinatorCycle(epoch=self.epoch, t=tick.t))

    # ------------------------------------------------------------------ the rig's token

    def take_rig(self) -> bool:
        """Declare the coordinator token unless another coordinator holds it (waits up to
        0.5 s for the answer; on the QP thread, while nothing is commanded)."""
        if self.commanding:
            return True
        self._coordinator_tokens.drain()  # what it says now is in the answer below
        if self.bridge.tokens_alive(keys.alive_coordinator(self.rig.name), timeout=0.5):
            self.core.stand_by()
            return False
        self._token = self.bridge.token(keys.alive_coordinator(self.rig.name, self.epoch))
        self.core.take_rig()
        self.commanding = True
        log.info("coordinator epoch %d commands rig %s", self.epoch, self.rig.name)
        return True

    # ------------------------------------------------------------------ the cycle

    def _ask_info(self, module_id: str, now: float) -> None:
        if now - self._asked.get(module_id, -INFO_RETRY) >= INFO_RETRY:
            self._asked[module_id] = now
            self._info_requests[module_id] = self.bridge.request(
                keys.module_info(self.rig.name, module_id), timeout=1.0)

    def _ask_token(self, module_id: str) -> None:
        now = time.monotonic()
        if module_id not in self._token_requests and \
                now - self._token_asked.get(module_id, -TOKEN_RECHECK) >= TOKEN_RECHECK:
            self._token_asked[module_id] = now
            self._token_requests[module_id] = self.bridge.token_request(
                keys.alive_module(self.rig.name, module_id), timeout=1.0)

    def _on_info(self, info: ModuleInfo) -> None:
        problem = self.core.on_info(info)
        if problem:
            log.error("%s: not a member", problem)

    def take_inputs(self, now: float) -> None:
        """Drain what arrived since the last cycle into the core: module tokens, infos and
        states (each checked: :meth:`checked_states`), motion capture, e-stops, the sim's
        ticks and the rig's coordinator token."""
        core = self.core
        for key, alive in self._module_tokens.drain():
            module_id = key.rsplit("/", 1)[-1]
            core.on_alive(module_id, alive)
            log.info("module %s token %s", module_id, "alive" if alive else "gone")
            if alive:
                self._ask_info(module_id, now)
        for module_id, request in list(self._token_requests.items()):
            if request.drain_keys() and not core.membership.members[module_id].alive:
                core.on_alive(module_id, True)
                log.warning("module %s token alive, asked again: its states came while its "
                            "token read gone", module_id)
                self._ask_info(module_id, now)
            if request.expired(time.monotonic()):
                del self._token_requests[module_id]
        for module_id, request in list(self._info_requests.items()):
            for payload in request.drain():
                info = self.bridge.decode(ModuleInfo, payload,
                                          keys.module_info(self.rig.name, module_id))
                if info is not None:
                    self._on_info(info)
            if request.expired(now):
                del self._info_requests[module_id]
        for info in self._infos.drain():
            self._on_info(info)
        rows = self.checked_states()
        if now < self._quarantine_until:
            rows = StateRows([])  # the backlog of a stall: old states stamped as new on arrival
        for module_id in dict.fromkeys(rows.ids):
            member = core.membership.members.get(module_id)
            if member is not None and member.info is None and member.alive:
                self._ask_info(module_id, now)
            if member is not None and not member.alive:
                self._ask_token(module_id)
        core.on_states(rows, now)
        pose = self._mocap.newest()
        if pose is not None:
            core.on_mocap(pose, now)
        for key, odometry in self._odometry.drain_keyed():
            if key.endswith(f"/{odometry.id}/odometry"):
                core.on_odometry(odometry.id, odometry)
            else:
                self.bridge.count_invalid(key, f"odometry of module {odometry.id!r} on another "
                                               "module's key")
        for estop in self._estops.drain():
            core.on_estop(estop.engage)
        if self.clock == "wall":  # the sim's ticks, ten a second: its real-time factor
            for tick in self._ticks.drain():
                self.realtime_factor = tick.realtime_factor
        for _key, alive in self._coordinator_tokens.drain():
            if not alive and not self.commanding:
                log.info("the rig's coordinator token went: taking the rig")
                self.take_rig()

    def _publisher_for(self, name: str, key: Callable[[str, str], str]) -> Publisher:
        """The publisher on ``key`` of the rig and ``name`` (a module's setpoints or base
        orders, a computer's batch), made once."""
        pub = self._publishers.get((key, name))
        if pub is None:
            pub = self._publishers[(key, name)] = self.bridge.publisher(key(self.rig.name, name))
        return pub

    def checked_states(self) -> StateRows:
        """The states since the last cycle, oldest first, as arrays: each module's own, and
        those of the module computers' batches; a state that is not its key's module's, or
        a batch's that is not one of its computer's modules by the rig file, is dropped and
        counted (access control checks who puts on a key, not what the message says)."""
        out: list[Values] = []
        invalid = self.bridge.count_invalid
        for key, state in self._states.drain_keyed():
            if key.endswith(f"/{state.id}/state"):
                out.append(state.values)
            else:
                invalid(key, f"a state of module {state.id!r} on another module's key")
        computers = self._computers
        for key, batch in self._batches.drain_keyed():
            computer = key.rsplit("/", 2)[-2]
            if batch.computer != computer:
                invalid(key, f"a batch of computer {batch.computer!r} on {computer!r}'s key")
                continue
            for values in batch.values:
                if computers.get(values[0]) == computer:
                    out.append(values)
                else:
                    invalid(key, f"a state of module {values[0]!r}, not one of computer "
                                 f"{computer!r}'s")
        return StateRows(out)

    def cycle(self, now: float) -> None:
        """One QP cycle at time ``now`` (of the clock the process follows): take the new
        inputs, solve, put the setpoints and the payload state; answer operator commands; the
        status at the status rate."""
        started = time.perf_counter()
        self.cycles += 1
        if self._last_cycle is not None and now - self._last_cycle > STALL:
            log.warning("the coordinator stood still for %.2f s: its modules' states are "
                        "taken afresh after %.2f s", now - self._last_cycle, QUARANTINE)
            self._quarantine_until = now + QUARANTINE
        self._last_cycle = now
        self.take_inputs(now)
        self._now = now
        self._commands.drain(self._answer)
        if not self.commanding:
            return
        taken = time.perf_counter()
        out = self.core.cycle(now, time.time())
        cycled = time.perf_counter()
        for module_id in out.joined:
            log.info("module %s joined: ramping in over %.1f s", module_id,
                     self.rig.safety.ramp_in)
        for module_id in out.left:
            log.warning("module %s left: out of the QP", module_id)
        batches: dict[str, list[TensionSetpoint]] = {}
        for sp in out.setpoints:
            computer = self._computers.get(sp.id)
            if computer:
                batches.setdefault(computer, []).append(sp)
            else:
                self._publisher_for(sp.id, keys.module_setpoint).put(sp)
        for computer, batch in batches.items():
            self._publisher_for(computer, keys.computer_setpoints).put(
                TensionSetpoints(computer=computer, setpoints=tuple(batch)))
        if out.payload is not None:
            self._payload.put(out.payload)
        for drive in out.drives:
            self._publisher_for(drive.id, keys.module_drive).put(drive)
            log.info("module %s's base ordered %s", drive.id, drive.site
                     if drive.go else "to stop")
        done = time.perf_counter()
        self.cycle_us.append((done - started) * 1e6)
        parts = self.parts_us
        parts["inputs"].append((taken - started) * 1e6)
        parts["core"].append((cycled - taken) * 1e6)
        parts["qp"].append(out.result.solve_us if out.result is not None else 0.0)
        parts["outputs"].append((done - cycled) * 1e6)
        self.cycle_t.append(now)
        if self.cycles % self._status_every == 0:
            recent = list(self.cycle_us)[-500:]
            self._status.put(self.status(now, percentiles(recent, (50,))[0]))

    def status(self, now: float, cycle_us: float = 0.0) -> CoordinatorStatus:
        """The core's status with this process's clock, rates and real-time factor, and the
        rig's time (the sim's, ``now``, on its clock; else this computer's wall clock)."""
        return self.core.status(now, self.qp_hz(), cycle_us, clock=self.clock,
                                realtime_factor=self.realtime_factor,
                                qp_target=1.0 / self.pacer.period, late_cycles=self.pacer.late,
                                rig_time=now if self.clock == "sim" else time.time())

    def qp_hz(self) -> float:
        """Cycles per second over the last second."""
        return rate(self.cycle_t)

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
        now = self._now
        if name == "status":
            s = self.status(now)
            return OperatorReply(ok=True, message=f"{s.mode} with {len(s.members)} modules",
                                 data={"members": ",".join(s.members)}).encode()
        if name == "stats":
            p50, p99, p999, worst = percentiles(self.cycle_us)
            return OperatorReply(ok=True, data={
                "cycle_p50_us": p50, "cycle_p99_us": p99, "cycle_p999_us": p999,
                "cycle_max_us": worst, "cycles": float(len(self.cycle_us)),
                "cycles_total": float(self.cycles), "realtime_factor": self.realtime_factor,
                "qp_hz": self.qp_hz(), "invalid": float(self.bridge.invalid),
                **{f"{part}_p50_us": percentiles(times, (50,))[0]
                   for part, times in self.parts_us.items()}}).encode()
        if name in RIG_COMMANDS:
            reply = RIG_COMMANDS[name](self.core, command, now)
            if name == "place" and reply.ok:
                log.info("%s", reply.message)
            return reply.encode()
        if not self.commanding:
            return OperatorReply(ok=False, message=f"{name}: this coordinator stands by: "
                                 "another one commands the rig").encode()
        motion = self.core.director.motion
        reply = self.commands.execute(command, now)
        if reply.ok and self.core.director.motion != motion:  # not every renewal of a jog
            log.info("operator %s: %s", name, reply.message)
        return reply.encode()


async def run_coordinator(rig: Rig, listen: list[str], connect: list[str],
                          config_file: str | None = None, duration: float | None = None,
                          backend: str | None = None, pose_source: str | None = None,
                          qp_rate: float | None = None, security: Security | None = None,
                          clock: str = "wall") -> int:
    """Run the coordinator until SIGINT/SIGTERM or ``duration`` seconds (``security``: a
    secured rig's TLS and access control; ``clock``: ``sim`` to cycle on the sim's time)."""
    from runtime.lifecycle import serve


    bridge = open_bridge(listen, connect, config_file=config_file, security=security)
    coordinator = Coordinator(rig, bridge, backend, pose_source, qp_rate, clock)
    await serve(coordinator, duration)
    p50, p99, _, worst = percentiles(coordinator.cycle_us)
    log.info("coordinator stopped: %d cycles, cycle p50 %.0f us p99 %.0f us max %.0f us",
             len(coordinator.cycle_us), p50, p99, worst)
    return 0
