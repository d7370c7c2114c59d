"""Hardware backends that run a module over CAN: ``mit-can`` and ``odrive-can`` (any python-can
interface), and ``mit-can-emulated`` and ``odrive-can-emulated`` (the same code to the sim's
emulated drive and sensor node, over the ``co3mandr-udp`` bus: the emulated rig is the code a
real module runs, end to end).

The drive is driven over CAN; the sensors (load cell, cable-direction encoders, drum encoder,
IMU) are read from the ``sensors`` backend, by default ``can-sensor``: the module's sensor node
on the same bus, or on one of its own (``sensor_interface``, ``sensor_channel``,
``sensor_bitrate``: e.g. python-can's ``serial`` interface on a USB CDC port, for a board
without a CAN controller); ``sim``: the simulated world's frames, for a real drive beside a
simulated winch. The drum angle and speed come from the sensor node (``drum = "sensor"``,
default) or from the drive's own encoder (``drum = "drive"``: the motor's angle over the belt
ratio, from ``drum_zero``, the motor's angle in rad where no cable is paid out). The modules of
one process on one channel share its bus (:mod:`agents.can.bus`); the drive is armed on a
thread of its own (its exchanges wait for replies), and the tension loop gets no frame until it
is.

Options (rig file ``hardware_options`` or ``--hardware-option``): ``interface`` (python-can
interface, e.g. ``socketcan``, ``pcan``; emulated: ``co3mandr-udp``), ``channel`` (``can0``;
emulated: ``udp/127.0.0.1:PORT``), ``bitrate``, ``fd`` and ``data_bitrate`` (a CAN FD
controller's, passed to python-can), ``node_id``, ``sensors``, ``sensor_node``, ``drum``,
``drum_zero``, ``motor_direction`` (-1: a motor wired the other way round), for MIT ``model``
(a drive model of :data:`schemas.can.mit.DRIVE_MODELS`; ``p_max``, ``v_max``, ``kp_max``,
``kd_max``, ``t_max`` override its ranges; ``master_id``, the id its replies come on, default
0), for ODrive ``firmware`` ("0.5" or "0.6"; 0.5 cannot report its watchdog: give
``watchdog_timeout``, s, as odrivetool set it; 0.6: ``endpoints_file``, the firmware's
flat_endpoints.json, or ``endpoints``, a table of the SDO ids, for the watchdog's and the
cyclic rates' settings), and ``silent_after`` (commands without a reply
before the drive is taken for dead, default 50: 50 ms at 1 kHz).

On the sim's clock (``--clock sim``, the emulated backends only) the agent sets ``lockstep``:
the emulated sensor node then stamps each Sample with the world's time (its Time frame), and
after each period's command the backend answers the sim's step over the sim link (``link``),
as the ``sim`` backend's commands do, so that the world waits for the module's loop.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import socket
import threading
import time
from collections.abc import Mapping
from typing import Any

import can

from agents.can.bus import Port, SharedBus, open_shared
from agents.can.drivers import (
    SILENT_AFTER,
    DriveError,
    Driver,
    MitDriver,
    OdriveDriver,
    load_endpoints,
)
from agents.hardware import Command, Frame, Health, Options
from runtime.bridge import Bridge
from runtime.session import parse_endpoint
from schemas.can import mit, node_id_of, odrive
from schemas.link import ActuatorCommand
from schemas.rig import ModuleSpec, Rig

RETRY = 1.0  # s between two attempts to arm a drive that refused


class CanHardware:
    """A module whose motor is a CAN drive (``protocol`` "mit" or "odrive")."""

    def __init__(self, rig: Rig, spec: ModuleSpec, bridge: Bridge, options: Mapping[str, Any],
                 protocol: str, emulated: bool = False) -> None:
        from agents.hardware import create

        o = Options(spec, options)
        self.name = f"{protocol}-can" + ("-emulated" if emulated else "")
        self.spec = spec
        self.protocol = protocol
        self.interface = o.get("interface", str, "co3mandr-udp" if emulated else "socketcan")
        self.channel = o.get("channel", str, "can0")
        self.bitrate = o.get("bitrate", int, 1_000_000)
        self.fd = o.get("fd", bool, False)
        self.data_bitrate = o.get("data_bitrate", int, 0)
        self.node_id = o.get("node_id", int, node_id_of(rig.module_ids, spec.id, options))
        self.silent_after = o.get("silent_after", int, SILENT_AFTER)
        self.master_id = o.get("master_id", int, 0)
        self.firmware = o.choice("firmware", ("0.5", "0.6"), "0.6")
        self.watchdog_timeout = o.get("watchdog_timeout", float, math.nan)
        self.drum = o.choice("drum", ("sensor", "drive"), "sensor")
        self.drum_zero = o.get("drum_zero", float, 0.0)
        table = options.get("endpoints")
        path = options.get("endpoints_file")
        try:
            self.endpoints = load_endpoints(table if isinstance(table, Mapping) else None,
                                            None if path is None else str(path))
        except ValueError as exc:
            raise ValueError(f"module {spec.id}: {exc}") from None
        self.direction = o.get("motor_direction", int, 1)  # -1: the motor is wired reversed
        if self.direction not in (1, -1):
            raise ValueError(f"module {spec.id}: hardware option motor_direction must be 1 or "
                             f"-1, got {self.direction}")
        try:
            self.ranges = mit.ranges_of(options)
        except ValueError as exc:
            raise ValueError(f"module {spec.id}: {exc}") from None
        sensors = o.get("sensors", str, "can-sensor")  # any backend of the registry
        shared = ("channel", "bitrate", "sensor_node", "drum_counts", "tension_scale", "link")
        sensor_options = {k: v for k, v in options.items() if k in shared} | \
            {"interface": self.interface}
        for name in ("interface", "channel", "bitrate"):  # a sensor node on a port of its own
            if f"sensor_{name}" in options:
                sensor_options[name] = options[f"sensor_{name}"]
        self.sensors = create(sensors, rig, spec, bridge, sensor_options)
        self.shared: SharedBus | None = None
        self.port: Port | None = None
        self.driver: Driver | None = None
        self.problem = ""  # why the drive is not armed ("" once it is)
        self._may_arm = False  # arm() was called: the drive is armed once the bus is up
        self._armed = threading.Event()
        self._arming: threading.Thread | None = None
        self._closing = threading.Event()
        self._turns = 0  # the MIT position's wraps (its 16 bits span 2 p_max)
        self._last_position: float | None = None
        self._last: Frame | None = None  # the newest frame read
        self._rate = rig.rates.sim
        self._sim_link: tuple[str, int] | None = None  # where lockstep answers go
        if o.get("lockstep", bool, False):
            if not emulated:
                raise ValueError(f"module {spec.id}: lockstep (the sim's clock) is for the "
                                 f"emulated drives only, not {self.name}")
            self._sim_link = parse_endpoint(o.get("link", str, ""))
        self._answers: socket.socket | None = None
        self._frame_seq = 0  # the sim's step whose frames the newest Sample came in

    def open(self) -> None:
        """Join the bus (opened by its first user in this process) and open the sensors; the
        drive is armed, on a thread of its own, once the first sensor frame says the bus is
        up."""
        kwargs: dict[str, Any] = {"fd": True, "data_bitrate": self.data_bitrate} if self.fd \
            else {}
        self.shared = open_shared(self.interface, self.channel, self.bitrate, **kwargs)
        self.port = self.shared.port(self._claims, strays=True)
        self.sensors.open()
        if self._sim_link is not None:
            self._answers = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        drive = self.spec.drive
        self.driver = (MitDriver(self.port, self.node_id, drive, self.ranges,  # type: ignore[arg-type]
                                 self.silent_after, self.master_id) if self.protocol == "mit" else
                       OdriveDriver(self.port, self.node_id, drive,  # type: ignore[arg-type]
                                    self.firmware, endpoints=self.endpoints,
                                    silent_after=self.silent_after,
                                    encoder_rate_ms=1 if self.drum == "drive" else 10,
                                    watchdog_timeout=None if math.isnan(self.watchdog_timeout)
                                    else self.watchdog_timeout))

    @property
    def lockstep(self) -> bool:
        """Whether it answers the sim's steps (an emulated drive on the sim's clock)."""
        return self._sim_link is not None

    def _claims(self, msg: can.Message) -> bool:
        """The drive's own replies: an MIT drive's on its master id with its node id first,
        an ODrive's with its node id in theirs (the rest of the bus's frames it sees only
        when nobody claims them)."""
        if msg.is_error_frame or msg.is_extended_id:
            return False
        if self.protocol == "mit":
            return msg.arbitration_id == self.master_id and len(msg.data) in \
                mit.REPLY_LENGTHS and msg.data[0] == self.node_id
        return odrive.split_id(msg.arbitration_id)[0] == self.node_id

    def arm(self) -> None:
        """Let the drive be armed: on a thread of its own, once the first sensor frame says
        the bus is up (:meth:`health` says when, or why not)."""
        self._may_arm = True

    def health(self) -> Health:
        """Whether the drive is armed, and why not (its refusal, a bus gone bus-off)."""
        problem = self.problem or self._bus_off()
        return Health(self._armed.is_set(), problem,
                      f"{self.protocol} node {self.node_id} on {self.channel} "
                      f"({self.interface})")

    def _bus_off(self) -> str:
        """Why the bus hears nothing, when its controller has gone bus-off ("" else)."""
        if self.shared is not None and self.shared.off():
            return f"bus: {self.channel} is bus-off"
        return ""

    def disarm(self) -> None:
        """Stop the drive (its brake holds) and arm it no more until :meth:`arm`."""
        self._may_arm = False
        if self.driver is not None and self._armed.is_set():
            self.driver.stop()
        self._armed.clear()

    def _arm(self) -> None:
        """Arm the drive, again every ``RETRY`` s while it refuses (saying why in
        ``problem``, which the loop's frames carry as a fault)."""
        assert self.driver is not None
        while not self._closing.is_set():
            try:
                self.driver.start(time.monotonic())
                self.problem = ""
                self._armed.set()
                return
            except DriveError as exc:
                self.problem = str(exc)
            self._closing.wait(RETRY)

    def read(self, timeout: float) -> Frame | None:
        """The sensors' next frame, with the drive's current (and drum, where it gives it) and
        any drive fault; None until the drive is armed or has refused."""
        frame = self.sensors.read(timeout)
        if frame is not None and self._sim_link is not None:
            # the node reads the world before the sim's step that sends its frames
            self._frame_seq = round(frame.t * self._rate) + 1
        if frame is None:
            if self._last is not None and (off := self._bus_off()):
                # a controller gone bus-off hears nothing: say why, at once
                return dataclasses.replace(self._last, fault=off)
            return None
        assert self.driver is not None, "open() first"
        if not self._armed.is_set():
            if not self._may_arm:
                return None  # not to be armed yet (arm())
            if self._arming is None or not self._arming.is_alive():
                self._arming = threading.Thread(target=self._arm, name=f"arm-{self.spec.id}",
                                                daemon=True)
                self._arming.start()
            if not self.problem:
                return None  # still arming: the loop has not started
            return dataclasses.replace(frame, current=0.0 if math.isnan(frame.current)
                                       else frame.current, fault=self.problem)
        self.driver.receive(time.monotonic())
        s = self.driver.state
        drum_angle, drum_speed = frame.drum_angle, frame.drum_speed
        d = self.direction
        if self.drum == "drive":
            ratio = self.spec.drive.belt_ratio
            drum_angle = (d * self._motor_angle(s.position) - self.drum_zero) / ratio
            drum_speed = d * s.velocity / ratio
        self._last = Frame(frame.load_cell, frame.yaw, frame.pitch, drum_angle, drum_speed,
                           d * s.current, frame.t, frame.fault or s.fault, frame.tilt)
        return self._last

    def _motor_angle(self, position: float) -> float:
        """The motor's angle, continuous: an MIT drive's position wraps every 2 p_max."""
        if self.protocol != "mit":
            return position
        span = 2.0 * self.ranges.p_max
        if self._last_position is not None:
            jump = position - self._last_position
            if jump > span / 2:
                self._turns -= 1
            elif jump < -span / 2:
                self._turns += 1
        self._last_position = position
        return position + self._turns * span

    def write(self, command: Command) -> None:
        """The loop's command to the drive (nothing while it is not armed: it holds)."""
        if self.driver is not None and self._armed.is_set():
            self.driver.command(self.direction * command.current, command.brake,
                                time.monotonic())
        if self._answers is not None and self._frame_seq > 0:
            answer = ActuatorCommand(id=self.spec.id, seq=0, current=0.0,
                                     frame_seq=self._frame_seq)
            with contextlib.suppress(OSError):  # a sim that is gone: nothing waits
                self._answers.sendto(answer.encode(), self._sim_link)  # type: ignore[arg-type]

    def counts(self) -> dict[str, float]:
        """The driver's counts on its bus (``can_sent``, ``can_replies``, ``can_others``,
        ``can_garbage``, ``can_error_frames``, ``can_clamped``), the bus's (bits, frames,
        load), the sensors' and the drive's temperature and bus voltage where it reports
        them, for the stats query."""
        out: dict[str, float] = {}
        counts = getattr(self.sensors, "counts", None)
        if counts is not None:
            out.update(counts())
        if self.driver is not None:
            s = self.driver.state
            out.update({f"can_{k}": float(v) for k, v in dataclasses.asdict(s.counts).items()})
            for name in ("temperature", "bus_voltage"):
                if not math.isnan(getattr(s, name)):
                    out[f"drive_{name}"] = getattr(s, name)
        if self.shared is not None:
            out.update(self.shared.stats())
        return out

    def close(self) -> None:
        """Disarm the drive (its brake holds), leave the bus and close the sensors."""
        self._closing.set()
        if self._arming is not None:
            self._arming.join(timeout=5.0)
        self.disarm()
        if self.port is not None:
            self.port.close()
            self.port = None
        if self._answers is not None:
            self._answers.close()
            self._answers = None
        self.sensors.close()


def mit_can(rig: Rig, spec: ModuleSpec, bridge: Bridge, options: Mapping[str, Any]
            ) -> CanHardware:
    """``mit-can``: an MIT-protocol drive on a CAN bus."""
    return CanHardware(rig, spec, bridge, options, "mit")


def odrive_can(rig: Rig, spec: ModuleSpec, bridge: Bridge, options: Mapping[str, Any]
               ) -> CanHardware:
    """``odrive-can``: an ODrive axis on a CAN bus."""
    return CanHardware(rig, spec, bridge, options, "odrive")


def mit_can_emulated(rig: Rig, spec: ModuleSpec, bridge: Bridge, options: Mapping[str, Any]
                     ) -> CanHardware:
    """``mit-can-emulated``: the MIT driver to the sim's emulated drive and sensor node."""
    return CanHardware(rig, spec, bridge, options, "mit", emulated=True)


def odrive_can_emulated(rig: Rig, spec: ModuleSpec, bridge: Bridge,
                        options: Mapping[str, Any]) -> CanHardware:
    """``odrive-can-emulated``: the ODrive driver to the sim's emulated axis and sensor
    node."""
    return CanHardware(rig, spec, bridge, options, "odrive", emulated=True)
