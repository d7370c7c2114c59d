"""A whole rig in one process without zenoh: world, agents and coordinator stepped in lock
step (agents at the sim rate, the coordinator at the QP rate). For tests, tuning and
experiments; the processes run the same cores."""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

from agents.core import AgentCore, Frame, module_info
from agents.crew import CrewVehicle
from agents.hardware import Basic
from coordinator.commands import Commands
from coordinator.core import CoordinatorCore, CycleOutput
from coordinator.rig_commands import RIG_COMMANDS
from schemas.frames import tilt_from_gravity
from schemas.messages import ModuleState, OperatorCommand, OperatorReply, TensionSetpoint
from schemas.odometry import ODOMETRY_RATE, BaseMotion, Odometry
from schemas.rig import Rig
from schemas.rows import StateRows
from sim.world import World, hanging_rig


def read_frame(world: World, module_id: str) -> Frame:
    """A module's readings now, as the frame its agent steps on (stamped with world time)."""
    r = world.read(module_id)
    return Frame(r.load_cell, r.yaw, r.pitch, r.drum_angle, r.drum_speed, r.current, world.t,
                 tilt=tilt_from_gravity(r.imu_accel))


class Harness:
    """World + agents + coordinator, with ideal transport: ``latency_steps`` sim periods
    between a module's frame and the command that answers it (its drive's bus), and
    ``bus_latency_steps`` between the agents and the coordinator each way (the network).
    The world's mobile bases are the vehicles: they follow the coordinator's orders at once
    and report their odometry at its rate (:data:`~schemas.odometry.ODOMETRY_RATE`), save
    those of ``silent_vehicles`` (a vehicle that never answers); a base of the ``crew``
    vehicle is carried by the sim's crew, and its odometry is its agent's
    :class:`~agents.crew.CrewVehicle`'s, told by the agent's IMU."""

    def __init__(self, rig: Rig, modules: Sequence[str] | None = None, seed: int = 0,
                 latency_steps: int = 0, bus_latency_steps: int = 0) -> None:
        self.rig = rig
        self.world = World(rig, seed=seed)
        self.dt = 1.0 / rig.rates.sim
        self.agents: dict[str, AgentCore] = {}
        self.coordinator = CoordinatorCore(rig, epoch=1)
        self.commands = Commands(self.coordinator)
        self.before_step: list[Callable[[Harness], None]] = []  # e.g. a scripted operator
        self.coordinator_alive = True
        self.t = 0.0
        self._steps = 0
        self._qp_every = max(1, round(rig.rates.sim / rig.rates.qp))
        self.last: CycleOutput | None = None
        self.silent_vehicles: set[str] = set()
        self._odometry_every = max(1, round(rig.rates.sim / ODOMETRY_RATE))
        self._motion = BaseMotion()
        self.crews = {m.id: CrewVehicle(rig, m) for m in rig.modules
                      if m.mobility is not None and m.mobility.vehicle == "crew"}
        # frames and commands in flight: each reaches the other side ``latency_steps`` later
        self.latency_steps = latency_steps
        self._in_flight: deque[list[tuple[str, float, bool]]] = deque()
        self.bus_latency_steps = bus_latency_steps
        self._states: deque[tuple[int, list[ModuleState]]] = deque()
        self._setpoints: deque[tuple[int, list[TensionSetpoint]]] = deque()
        for module_id in modules or rig.module_ids:
            self.add(module_id)

    def add(self, module_id: str) -> None:
        """Start a module's agent."""
        agent = AgentCore(self.rig, self.rig.module(module_id))
        agent.on_coordinator(self.coordinator.epoch, self.coordinator_alive)
        self.agents[module_id] = agent
        self.coordinator.on_info(module_info(self.rig, module_id))
        self.coordinator.on_alive(module_id, True)

    def remove(self, module_id: str) -> None:
        """Kill a module's agent (its drive's watchdog then brakes the drum)."""
        del self.agents[module_id]
        self.coordinator.on_alive(module_id, False)

    def command(self, name: str, **args: Any) -> OperatorReply:
        """An operator command, as the coordinator's queryable would carry it out now."""
        if name in RIG_COMMANDS:
            return RIG_COMMANDS[name](self.coordinator, OperatorCommand(name, args), self.t)
        return self.commands.execute(OperatorCommand(name, args), self.t)

    def step(self) -> None:
        """One sim period: every agent steps on its frame, then (at the QP rate) the
        coordinator cycles and its setpoints reach the agents."""
        for hook in self.before_step:
            hook(self)
        self.world.step(self.dt)
        self.t += self.dt
        self._steps += 1
        commands, states = [], []
        for module_id, agent in self.agents.items():
            command, state = agent.step(read_frame(self.world, module_id), self.t)
            commands.append((module_id, command.current, command.brake))
            states.append(state)
        self._in_flight.append(commands)
        while len(self._in_flight) > self.latency_steps:
            for module_id, current, brake in self._in_flight.popleft():
                self.world.command(module_id, current, brake)
        due = self._steps - self.bus_latency_steps
        self._states.append((self._steps, states))
        while self._states and self._states[0][0] <= due:  # a step's states, as arrays
            self.coordinator.on_states(StateRows.of(self._states.popleft()[1]), self.t)
        if self.coordinator_alive and self._steps % self._qp_every == 0:
            self.last = self.coordinator.cycle(self.t)
            self._setpoints.append((self._steps, self.last.setpoints))
            for order in self.last.drives:
                if order.id in self.silent_vehicles:
                    continue
                self.world.take_order(order)  # its vehicle takes it, as the sim's does
                crew = self.crews.get(order.id)
                if crew is not None and order.go:  # its agent's vehicle tells the crew
                    crew.drive(order.site, order.heading)
                elif crew is not None:
                    crew.stop()
        if self.world.mobile and self._steps % self._odometry_every == 0:
            for i in self.world.mobile:
                module_id = self.world.ids[i]
                if module_id in self.silent_vehicles:
                    continue
                odometry = self._odometry(module_id)
                self.coordinator.on_odometry(module_id, odometry)
                velocity = self._motion.update(odometry, self.t)
                if module_id in self.agents:
                    self.agents[module_id].on_base_motion(velocity, odometry.heading)
        while self._setpoints and self._setpoints[0][0] <= due:
            for sp in self._setpoints.popleft()[1]:
                if sp.id in self.agents:
                    self.agents[sp.id].on_setpoint(sp, self.t)

    def _odometry(self, module_id: str) -> Odometry:
        """A base's odometry: the sim's, or its crew's as its agent's IMU tells it."""
        crew = self.crews.get(module_id)
        if crew is None:
            return self.world.odometry(module_id)
        agent = self.agents.get(module_id)
        crew.sense(agent is not None and agent.stillness is not None and
                   agent.stillness.moving)
        return crew.odometry()

    def run(self, seconds: float) -> None:
        """Step for ``seconds`` of world time."""
        for _ in range(round(seconds / self.dt)):
            self.step()


BENCH_CABLES = ("tied", "slack", "hanging")


class BenchHardware(Basic):
    """One module of a simulated world on the bench, as a :class:`agents.hardware.Hardware`
    in this process: its cable ``tied`` to a fixed point (the payload held where it is),
    ``slack`` (unhooked, the drum free) or ``hanging`` (``mass`` kg hanging from it, free;
    its other cables unhooked). Each ``read`` steps the world one sim period (the
    world is the clock: no waiting); a command reaches the drive ``latency_steps`` periods
    after the frame it answers, as over its bus. For the identification and calibration
    tools' tests and for tuning without processes."""

    name = "bench"

    def __init__(self, rig: Rig, module_id: str, cable: str = "tied", seed: int = 0,
                 latency_steps: int = 1, mass: float = 0.0) -> None:
        if cable not in BENCH_CABLES:
            raise ValueError(f"cable must be one of {', '.join(BENCH_CABLES)}, got {cable!r}")
        if cable == "hanging":
            rig = hanging_rig(rig, module_id, mass)
        self.world = World(rig, seed=seed, command_timeout=math.inf)
        self.module_id = module_id
        self.i = self.world.index(module_id)
        self.dt = 1.0 / rig.rates.sim
        self.latency_steps = latency_steps
        self._in_flight: deque[tuple[float, bool]] = deque()
        for other in self.world.ids:  # the other modules' cables are unhooked
            if other != module_id:
                self.world.cut_cable(other)
        if cable == "slack":
            self.world.cut_cable(module_id)
        elif cable == "tied":
            self.world.fix_payload(self.world.position)
        else:
            self.world.hang_still(module_id)
        self.world.brake[:] = False
        self.world.command_t[:] = 0.0

    def open(self) -> None:
        """Nothing to connect."""

    def read(self, timeout: float) -> Frame | None:
        """Step the world one period; the module's frame then."""
        self.world.step(self.dt)
        return read_frame(self.world, self.module_id)

    def write(self, command: Any) -> None:
        """The command, applied ``latency_steps`` periods later."""
        self._in_flight.append((command.current, command.brake))
        while len(self._in_flight) > self.latency_steps:
            current, brake = self._in_flight.popleft()
            self.world.command(self.module_id, current, brake)

    def close(self) -> None:
        """Nothing to release."""
