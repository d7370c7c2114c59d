"""``co3mandr sim``: the simulated world as a process.

One thread steps the :class:`~sim.world.World` in real time at the rig's sim rate (1 kHz), on
absolute ``time.sleep`` deadlines (never busy-waiting), and after each step publishes every
module's SensorFrame; the true payload pose goes out at the rig's pose rate (the motion-capture
source in simulation). Actuator commands wait in a zenoh ring buffer that each step drains (no
Python on zenoh's threads per command); disturbances arrive on zenoh's thread.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from dataclasses import dataclass

import numpy as np

from schemas import keys
from schemas.bus import Bus
from schemas.frames import quat4, vec3
from schemas.messages import ActuatorCommand, SensorFrame, SimDisturbance, SimPose
from schemas.rig import Rig
from sim.world import World

log = logging.getLogger("co3mandr.sim")
RESYNC_AFTER = 0.05  # s behind real time: skip ahead instead of racing to catch up


@dataclass(slots=True)
class SimStats:
    """How well the world kept real time."""

    steps: int = 0
    late_steps: int = 0  # steps that started more than one period late
    resyncs: int = 0  # stalls longer than RESYNC_AFTER, skipped


class SimProcess:
    """The world, its stepping thread and its zenoh traffic."""

    def __init__(self, rig: Rig, bus: Bus, seed: int = 0) -> None:
        self.rig = rig
        self.world = World(rig, seed=seed)
        self.bus = bus
        self.stats = SimStats()
        self.stop_event = threading.Event()
        self._commands = bus.channel(keys.sim_command(rig.name), ActuatorCommand)
        self._disturbance: np.ndarray | None = None
        self._frames = {m: bus.publisher(keys.sim_sensors(rig.name, m)) for m in rig.module_ids}
        self._pose = bus.publisher(keys.sim_pose(rig.name))
        self._pose_every = max(1, round(rig.rates.sim / rig.rates.pose))
        self._seq = 0

    def start(self) -> None:
        """Subscribe to disturbances (commands wait in their ring buffer from the start)."""
        self.bus.subscribe(keys.sim_disturbance(self.rig.name), SimDisturbance,
                           self._on_disturbance)

    def _on_disturbance(self, message: SimDisturbance, _key: str) -> None:
        self._disturbance = np.asarray(message.wrench, dtype=float)

    def step(self) -> None:
        """Apply the newest commands, advance one period, publish the sensor frames."""
        w = self.world
        for command in self._commands.drain():  # oldest first: the newest per module wins
            if command.id in self._frames:
                w.command(command.id, command.current, command.brake, command.seq)
        if self._disturbance is not None:
            w.set_external_wrench(self._disturbance)
            self._disturbance = None
        w.step(1.0 / self.rig.rates.sim)
        self._seq += 1
        for module_id, pub in self._frames.items():
            r = w.read(module_id)
            pub.put(SensorFrame(id=module_id, seq=self._seq, t=w.t, load_cell=r.load_cell,
                                yaw=r.yaw, pitch=r.pitch, drum_angle=r.drum_angle,
                                drum_speed=r.drum_speed, current=r.current,
                                imu_accel=r.imu_accel, command_seq=r.command_seq))
        if self._seq % self._pose_every == 0:
            self._pose.put(SimPose(
                seq=self._seq, t=w.t, position=vec3(w.position), quaternion=quat4(w.quaternion()),
                velocity=vec3(w.velocity), angular_velocity=vec3(w.omega)))

    def run(self, duration: float | None = None) -> None:
        """Step in real time until ``stop_event`` is set or ``duration`` has passed."""
        period = 1.0 / self.rig.rates.sim
        start = time.monotonic()
        deadline = start
        while not self.stop_event.is_set():
            now = time.monotonic()
            if duration is not None and now - start >= duration:
                break
            if now - deadline > RESYNC_AFTER:
                self.stats.resyncs += 1
                deadline = now
            elif now - deadline > period:
                self.stats.late_steps += 1
            self.step()
            self.stats.steps += 1
            deadline += period
            delay = deadline - time.monotonic()
            if delay > 0:
                time.sleep(delay)


def run_sim(rig: Rig, listen: list[str], connect: list[str], config_file: str | None = None,
            duration: float | None = None, seed: int = 0) -> int:
    """Run the world process until SIGINT/SIGTERM or ``duration`` seconds."""
    from schemas.session import open_session

    bus = Bus(open_session(listen, connect, config_file=config_file))
    sim = SimProcess(rig, bus, seed)
    sim.start()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: sim.stop_event.set())
    log.info("sim of rig %s stepping at %.0f Hz", rig.name, rig.rates.sim)
    try:
        sim.run(duration)
    finally:
        bus.close()
    s = sim.stats
    log.info("sim stopped: %d steps, %d late, %d resyncs", s.steps, s.late_steps, s.resyncs)
    return 0
