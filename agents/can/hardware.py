"""Hardware backends that drive a module's motor over CAN: ``mit-can`` and ``odrive-can``
(any python-can interface), and ``mit-can-emulated`` and ``odrive-can-emulated`` (the same
drivers to the simulated drives of ``co3mandr sim --drive``, over the ``co3mandr-udp`` bus).

The module's sensors (load cell, cable direction encoders, drum encoder) are read through the
``sensors`` backend (default ``sim``: the simulated world's frames); the motor current comes
from the drive. Options (rig file ``hardware_options`` or ``--hardware-option``):
``interface`` (python-can interface, e.g. ``socketcan``, ``pcan``; emulated: ``co3mandr-udp``),
``channel`` (``can0``; emulated: ``udp/127.0.0.1:PORT``), ``bitrate``, ``node_id``, for MIT
``model`` (a drive model of :data:`schemas.can.mit.DRIVE_MODELS`; ``p_max``, ``v_max``,
``kp_max``, ``kd_max``, ``t_max`` override its ranges), for ODrive ``firmware``
("0.5" or "0.6"; 0.5 cannot report its watchdog: give ``watchdog_timeout``, s, as
odrivetool set it), and ``silent_after`` (commands without a reply before the drive is taken for
dead, default 50: 50 ms at 1 kHz).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping
from typing import Any

import can

from agents.can.drivers import SILENT_AFTER, DriveError, Driver, MitDriver, OdriveDriver
from agents.core import Command, Frame
from runtime.bridge import Bridge
from schemas.can import mit, node_id_of
from schemas.rig import ModuleSpec, Rig

RETRY = 1.0  # s between two attempts to arm a drive that refused


def _option(options: Mapping[str, Any], spec: ModuleSpec, name: str, kind: type,
            default: Any) -> Any:
    value = options.get(name, default)
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, kind) or (isinstance(value, bool) and kind is not bool):
        raise ValueError(f"module {spec.id}: hardware option {name} must be a "
                         f"{kind.__name__}, got {value!r}")
    return value


class CanHardware:
    """A module whose motor is a CAN drive (``protocol`` "mit" or "odrive")."""

    def __init__(self, rig: Rig, spec: ModuleSpec, bridge: Bridge, options: Mapping[str, Any],
                 protocol: str, emulated: bool = False) -> None:
        from agents.hardware import create

        self.name = f"{protocol}-can" + ("-emulated" if emulated else "")
        self.spec = spec
        self.protocol = protocol
        default_interface = "co3mandr-udp" if emulated else "socketcan"
        self.interface = _option(options, spec, "interface", str, default_interface)
        self.channel = _option(options, spec, "channel", str, "can0")
        self.bitrate = _option(options, spec, "bitrate", int, 1_000_000)
        self.node_id = _option(options, spec, "node_id", int,
                               node_id_of(rig.module_ids, spec.id, options))
        self.silent_after = _option(options, spec, "silent_after", int, SILENT_AFTER)
        self.firmware = _option(options, spec, "firmware", str, "0.6")
        timeout = options.get("watchdog_timeout")
        self.watchdog_timeout = None if timeout is None else \
            _option(options, spec, "watchdog_timeout", float, 0.0)
        try:
            self.ranges = mit.ranges_of(options)
        except ValueError as exc:
            raise ValueError(f"module {spec.id}: {exc}") from None
        sensors = _option(options, spec, "sensors", str, "sim")
        sensor_options = {k: v for k, v in options.items() if k == "link"}
        self.sensors = create(sensors, rig, spec, bridge, sensor_options)
        self.bus: can.BusABC | None = None
        self.driver: Driver | None = None
        self.problem = ""  # why the drive is not armed ("" once it is)

    def open(self) -> None:
        """Open the sensors and the bus (the drive is armed on the first frame)."""
        self.sensors.open()
        kwargs: dict[str, Any] = {"interface": self.interface, "channel": self.channel}
        if self.interface not in ("virtual", "co3mandr-udp"):
            kwargs["bitrate"] = self.bitrate
        self.bus = can.Bus(**kwargs)
        drive = self.spec.drive
        self.driver = (MitDriver(self.bus, self.node_id, drive, self.ranges,
                                 self.silent_after) if self.protocol == "mit" else
                       OdriveDriver(self.bus, self.node_id, drive, self.firmware,
                                    silent_after=self.silent_after,
                                    watchdog_timeout=self.watchdog_timeout))
        self._armed = False
        self._tried = -RETRY

    def read(self, timeout: float) -> Frame | None:
        """The sensors' next frame, with the drive's current and any drive fault."""
        frame = self.sensors.read(timeout)
        if frame is None:
            return None
        assert self.driver is not None, "open() first"
        now = time.monotonic()
        if not self._armed and now - self._tried >= RETRY:
            self._tried = now
            try:
                self.driver.start(now)
                self._armed = True
                self.problem = ""
            except DriveError as exc:
                self.problem = str(exc)
            now = time.monotonic()
        else:
            self.driver.receive(now)
        s = self.driver.state
        fault = self.problem or s.fault
        current = s.current if self._armed else frame.current
        return Frame(frame.load_cell, frame.yaw, frame.pitch, frame.drum_angle,
                     frame.drum_speed, current, frame.t, fault)

    def write(self, command: Command) -> None:
        """The loop's command to the drive (nothing while it is not armed: it holds)."""
        if self.driver is not None and self._armed:
            self.driver.command(command.current, command.brake, time.monotonic())

    def counts(self) -> dict[str, float]:
        """The driver's counts on its bus (``can_sent``, ``can_replies``, ``can_others``,
        ``can_garbage``, ``can_error_frames``, ``can_clamped``), for the stats query."""
        if self.driver is None:
            return {}
        return {f"can_{k}": float(v) for k, v in
                dataclasses.asdict(self.driver.state.counts).items()}

    def close(self) -> None:
        """Disarm the drive (its brake holds), close the bus and the sensors."""
        if self.driver is not None and self._armed:
            self.driver.stop()
        if self.bus is not None:
            self.bus.shutdown()
            self.bus = None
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
    """``mit-can-emulated``: the MIT driver to the sim's emulated drive."""
    return CanHardware(rig, spec, bridge, options, "mit", emulated=True)


def odrive_can_emulated(rig: Rig, spec: ModuleSpec, bridge: Bridge,
                        options: Mapping[str, Any]) -> CanHardware:
    """``odrive-can-emulated``: the ODrive driver to the sim's emulated axis."""
    return CanHardware(rig, spec, bridge, options, "odrive", emulated=True)
