"""A whole rig in one process without zenoh: world, agents and coordinator stepped in lock
step (agents at the sim rate, the coordinator at the QP rate). For tests, tuning and
experiments; the processes run the same cores."""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence

from agents.core import AgentCore, Frame, module_info
from coordinator.core import CoordinatorCore, CycleOutput
from schemas.rig import Rig
from sim.world import World


def read_frame(world: World, module_id: str) -> Frame:
    """A module's readings now, as the frame its agent steps on (stamped with world time)."""
    r = world.read(module_id)
    return Frame(r.load_cell, r.yaw, r.pitch, r.drum_angle, r.drum_speed, r.current, world.t)


class Harness:
    """World + agents + coordinator, with ideal transport."""

    def __init__(self, rig: Rig, modules: Sequence[str] | None = None, seed: int = 0,
                 latency_steps: int = 0) -> None:
        self.rig = rig
        self.world = World(rig, seed=seed)
        self.dt = 1.0 / rig.rates.sim
        self.agents: dict[str, AgentCore] = {}
        self.coordinator = CoordinatorCore(rig, epoch=1)
        self.coordinator_alive = True
        self.t = 0.0
        self._steps = 0
        self._qp_every = max(1, round(rig.rates.sim / rig.rates.qp))
        self.last: CycleOutput | None = None
        # frames and commands in flight: each reaches the other side ``latency_steps`` later
        self.latency_steps = latency_steps
        self._in_flight: deque[list[tuple[str, float, bool]]] = deque()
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

    def step(self) -> None:
        """One sim period: every agent steps on its frame, then (at the QP rate) the
        coordinator cycles and its setpoints reach the agents."""
        self.world.step(self.dt)
        self.t += self.dt
        self._steps += 1
        commands = []
        for module_id, agent in self.agents.items():
            command, state = agent.step(read_frame(self.world, module_id), self.t)
            commands.append((module_id, command.current, command.brake))
            self.coordinator.on_state(state, self.t)
        self._in_flight.append(commands)
        while len(self._in_flight) > self.latency_steps:
            for module_id, current, brake in self._in_flight.popleft():
                self.world.command(module_id, current, brake)
        if self.coordinator_alive and self._steps % self._qp_every == 0:
            self.last = self.coordinator.cycle(self.t)
            for sp in self.last.setpoints:
                if sp.id in self.agents:
                    self.agents[sp.id].on_setpoint(sp, self.t)

    def run(self, seconds: float) -> None:
        """Step for ``seconds`` of world time."""
        for _ in range(round(seconds / self.dt)):
            self.step()
