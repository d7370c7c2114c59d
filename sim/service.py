"""``co3mandr sim``: the simulated world as a process.

The world thread (a :class:`~runtime.threads.Paced` loop at the rig's sim rate, 1 kHz)
owns the :class:`~sim.world.World`. Each step it takes the actuator commands that arrived on
the sim link (the modules' hardware bus: a UDP datagram a period each way per socket, with
one module's frame or command, or a module computer's modules' together, see
:mod:`agents.sim_hardware`), applies the newest external wrench from zenoh, advances one
period and sends every attached module its SensorFrame; at the pose rate it publishes the true
pose (SimPose) and, standing in for a motion-capture system, the MocapPose. On the sim's clock
(``--clock sim``) it is the rig's clock: after each step it waits for its modules' commands
and its coordinator's cycles (:mod:`sim.clock`), and it publishes a SimClock tick every QP
period of simulated time.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import select
import socket
import time
from collections import deque
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, assert_never

import can
import numpy as np

from runtime.bridge import Bridge, Publisher, open_bridge
from runtime.can_udp import (
    CAN_ERR_BUSOFF,
    CAN_ERR_PROT,
    CAN_ERR_RESTARTED,
    error_frame,
)
from runtime.lifecycle import Service
from runtime.security import Security
from runtime.session import endpoint, parse_endpoint
from runtime.threads import Paced
from schemas import keys
from schemas.can import mit, odrive
from schemas.errors import SchemaError
from schemas.frames import quat4, vec3
from schemas.link import (
    CAN_LATE_S,
    LOCKSTEP_WAIT,
    ActuatorCommand,
    CoordinatorCycle,
    FaultKind,
    SensorFrame,
    SimClock,
    SimDisturbance,
    SimFault,
    SimLink,
    SimPose,
    checked_clock,
)
from schemas.messages import MocapPose, OperatorReply
from schemas.odometry import ODOMETRY_RATE, BaseDrive
from schemas.rig import Rig
from sim.clock import Lockstep, RealtimeFactor
from sim.drives import BENCH, PLANTS, MitDrive, OdriveAxis, OdriveConfig, SensorNode, motor_of
from sim.world import World, hanging_rig

log = logging.getLogger("co3mandr.sim")
RESYNC_AFTER = 0.05
"""s behind real time: skip ahead instead of racing to catch up (a VM stall of up to ~0.12 s
would otherwise be followed by a burst of steps that no drive could follow)."""
MAX_DATAGRAM = 65536


class Link:
    """The sim's end of the simulated hardware bus: a non-blocking UDP socket."""

    def __init__(self, locator: str, bridge: Bridge, rig: Rig) -> None:
        host, port = parse_endpoint(locator)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((host, port))
        self._sock.setblocking(False)
        self.endpoint = endpoint(self._sock.getsockname()[1], host, "udp")
        self.peers: dict[str, tuple[str, int]] = {}
        self._bridge = bridge
        self._key = keys.sim_command(rig.name)
        self._ids = set(rig.module_ids)

    def receive(self) -> list[ActuatorCommand]:
        """Every command waiting on the socket, oldest first (a sender is attached to its
        module's frames by any of them; seq 0 only attaches, but seq 0 with a frame_seq is a
        lockstep answer alone: an emulated CAN module's, whose command went over its bus)."""
        out = []
        recv = self._sock.recvfrom
        for _ in range(1024):
            try:
                data, sender = recv(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # an ICMP error from a peer that went away: nothing to read
                continue
            try:
                commands = ActuatorCommand.decode_all(data)
            except SchemaError as exc:
                self._bridge.count_invalid(self._key, str(exc))
                continue
            for command in commands:
                if command.id not in self._ids:
                    self._bridge.count_invalid(self._key,
                                               f"no module {command.id!r} in the rig")
                    continue
                if command.seq == 0 and command.frame_seq > 0:
                    out.append(command)  # a lockstep answer alone: attaches nothing
                    continue
                self.peers[command.id] = sender
                if command.seq > 0:
                    out.append(command)
        return out

    def fileno(self) -> int:
        """The socket (for ``select``)."""
        return self._sock.fileno()

    def send(self, module_id: str, payload: bytes) -> None:
        """One module's frame to its attached agent (dropped if none, or if the buffer is
        full: the drive's own watchdog covers a lost frame)."""
        peer = self.peers.get(module_id)
        if peer is not None:
            with contextlib.suppress(OSError):
                self._sock.sendto(payload, peer)

    def send_frames(self, frame: Callable[[str], bytes]) -> None:
        """This period's frame of every attached module (``frame``: a module's datagram
        record), one datagram per peer: the modules of one module computer that attached
        from one socket get theirs together."""
        by_peer: dict[tuple[str, int], list[bytes]] = {}
        for module_id, peer in self.peers.items():
            by_peer.setdefault(peer, []).append(frame(module_id))
        sendto = self._sock.sendto
        for peer, records in by_peer.items():
            with contextlib.suppress(OSError):
                sendto(b"".join(records), peer)

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()


DRIVES = ("mit", "odrive")


CAN_FAULTS = frozenset({FaultKind.CAN_SILENT, FaultKind.CAN_LATE, FaultKind.CAN_FOREIGN,
                        FaultKind.CAN_GARBAGE, FaultKind.CAN_ERROR_FRAMES,
                        FaultKind.CAN_BUS_OFF, FaultKind.DRIVE_FAULT})
FOREIGN_NODE = 0x3E  # the node id of FaultKind.CAN_FOREIGN's stranger (no rig module's)


@dataclass
class EmulatedBus:
    """Emulated CAN drives and sensor nodes on one bus (``co3mandr-udp``): one module's, or a
    stack's that share a bus with a node id each; and the bus faults injected into it
    (``faults``: module id -> the ``can-*`` faults on, see :meth:`inject`; a silent or late
    drive is the drive's alone, its sensor node goes on)."""

    devices: dict[str, MitDrive | OdriveAxis]  # module id -> its drive
    bus: Any  # runtime.can_udp.UdpCanBus
    nodes: dict[str, SensorNode] = field(default_factory=dict)  # module id -> its sensor node
    faults: dict[str, set[FaultKind]] = field(default_factory=dict)
    late: deque[tuple[float, can.Message]] = field(default_factory=deque)
    _out: list[can.Message] = field(default_factory=list)  # this step's frames, in order

    def watchdog(self, module_id: str) -> float:
        """A drive's command timeout, s."""
        dev = self.devices[module_id]
        return dev.timeout if isinstance(dev, MitDrive) else dev.config.watchdog_timeout

    def has(self, module_id: str, kind: FaultKind) -> bool:
        """Whether ``kind`` is on for ``module_id``."""
        return kind in self.faults.get(module_id, ())

    def inject(self, module_id: str, kind: FaultKind, on: bool) -> None:
        """Turn a bus fault of one module's drive on or off. ``can-bus-off`` is the whole
        bus's (every node on it; announced with SocketCAN's bus-off and restarted error
        frames); ``drive-fault`` off clears the drive's error, as odrivetool would."""
        dev = self.devices[module_id]
        active = self.faults.setdefault(module_id, set())
        if on:
            active.add(kind)
        else:
            active.discard(kind)
        if kind is FaultKind.CAN_BUS_OFF:
            self.bus.send(error_frame(CAN_ERR_BUSOFF if on else CAN_ERR_RESTARTED))
        elif kind is FaultKind.DRIVE_FAULT:
            if isinstance(dev, OdriveAxis):
                if on:
                    dev.inject(odrive.DRIVE_FAULT[dev.config.firmware])
                else:
                    dev.errors = 0
            else:
                dev.faulted = on

    def _bus_off(self) -> bool:
        return any(FaultKind.CAN_BUS_OFF in f for f in self.faults.values())

    def _put(self, module_id: str, msg: can.Message, now: float) -> None:
        if self.has(module_id, FaultKind.CAN_LATE):
            self.late.append((now + CAN_LATE_S, msg))
        else:
            self._out.append(msg)

    def _noise(self, module_id: str, dev: MitDrive | OdriveAxis) -> None:
        """This period's frames of the module's noise faults (a stranger, garbage, errors)."""
        f = self.faults.get(module_id, ())
        out = self._out
        if FaultKind.CAN_FOREIGN in f:
            if isinstance(dev, MitDrive):
                data, _ = mit.pack_reply(mit.MitReply(FOREIGN_NODE, 1.0, 1.0, 1.0), dev.ranges)
                out.append(can.Message(arbitration_id=0, data=data, is_extended_id=False))
            else:
                i, data = odrive.encode(FOREIGN_NODE, odrive.Command.GET_ENCODER_ESTIMATES,
                                        dev.config.firmware,
                                        Pos_Estimate=1.0, Vel_Estimate=1.0)
                out.append(can.Message(arbitration_id=i, data=data, is_extended_id=False))
        if FaultKind.CAN_GARBAGE in f:  # too short for any reply of its protocol
            i = 0 if isinstance(dev, MitDrive) else odrive.frame_id(dev.node_id,
                                                    odrive.Command.GET_ENCODER_ESTIMATES)
            out.append(can.Message(arbitration_id=i, data=b"\x5a\xa5", is_extended_id=False))
        if FaultKind.CAN_ERROR_FRAMES in f:
            out.append(error_frame(CAN_ERR_PROT))

    def step(self, world: World, now: float) -> None:
        """Every drive takes the frames that came and answers its own; each commands its
        module's motor in the world; each sensor node samples. ``now``: the world's time. A
        bus that is off carries nothing; a silent drive hears and says nothing. The step's
        frames go on the bus together (one datagram)."""
        bus = self.bus
        self._out = out = []
        off = self._bus_off()
        for _ in range(256):
            msg = bus.recv(0.0)
            if msg is None:
                break
            if off:
                continue
            for module_id, dev in self.devices.items():
                if not self.has(module_id, FaultKind.CAN_SILENT):
                    for reply in dev.handle(msg, now):
                        self._put(module_id, reply, now)
        while self.late and self.late[0][0] <= now:
            out.append(self.late.popleft()[1])
        for module_id, dev in self.devices.items():
            r = world.read(module_id)
            spec = world.rig.module(module_id)
            timeouts = dev.stats.timeouts
            out_cmd = dev.output(motor_of(spec.drive, r.drum_angle, r.drum_speed, r.current),
                                 now)
            if dev.stats.timeouts > timeouts:
                log.warning("module %s: its drive's watchdog expired (no command for %.0f ms): "
                            "the drum is held", module_id, self.watchdog(module_id) * 1000)
            world.command(module_id, out_cmd.current, out_cmd.brake)
            if off:
                continue
            node = self.nodes.get(module_id)
            if node is not None:
                out += node.frames(r.load_cell, r.yaw, r.pitch, r.drum_angle, r.drum_speed,
                                   r.imu_accel, now)
            if self.has(module_id, FaultKind.CAN_SILENT):
                continue
            if isinstance(dev, OdriveAxis):
                for frame in dev.cyclic(now):
                    self._put(module_id, frame, now)
            self._noise(module_id, dev)
        if off:
            return
        send_all = getattr(bus, "send_all", None)  # a co3mandr-udp bus: in one datagram
        if send_all is not None:
            send_all(out)
        else:
            for msg in out:
                bus.send(msg)


def emulated_drive(rig: Rig, module_id: str, protocol: str) -> MitDrive | OdriveAxis:
    """A module's drive emulator, with the node id, model and firmware of its rig file's
    hardware options (node id default: its place in the rig, from 1)."""
    from schemas.can import node_id_of
    from schemas.can.mit import ranges_of

    spec = rig.module(module_id)
    options = spec.hardware_options
    node = int(node_id_of(rig.module_ids, module_id, options))
    if protocol == "mit":
        model = mit.DRIVE_MODELS.get(str(options.get("model", "ak80-9")))
        return MitDrive(node, ranges_of(options), spec.drive,
                        reply_bytes=model.reply_bytes if model else 6,
                        master_id=int(options.get("master_id", 0)))
    if protocol == "odrive":
        return OdriveAxis(node, spec.drive, OdriveConfig(
            firmware=str(options.get("firmware", "0.6"))))
    raise ValueError(f"unknown drive protocol {protocol!r}; use {', '.join(DRIVES)}")


def emulated_node(rig: Rig, module_id: str, timed: bool = False) -> SensorNode:
    """A module's sensor-node emulator, with the node id and drum source of its rig file's
    hardware options (node id default: 32 + its place in the rig, from 0); ``timed``: it
    sends the world's time (on the sim's clock)."""
    from schemas.can import sensor_node_of

    spec = rig.module(module_id)
    options = spec.hardware_options
    return SensorNode(int(sensor_node_of(rig.module_ids, module_id, options)),
                      rig.sim.drum_encoder_counts, drum=options.get("drum", "sensor") == "sensor",
                      rate=round(rig.rates.sim), timed=timed)


def emulated_buses(rig: Rig, drives: Sequence[tuple[str, str, str]],
                   plants: Sequence[tuple[str, str]] = (), timed: bool = False
                   ) -> list[EmulatedBus]:
    """The buses of ``drives`` (module, protocol, channel), each module's drive with its
    sensor node: modules on one channel share it. ``plants``: (module, fault of
    :data:`sim.drives.PLANTS`) planted in its emulation; ``timed``: the sensor nodes send the
    world's time (on the sim's clock)."""
    from runtime.can_udp import UdpCanBus

    by_channel: dict[str, dict[str, MitDrive | OdriveAxis]] = {}
    for module_id, protocol, channel in drives:
        by_channel.setdefault(channel, {})[module_id] = emulated_drive(rig, module_id, protocol)
    buses = [EmulatedBus(devices, UdpCanBus(f"listen:{channel}"),
                         {m: emulated_node(rig, m, timed) for m in devices})
             for channel, devices in by_channel.items()]
    for module_id, fault in plants:
        bus = next((b for b in buses if module_id in b.devices), None)
        if bus is None or fault not in PLANTS:
            raise ValueError(f"cannot plant {fault!r} in {module_id!r}: it needs an emulated "
                             f"drive (--drive) and one of {', '.join(PLANTS)}")
        dev = bus.devices[module_id]
        if fault in BENCH:  # the world's (run_sim sets it up)
            continue
        if fault == "reversed-motor":
            dev.reversed = True
        elif fault == "load-cell-sign":
            bus.nodes[module_id].tension_sign = -1.0
        elif fault == "drive-error":
            if isinstance(dev, MitDrive):
                dev.error = 2  # an AK drive's "over current"
            else:
                dev.inject(odrive.DRIVE_FAULT[dev.config.firmware])
        elif isinstance(dev, MitDrive):
            dev.timeout = math.inf
        else:
            dev.config.enable_watchdog = False
    return buses


class SimProcess(Service):
    """The world, its stepping thread, its link, its emulated drives and its zenoh traffic."""

    name = "sim"

    def __init__(self, rig: Rig, bridge: Bridge, seed: int = 0,
                 link: str = "udp/127.0.0.1:0",
                 buses: Sequence[EmulatedBus] = (), clock: str = "wall") -> None:
        super().__init__(bridge)
        checked_clock(clock)
        self.rig = rig
        self.lockstep = clock == "sim"
        self.waits = Lockstep()  # who a lockstep step waits for
        self.realtime = RealtimeFactor()
        self._pending: list[ActuatorCommand] = []
        self._tick_every = max(1, round(rig.rates.sim / rig.rates.qp)) if self.lockstep \
            else max(1, round(rig.rates.sim / 10.0))
        # the lockstep ticks' times: the last one awaited, and the newest with its step
        self._tick: float | None = None
        self._newest_tick: tuple[int, float] | None = None
        self.world = World(rig, seed=seed)
        self.commands = 0  # applied from the link
        self.link = Link(link, bridge, rig)
        self.buses = list(buses)
        self._driven = {m for b in self.buses for m in b.devices}
        self.pacer = Paced(1.0 / rig.rates.sim, self._step, RESYNC_AFTER)
        self._pose_every = max(1, round(rig.rates.sim / rig.rates.pose))
        self._odometry_every = max(1, round(rig.rates.sim / ODOMETRY_RATE))
        self._odometry: dict[str, Publisher] = {}
        self._base_faults: dict[str, str] = {}
        self._seq = 0

    def start(self) -> None:
        """Answer the link query, take disturbances, get the pose publishers ready."""
        rig = self.rig.name
        self.bridge.answer(keys.sim_link(rig), SimLink(endpoint=self.link.endpoint).encode())
        self._disturbances = self.bridge.inbox(keys.sim_disturbance(rig), SimDisturbance, 16)
        self._faults = self.bridge.inbox(keys.sim_fault(rig), SimFault, 16)
        self._pose = self.bridge.publisher(keys.sim_pose(rig))
        self._mocap = self.bridge.publisher(keys.mocap_pose(rig))
        self._clock = self.bridge.publisher(keys.sim_clock(rig))
        self._stats = self.bridge.queries(keys.sim_stats(rig))
        self._cycles = self.bridge.waking_inbox(keys.coordinator_cycle(rig), CoordinatorCycle,
                                                256)
        self._drives = self.bridge.inbox(keys.sim_drive(rig), BaseDrive, 64)
        # the coordinator's orders to the bases a crew carries: the sim's crew reads them, as
        # a crew reads the operator's screen
        self._crews = [self.bridge.inbox(keys.module_drive(rig, self.world.ids[i]), BaseDrive, 16)
                       for i, base in self.world.mobile.items() if base.crew is not None]
        self._odometry = {self.world.ids[i]: self.bridge.publisher(
            keys.sim_odometry(rig, self.world.ids[i])) for i in self.world.mobile}
        log.info("sim of rig %s stepping at %.0f Hz on the %s clock, link %s", rig,
                 self.rig.rates.sim, "sim's own" if self.lockstep else "wall",
                 self.link.endpoint)

    def tasks(self) -> dict[str, Awaitable[object]]:
        """The world, on its own thread."""
        return {"world": self.thread(self._run, "world")}

    def halt(self) -> None:
        """End the world thread."""
        self.pacer.stop()

    def _run(self) -> None:
        try:
            self.pacer.run()
        finally:
            self.link.close()
            for bus in self.buses:
                bus.bus.shutdown()

    def _step(self, _now: float) -> None:
        self.step()
        if self.lockstep:
            self.wait_for_answers()
        if self._seq % 50 == 0:
            self._stats.drain(self._answer_stats)

    def _take_commands(self) -> None:
        commands = self.link.receive()
        self._pending += commands
        if self.lockstep:
            for command in commands:
                self.waits.on_command(command.id, command.frame_seq)
            for cycle in self._cycles.drain():
                self.waits.on_cycle(cycle.epoch, cycle.t)

    def wait_for_answers(self) -> None:
        """On the sim clock: block until every module that follows the clock has answered
        this step's frame and every coordinator the tick before this step, or
        ``LOCKSTEP_WAIT`` s have passed (then step without the silent ones, logged)."""
        newest = self._newest_tick
        if newest is not None and newest[0] < self._seq:
            # a step of slack: the coordinator cycles for a tick while the world and its
            # modules take the next step (its setpoints then reach the loops a frame later,
            # as on the wall clock; without it the paper rig ran here at 0.42 of real time,
            # with it at 0.50)
            self._tick = newest[1]
        deadline = time.monotonic() + LOCKSTEP_WAIT
        waitables = [self.link.fileno(), self._cycles.fileno()]
        while True:
            self._take_commands()
            missing = self.waits.missing(self._seq, self._tick)
            if not missing:
                return
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                log.warning("sim clock: no answer from %s within %.0f ms: stepping without "
                            "until it answers", ", ".join(missing), LOCKSTEP_WAIT * 1e3)
                self.waits.drop(missing)
                return
            select.select(waitables, [], [], remaining)

    def _answer_stats(self, _key: str, _payload: bytes) -> bytes:
        p = self.pacer
        return OperatorReply(ok=True, data={
            "steps": float(p.steps), "t": self.world.t, "late": float(p.late),
            "resyncs": float(p.resyncs), "realtime_factor": self.realtime.value,
            "lockstep": self.lockstep, "stepped_without": float(self.waits.dropped),
            "invalid": float(self.bridge.invalid),
            "bases": [list(b.base) for b in self.world.base_poses]}).encode()  # the truth

    def _inject_world(self, fault: SimFault) -> None:
        """A fault into the world itself; every kind that is not a CAN bus's has its case
        (a new kind without one fails the type check, not a rig in silence)."""
        w, kind = self.world, fault.fault
        match kind:
            case FaultKind.CUT_CABLE:
                if fault.on:
                    w.cut_cable(fault.module)
            case FaultKind.DROP_SENSOR:
                w.drop_sensor(fault.module, fault.on)
            case FaultKind.STICK_MOTOR:
                w.stick_motor(fault.module, fault.on)
            case FaultKind.FREEZE_SENSORS:
                w.freeze_sensors(fault.module, fault.on)
            case FaultKind.STICK_LOAD_CELL:
                w.stick_load_cell(fault.module, fault.on)
            case FaultKind.DRIFT_LOAD_CELL:
                w.drift_load_cell(fault.module, fault.rate if fault.on else 0.0)
            case FaultKind.ANCHOR_SHIFT:
                if fault.on:
                    w.shift_base(fault.module, fault.offset, fault.tilt,  # type: ignore[arg-type]
                                 fault.over)
            case (FaultKind.CAN_SILENT | FaultKind.CAN_LATE | FaultKind.CAN_FOREIGN
                  | FaultKind.CAN_GARBAGE | FaultKind.CAN_ERROR_FRAMES | FaultKind.CAN_BUS_OFF
                  | FaultKind.DRIVE_FAULT):
                raise KeyError(f"a {kind} fault is its module's emulated CAN bus's, not the "
                               "world's")
            case _:
                assert_never(kind)

    def inject(self, fault: SimFault) -> None:
        """Apply an injected fault to the world (an unknown module is counted and logged)."""
        try:
            if fault.fault in CAN_FAULTS:
                bus = next((b for b in self.buses if fault.module in b.devices), None)
                if bus is None:
                    raise KeyError(f"module {fault.module!r} has no emulated CAN drive "
                                   f"(a {fault.fault} fault needs one)")
                bus.inject(fault.module, fault.fault, fault.on)
            else:
                self._inject_world(fault)
        except KeyError as exc:
            self.bridge.count_invalid(keys.sim_fault(self.rig.name), str(exc.args[0]))
            return
        log.warning("injected fault: %s %s %s", fault.fault, fault.module,
                    "on" if fault.on else "off")

    def drive_base(self, order: BaseDrive) -> None:
        """A module's vehicle's order to its simulated base: drive to its site (from where it
        stands, a drive under way given up) or stop; one it cannot follow is its
        odometry's fault until the next."""
        module = order.id
        try:
            self.world.take_order(order)
            self._base_faults.pop(module, None)
        except (KeyError, ValueError) as exc:
            self._base_faults[module] = str(exc.args[0])

    def _drive_bases(self) -> None:
        """The vehicles' orders in, the bases' odometry out (at the vehicles' rate)."""
        for key, order in self._drives.drain_keyed():
            if not key.endswith(f"/{order.id}/drive"):
                self.bridge.count_invalid(key, f"an order for module {order.id!r} on "
                                               "another's key")
                continue
            self.drive_base(order)
        for crew in self._crews:
            for order in crew.drain():
                self.drive_base(order)
        if self._seq % self._odometry_every == 0:
            for module, publisher in self._odometry.items():
                publisher.put(dataclasses.replace(self.world.odometry(module),
                                                  seq=self._seq,
                                                  fault=self._base_faults.get(module, ""),
                                                  stamp=time.time()))

    def step(self) -> None:
        """Apply the newest commands, advance one period, send the sensor frames."""
        w = self.world
        self._take_commands()
        commands, self._pending = self._pending, []
        for command in commands:  # oldest first: the newest per module wins
            if command.seq > 0 and command.id not in self._driven:  # a CAN drive commands
                # its motor itself
                w.command(command.id, command.current, command.brake, command.seq)
                self.commands += 1
        for bus in self.buses:  # the drives live in the world: on its clock, which a stall of
            bus.step(w, w.t)  # this process stops too (a drive's watchdog then sees no gap)
        for fault in self._faults.drain():
            self.inject(fault)
        if self._odometry:
            self._drive_bases()
        disturbance = self._disturbances.newest()
        if disturbance is not None:
            w.set_external_wrench(np.asarray(disturbance.wrench, dtype=float))
        w.step(1.0 / self.rig.rates.sim)
        self._seq += 1
        pack, read, t, seq = SensorFrame.pack, w.read, w.t, self._seq

        def frame(module_id: str) -> bytes:
            r = read(module_id)
            return pack(module_id, seq, t, r.load_cell, r.yaw, r.pitch, r.drum_angle,
                        r.drum_speed, r.current, r.imu_accel, r.command_seq)

        self.link.send_frames(frame)
        if self._seq % self._tick_every == 0:
            wall = time.time()
            self._clock.put(SimClock(seq=self._seq, t=t,
                                     realtime_factor=self.realtime.update(wall, t),
                                     lockstep=self.lockstep, stamp=wall))
            if self.lockstep:
                self._newest_tick = (self._seq, t)
        if self._seq % self._pose_every == 0:
            position, quaternion = vec3(w.position), quat4(w.quaternion())
            velocity, omega = vec3(w.velocity), vec3(w.omega)
            self._pose.put(SimPose(seq=self._seq, t=w.t, position=position,
                                   quaternion=quaternion, velocity=velocity,
                                   angular_velocity=omega,
                                   tensions=tuple(w.tensions.tolist())))
            self._mocap.put(MocapPose(seq=self._seq, position=position, quaternion=quaternion,
                                      velocity=velocity, angular_velocity=omega,
                                      stamp=time.time()))


async def run_sim(rig: Rig, listen: list[str], connect: list[str], config_file: str | None = None,
                  duration: float | None = None, seed: int = 0,
                  link: str = "udp/127.0.0.1:0",
                  drives: Sequence[tuple[str, str, str]] = (),
                  security: Security | None = None, clock: str = "wall",
                  plants: Sequence[tuple[str, str]] = ()) -> int:
    """Run the world process until SIGINT/SIGTERM or ``duration`` seconds; ``drives``:
    (module, protocol, channel) of each emulated CAN drive; ``security``: a secured rig's TLS
    and access control; ``clock``: ``sim`` to be the rig's clock, in lockstep)."""
    from runtime.lifecycle import serve


    buses = emulated_buses(rig, drives, plants, timed=clock == "sim")
    hanging = [m for m, fault in plants if fault == "hanging-mass"]
    if len(hanging) > 1:
        raise ValueError(f"one module at a time can hold the hanging mass, not "
                         f"{', '.join(hanging)}")
    world_rig = hanging_rig(rig, hanging[0], rig.payload.mass) if hanging else rig
    bridge = open_bridge(listen, connect, config_file=config_file, security=security)
    sim = SimProcess(world_rig, bridge, seed, link, buses, clock)
    for module_id, fault in plants:  # the bench's states
        if fault == "slack-cable":
            sim.world.cut_cable(module_id)
        elif fault == "tied-cable":
            sim.world.fix_payload(sim.world.position)
    for module_id in rig.module_ids if hanging else ():
        if module_id != hanging[0]:
            sim.world.cut_cable(module_id)
    if hanging:
        sim.world.hang_still(hanging[0])
    for b in buses:
        for module_id, dev in b.devices.items():
            log.info("module %s: emulated %s drive, node %d, on %s", module_id,
                     type(dev).__name__, dev.node_id, b.bus.endpoint)
    await serve(sim, duration)
    p = sim.pacer
    log.info("sim stopped: %d steps (%.1f s simulated), %d late, %d resyncs, real-time "
             "factor %.2f", p.steps, sim.world.t, p.late, p.resyncs, sim.realtime.value)
    return 0
