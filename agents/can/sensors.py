"""The ``can-sensor`` backend: a module's sensors read from its sensor node on the CAN bus
(:mod:`schemas.can.sensor_node`; a real board, or the sim's emulated one).

The node's Sample paces the tension loop (``read`` blocks until the next one); a Drum of the
same Seq before it gives the drum (a module whose drum angle comes from its drive has none);
the IMU and the Status come at their own rates; a Time of the same Seq before it (the emulated
node's, on the sim's clock) gives the frame its time, else the frame is stamped with the
monotonic clock when it is read. A gap in the Seq is counted; a fault the
Status reports, or a Sample without a reading, is the module's sensor fault, named. Options:
``interface``, ``channel``, ``bitrate`` (as the drive's: they share the bus), ``sensor_node``
(its node id, default 32 + the module's place in the rig from 0), ``drum_counts`` (the drum
encoder's counts per turn, default 16384) and ``tension_scale`` (the node's tension times this:
-1 for a load cell wired the wrong way round).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import Any

import can

from agents.can.bus import Port, SharedBus, open_shared
from agents.hardware import Basic, Command, Frame, Options
from runtime.bridge import Bridge
from schemas.can import sensor_node, sensor_node_of
from schemas.can.sensor_node import Drum, Imu, Sample, Status, Time
from schemas.frames import tilt_from_gravity
from schemas.rig import ModuleSpec, Rig


class CanSensors(Basic):
    """The module's sensor node, read over its (shared) bus: no drive, nothing to arm."""

    name = "can-sensor"

    def __init__(self, rig: Rig, spec: ModuleSpec, bridge: Bridge,
                 options: Mapping[str, Any]) -> None:
        o = Options(spec, options)
        self.spec = spec
        self.interface = o.get("interface", str, "socketcan")
        self.channel = o.get("channel", str, "can0")
        self.bitrate = o.get("bitrate", int, 1_000_000)
        self.node_id = o.get("sensor_node", int, sensor_node_of(rig.module_ids, spec.id, options))
        if not 0 <= self.node_id <= sensor_node.MAX_NODE:
            raise ValueError(f"module {spec.id}: hardware option sensor_node must be 0-63, "
                             f"got {self.node_id}")
        self.drum_counts = o.get("drum_counts", int, 16384)
        self.tension_scale = o.get("tension_scale", float, 1.0)  # -1: a load cell reversed
        self.shared: SharedBus | None = None
        self.port: Port | None = None
        self.drum: Drum | None = None
        self.imu: Imu | None = None
        self.status: Status | None = None
        self.time: Time | None = None
        self._seq: int | None = None
        self.samples = 0
        self.gaps = 0  # Samples missing from the Seq
        self.garbage = 0
        self.drum_missed = 0  # Samples without their Drum, where the node has sent one

    def _claims(self, msg: can.Message) -> bool:
        return not msg.is_error_frame and not msg.is_extended_id and \
            msg.arbitration_id >> sensor_node.NODE_BITS == self.node_id

    def open(self) -> None:
        """Join the module's bus (opened by the first of its users in this process)."""
        self.shared = open_shared(self.interface, self.channel, self.bitrate)
        self.port = self.shared.port(self._claims)

    def read(self, timeout: float) -> Frame | None:
        """The next Sample (with this period's drum), or None after ``timeout`` s."""
        assert self.port is not None, "open() first"
        end = time.monotonic() + timeout
        for _ in range(64):
            msg = self.port.recv(max(end - time.monotonic(), 0.0))
            if msg is None:
                return None
            try:
                _, frame = sensor_node.decode(msg.arbitration_id, bytes(msg.data))
            except ValueError:
                self.garbage += 1
                continue
            if isinstance(frame, Sample):
                return self._sample(frame)
            if isinstance(frame, Drum):
                self.drum = frame
            elif isinstance(frame, Imu):
                self.imu = frame
            elif isinstance(frame, Time):
                self.time = frame
            else:
                self.status = frame
        return None

    def _sample(self, s: Sample) -> Frame:
        if self._seq is not None:
            self.gaps += (s.seq - self._seq - 1) % 256
        self._seq = s.seq
        self.samples += 1
        drum_angle = drum_speed = math.nan
        if self.drum is not None:
            if self.drum.seq == s.seq:
                drum_angle = self.drum.count * 2.0 * math.pi / self.drum_counts
                drum_speed = self.drum.speed
            else:
                self.drum_missed += 1
        fault = ""
        if self.status is not None and self.status.faults:
            fault = "sensor: the sensor node reports " + ", ".join(self.status.fault_names())
        tilt = tilt_from_gravity(self.imu.accel) if self.imu is not None else None
        t = self.time.t if self.time is not None and self.time.seq == s.seq else \
            time.monotonic()
        return Frame(self.tension_scale * s.tension, s.yaw, s.pitch, drum_angle, drum_speed,
                     math.nan, t, fault, tilt)

    def write(self, command: Command) -> None:
        """Nothing: a sensor node takes no command."""

    def counts(self) -> dict[str, float]:
        """Samples, gaps in their Seq, garbage and Samples without their Drum, and the bus's
        own counts (bits, frames, load)."""
        out = {"sensor_samples": float(self.samples), "sensor_gaps": float(self.gaps),
               "sensor_garbage": float(self.garbage),
               "sensor_drum_missed": float(self.drum_missed)}
        if self.imu is not None:
            out.update(imu_x=self.imu.accel[0], imu_y=self.imu.accel[1],
                       imu_z=self.imu.accel[2])
        if self.shared is not None:
            out.update(self.shared.stats())
        return out

    def close(self) -> None:
        """Leave the bus."""
        if self.port is not None:
            self.port.close()
            self.port = None
