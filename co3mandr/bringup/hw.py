"""Bring-up tools for a real (or emulated) module: ``hw scan`` (who is on a CAN bus),
``hw check`` (does one module do what its rig file says), ``hw monitor`` (the bus's frames
decoded, with its load), and the armed hardware that ``hw identify`` and
``hw calibrate-load-cell`` run their procedures on (:func:`armed`; the procedures are
:mod:`agents.identify`'s). Scan and monitor speak the CAN protocols over python-can; check and
the armed hardware go through the plugin API alone (:class:`agents.hardware.Hardware`: open,
arm, read, write, health, close), so a lab's own backend is brought up as a CAN drive is.
"""

from __future__ import annotations

import math
import re
import struct
import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from agents.can.drivers import ENDPOINTS
from agents.hardware import Hardware, Health
from schemas.backends import Abilities
from schemas.can import mit, odrive, sensor_node
from schemas.can.budget import frame_bits
from schemas.can.odrive import Command
from schemas.rig import Rig

WATCHDOG_MAX = 0.05  # s: the longest drive watchdog a module may have (the driver's limit)


# ---------------------------------------------------------------- scan


@dataclass
class Node:
    """One node that answered a scan."""

    node_id: int
    protocol: str  # "mit", "odrive" or "sensor node"
    firmware: str = "?"
    state: str = "?"
    errors: list[str] = field(default_factory=list)
    watchdog: str = "?"


def _drain(bus: can.BusABC, seconds: float) -> Iterator[can.Message]:
    end = time.monotonic() + seconds
    for _ in range(1_000_000):
        left = end - time.monotonic()
        if left <= 0:
            return
        msg = bus.recv(min(left, 0.05))
        if msg is not None and not msg.is_error_frame:
            yield msg


def _flush(bus: can.BusABC) -> None:
    """Drop what the bus has buffered (an answer is then not lost behind a full buffer)."""
    for _ in range(100_000):
        if bus.recv(0.0) is None:
            return


def _odrive_node(bus: can.BusABC, node_id: int, heartbeat: bytes, version: bytes | None,
                 seconds: float, endpoints: Mapping[str, int]) -> Node:
    firmware = "0.5" if version is None else "0.6"
    _, _, beat = odrive.decode(odrive.frame_id(node_id, Command.HEARTBEAT), heartbeat, firmware)
    try:
        state = odrive.AxisState(int(beat["Axis_State"])).name
    except ValueError:
        state = f"state {int(beat['Axis_State'])}"
    errors = odrive.error_names(int(beat["Axis_Error"]), firmware) + \
        [name for signal, name in odrive.HEARTBEAT_FLAGS.items() if beat.get(signal)]
    node = Node(node_id, "odrive", firmware, state, errors)
    if version is not None:
        _, _, v = odrive.decode(odrive.frame_id(node_id, Command.GET_VERSION), version, "0.6")
        node.firmware = "{:.0f}.{:.0f}.{:.0f}".format(v["Fw_Version_Major"], v["Fw_Version_Minor"],
                                                       v["Fw_Version_Revision"])
        node.watchdog = _odrive_watchdog(bus, node_id, seconds, endpoints)
    else:
        node.watchdog = "not readable on 0.5 (give watchdog_timeout in the rig file)"
    return node


def _odrive_watchdog(bus: can.BusABC, node_id: int, seconds: float,
                     endpoints: Mapping[str, int] = ENDPOINTS) -> str:
    """A 0.6 axis's watchdog over SDO (at the firmware's ``endpoints`` ids)."""
    values: dict[int, int] = {}
    _flush(bus)
    for name in ("axis0.config.enable_watchdog", "axis0.config.watchdog_timeout"):
        i, data = odrive.encode(node_id, Command.RX_SDO, "0.6", Opcode=0,
                                Endpoint_Id=endpoints[name], Reserved=0, Value=0)
        bus.send(can.Message(arbitration_id=i, data=data, is_extended_id=False))
    for msg in _drain(bus, seconds):
        node, raw = odrive.split_id(msg.arbitration_id)
        if node == node_id and raw == Command.TX_SDO and not msg.is_remote_frame:
            _, _, v = odrive.decode(msg.arbitration_id, bytes(msg.data), "0.6")
            values[int(v["Endpoint_Id"])] = int(v["Value"])
        if len(values) == 2:
            break
    enabled = values.get(endpoints["axis0.config.enable_watchdog"])
    bits = values.get(endpoints["axis0.config.watchdog_timeout"])
    if enabled is None or bits is None:
        return "no SDO answer"
    timeout = struct.unpack("<f", struct.pack("<I", bits))[0]
    return "off" if not enabled else f"{timeout * 1000:.0f} ms"


def scan(bus: can.BusABC, protocols: tuple[str, ...] = ("odrive", "mit"),
         mit_ids: range = range(1, 33), master_id: int = 0, ranges: mit.MitRanges | None = None,
         seconds: float = 0.3, endpoints: Mapping[str, int] = ENDPOINTS) -> list[Node]:
    """Who answers on ``bus``: sensor nodes (heard), ODrive axes (asked for their heartbeat
    and version by remote frames, their watchdog over SDO on 0.6) and MIT drives (an exit of
    motor mode to each of ``mit_ids``: a drive answers it with its state; a drive that was in
    motor mode leaves it). ``seconds``: how long each round listens; ``endpoints``: the 0.6
    firmware's SDO ids (:func:`agents.can.drivers.load_endpoints`)."""
    found: dict[tuple[str, int], Node] = {}
    heard = list(_drain(bus, seconds))
    if "odrive" in protocols:
        _flush(bus)
        for node_id in range(odrive.MAX_NODE + 1):
            for command in (Command.GET_VERSION, Command.HEARTBEAT):
                bus.send(can.Message(arbitration_id=odrive.frame_id(node_id, command),
                                     is_remote_frame=True, is_extended_id=False, dlc=8))
        heard += list(_drain(bus, seconds))
    beats: dict[int, bytes] = {}
    versions: dict[int, bytes] = {}
    for msg in heard:
        node, raw = odrive.split_id(msg.arbitration_id)
        if msg.is_remote_frame or msg.is_extended_id:
            continue
        if node >= sensor_node.SENSOR_NODES and len(msg.data) == 8 and \
                raw in (sensor_node.Message.STATUS, sensor_node.Message.SAMPLE):
            _, frame = sensor_node.decode(msg.arbitration_id, bytes(msg.data))
            if isinstance(frame, sensor_node.Status):
                found[("sensor node", node)] = Node(
                    node, "sensor node", "{}.{}".format(*frame.firmware),
                    f"sampling at {frame.rate} Hz", frame.fault_names(), "-")
            else:  # its Samples, until its Status (10 Hz) is heard
                found.setdefault(("sensor node", node), Node(node, "sensor node", "?",
                                                             "sampling", [], "-"))
        elif "odrive" in protocols and raw == Command.HEARTBEAT and len(msg.data) == 8:
            beats[node] = bytes(msg.data)
        elif "odrive" in protocols and raw == Command.GET_VERSION and len(msg.data) == 8:
            versions[node] = bytes(msg.data)
    for node_id, beat in sorted(beats.items()):
        if ("sensor node", node_id) not in found:
            found[("odrive", node_id)] = _odrive_node(bus, node_id, beat, versions.get(node_id),
                                                      seconds, endpoints)
    if "mit" in protocols:
        _flush(bus)
        for node_id in mit_ids:
            bus.send(can.Message(arbitration_id=node_id, data=mit.EXIT, is_extended_id=False))
        for msg in _drain(bus, seconds):
            data = bytes(msg.data)
            if msg.arbitration_id != master_id or len(data) not in mit.REPLY_LENGTHS or \
                    data[0] not in mit_ids:
                continue
            reply = mit.unpack_reply(data, ranges or mit.DRIVE_MODELS["ak80-9"].ranges)
            kind = {6: "6-byte replies", 7: "motorcontrol (bus voltage)",
                    8: "CubeMars AK (temperature, error code)"}[len(data)]
            errors = [mit.error_name(reply.error)] if reply.error else []
            state = f"out of motor mode, at {reply.position:+.2f} rad"
            if reply.bus_voltage is not None:
                state += f", bus {reply.bus_voltage:.1f} V"
            if reply.temperature is not None:
                state += f", {reply.temperature:.0f} C"
            found[("mit", data[0])] = Node(data[0], "mit", kind, state, errors,
                                           "not readable over CAN (hw check tests it)")
    return sorted(found.values(), key=lambda n: (n.protocol, n.node_id))


# ---------------------------------------------------------------- check


@dataclass
class Check:
    """One line of ``hw check``: what was checked, passed (None: not judged), what was seen,
    and for a fail what to change."""

    name: str
    ok: bool | None
    seen: str
    fix: str = ""


def module_hardware(rig: Rig, module_id: str, options: Mapping[str, Any],
                    hardware: str | None = None) -> tuple[Hardware, Abilities]:
    """A module's hardware backend (its rig file's, or ``hardware``; ``options`` over its
    options), not yet opened, through the plugin API alone (a lab's own backend too), with
    its abilities; a ValueError for the sim's winch (the bench's ``--sim`` is that)."""
    from agents.backends import abilities
    from agents.hardware import create

    spec = rig.module(module_id)
    backend = hardware or spec.hardware
    found = abilities(backend)
    if found.sim_clock and not found.emulated:
        raise ValueError(f"module {module_id} runs on {backend!r}, the sim's winch: give its "
                         "[modules.hardware] backend (mit-can, odrive-can, your own) or "
                         "--hardware, or --sim for the simulated winch on the bench")
    return create(backend, rig, spec, None, options), found  # type: ignore[arg-type]


def _arm(hw: Hardware, step: _Stepper, seconds: float) -> Health:
    """Open ``hw``, arm it and step it until it is armed, or says why not, or ``seconds``
    pass; its health then."""
    hw.open()
    hw.arm()
    health = hw.health()
    for _ in range(int(seconds / 0.1) + 1):
        step.run(0.1, None)
        health = hw.health()
        if health.armed or health.problem:
            break
    return health


@contextmanager
def armed(rig: Rig, module_id: str, options: Mapping[str, Any], hardware: str | None = None,
          sim: str = "") -> Iterator[Any]:
    """A module's hardware, opened and its drive armed, closed (braked) after: its CAN backend,
    or with ``sim`` (a cable of :data:`co3mandr.bench.harness.BENCH_CABLES`, ``hanging:KG`` for a
    hanging mass) the rig's simulated winch on the bench in this process. A RuntimeError
    saying why if the drive does not arm within 4 s."""
    from agents.hardware import Command as HwCommand

    if sim:
        from co3mandr.bench.harness import BenchHardware

        cable, _, mass = sim.partition(":")
        yield BenchHardware(rig, module_id, cable, mass=float(mass or 0.0))
        return
    hw, _ = module_hardware(rig, module_id, options, hardware)
    try:
        health = _arm(hw, _Stepper(hw), 4.0)
        if not health.armed:
            raise RuntimeError(f"module {module_id}: the drive did not arm: "
                               f"{health.problem or 'no answer'} (hw check says more)")
        yield hw
    finally:
        try:
            for _ in range(100):
                if hw.read(0.1) is not None:
                    hw.write(HwCommand(0.0, True))
                    break
        finally:
            hw.close()


def rig_file_line(path: str | Path, module_id: str) -> int | None:
    """The line of the rig file that gives ``module_id`` its id (1-based), if it is found."""
    pattern = re.compile(rf"""^\s*id\s*=\s*["']{re.escape(module_id)}["']""")
    for number, line in enumerate(Path(path).read_text().splitlines(), 1):
        if pattern.match(line):
            return number
    return None


class _Stepper:
    """The module's backend stepped at its frames' pace: ``run(seconds, current)`` reads and
    writes, keeping the frames seen."""

    def __init__(self, hardware: Hardware) -> None:
        self.hw = hardware

    def run(self, seconds: float, current: float | None, brake: bool = False,
            on_frame: Callable[[Any], None] | None = None) -> list[Any]:
        from agents.hardware import Command as HwCommand

        frames = []
        end = time.monotonic() + seconds
        for _ in range(1_000_000):
            if time.monotonic() >= end:
                break
            frame = self.hw.read(0.1)
            if frame is None:
                continue
            frames.append(frame)
            if on_frame is not None:
                on_frame(frame)
            if current is not None:
                self.hw.write(HwCommand(current, brake))
        return frames


def check(rig: Rig, module_id: str, options: Mapping[str, Any], cable: str = "slack",
          move_seconds: float = 0.0, pull: float | None = None,
          hardware: str | None = None) -> list[Check]:
    """Check one module over its CAN backend (its rig file's hardware or ``hardware``, with
    ``options`` over its options), with its cable ``slack`` (unhooked: the drum turns
    freely) or ``tied`` to a fixed point: the drive arms (its watchdog on and at most 50
    ms), the sensor node's frames come at the loop's rate without faults, and then a small
    pull (``pull`` N at the cable; default, slack: the winch's friction and 5 N more, for a
    quarter of a second; tied: twice its friction and 10 N more): slack, does the drum turn
    the way the rig file says (a positive current pays the cable in), does the load cell
    read about zero, does an MIT drive stop on its own 50 ms after its commands stop; tied,
    does the load cell read the pull's sign and size. ``move_seconds``: watch the direction
    encoders while the user moves the cable by hand.
    """
    spec = rig.module(module_id)
    hw, found = module_hardware(rig, module_id, options, hardware)
    protocol = found.drive
    where = rig_file_line(rig.source, module_id) if Path(rig.source).exists() else None
    line = f"{rig.source}, line {where} (module {module_id}): " if where else \
        f"{rig.source} (module {module_id}): "
    out: list[Check] = []
    step = _Stepper(hw)
    try:
        health = _arm(hw, step, 4.0)  # arming (on its thread) and the first frames
        if health.problem or not health.armed:
            fix = "with odrivetool: axis0.config.enable_watchdog = True, " \
                "axis0.config.watchdog_timeout = 0.05" if "watchdog" in health.problem else \
                "its node id, wiring and power"
            out.append(Check("drive arms", False, health.problem or "no answer", fix))
            return out
        out.append(Check("drive arms", True, health.detail))
        rate_frames = step.run(1.0, 0.0)
        rate = len(rate_frames) / 1.0
        faults = sorted({f.fault for f in rate_frames if f.fault})
        out.append(Check("sensor frames", rate > 0.8 * rig.rates.tension and not faults,
                         f"{rate:.0f} Hz" + (f"; {', '.join(faults)}" if faults else ""),
                         "" if not faults else "the sensor node's wiring and its Status faults"))
        tensions = [f.load_cell for f in rate_frames]
        yaws = [f.yaw for f in rate_frames]
        pitches = [f.pitch for f in rate_frames]
        finite = all(math.isfinite(x) for x in yaws + pitches)
        out.append(Check("direction encoders read", finite and bool(yaws),
                         f"yaw {yaws[-1]:+.3f} rad, pitch {pitches[-1]:+.3f} rad" if yaws
                         else "nothing", "" if finite else "the encoders' wiring"))
        d = spec.drive
        force = pull if pull is not None else d.friction_coulomb + 5.0
        current = force / d.newtons_per_amp()
        if cable == "slack":
            zero = sum(tensions) / max(len(tensions), 1)
            out.append(Check("load cell at zero (cable slack)", abs(zero) < 5.0,
                             f"{zero:+.1f} N", line + "its load cell's zero (hw "
                             "calibrate-load-cell), or the cable is not slack"))
            pulled = step.run(0.25, current)
            speed = sum(f.drum_speed for f in pulled[len(pulled) // 2:]) / \
                max(len(pulled) - len(pulled) // 2, 1)
            if abs(speed) < 0.05:
                out.append(Check("drum turns the rig file's way", False,
                                 f"{speed:+.2f} rad/s under {force:.0f} N: the drum did not "
                                 "turn (a tied cable, a brake, a jammed drum?)",
                                 "unhook the cable, or run with --cable tied"))
            else:
                out.append(Check("drum turns the rig file's way", speed < 0.0,
                                 f"{speed:+.2f} rad/s under {force:.0f} N of pull "
                                 "(paying in is negative)",
                                 line + "set motor_direction = -1 in its hardware table"
                                 if speed > 0.0 else ""))
            if protocol == "mit":
                out.append(_mit_watchdog(step, current, speed))
        else:
            before = sum(tensions) / max(len(tensions), 1)
            force = pull if pull is not None else 2.0 * d.friction_coulomb + 10.0
            pulled = step.run(0.6, force / d.newtons_per_amp())
            tail = [f.load_cell for f in pulled[len(pulled) // 2:]]
            mean = sum(tail) / max(len(tail), 1)
            # tied, the drum stalls: the cable carries the pull, give or take the friction
            ok = abs(mean - force) <= d.friction_coulomb + 0.3 * force
            reversed_cell = mean - before < -3.0  # it read less for pulling harder
            fix = line + "set tension_scale = -1 in its hardware table (the load cell reads " \
                "the wrong way round)" if reversed_cell else \
                line + "its load cell's scale (hw calibrate-load-cell)" if not ok else ""
            out.append(Check("load cell reads the pull", ok and not reversed_cell,
                             f"{before:+.1f} N, then {mean:+.1f} N under {force:.0f} N of pull "
                             f"({force - d.friction_coulomb:.0f}-"
                             f"{force + d.friction_coulomb:.0f} N expected)", fix))
            step.run(0.2, 0.0)
        if move_seconds > 0.0:
            moved = step.run(move_seconds, 0.0)
            span = (max(f.yaw for f in moved) - min(f.yaw for f in moved),
                    max(f.pitch for f in moved) - min(f.pitch for f in moved))
            step_rad = 2.0 * math.pi / sensor_node.ENCODER_COUNTS
            out.append(Check("direction encoders move", all(s > 2 * step_rad for s in span),
                             f"yaw over {span[0]:.3f} rad, pitch over {span[1]:.3f} rad",
                             "the encoders' magnets and wiring"))
        if protocol == "odrive":
            firmware = {**spec.hardware_options, **options}.get("firmware", "0.6")
            out.append(Check("drive watchdog at most 50 ms", True,
                             "on, read at arming" if str(firmware) == "0.6"
                             else "as the rig file's watchdog_timeout says"))
        step.run(0.1, 0.0, brake=True)
    finally:
        hw.close()
    return out


def _mit_watchdog(step: _Stepper, current: float, speed: float) -> Check:
    """An MIT drive's command timeout, by what it does: the drum turning under a pull, the
    commands stop for 80 ms; a drive whose timeout holds has stopped the drum by then."""
    step.run(0.1, current)
    step.run(0.08, None)  # frames read, no command
    after = step.run(0.03, 0.0)  # the first replies tell how the drum turned meanwhile
    moving = abs(after[0].drum_speed) if after else math.inf
    ok = moving < 0.3 * abs(speed)
    return Check("drive stops within 50 ms without commands", ok,
                 f"drum at {moving:.2f} rad/s 80 ms after the last command "
                 f"(it turned at {abs(speed):.2f})",
                 "" if ok else "the drive's CAN timeout (its firmware's setting): at most "
                 "50 ms")


# ---------------------------------------------------------------- monitor


def describe(msg: can.Message, protocol: str = "mit", firmware: str = "0.6",
             master_id: int = 0, ranges: mit.MitRanges | None = None) -> str:
    """One frame in words, by co3mandr's sensor node and the bus's drive ``protocol`` ("mit"
    or "odrive": their ids overlap)."""
    data = bytes(msg.data)
    node, raw = msg.arbitration_id >> 5, msg.arbitration_id & 0x1F
    if msg.is_error_frame:
        return "error frame"
    if node >= 32 and raw in tuple(sensor_node.Message) and len(data) == 8:
        _, frame = sensor_node.decode(msg.arbitration_id, data)
        return f"sensor node {node} {type(frame).__name__}: " + ", ".join(
            f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}"
            for k, v in _fields(frame).items())
    if protocol == "mit" and msg.arbitration_id == master_id and \
            len(data) in mit.REPLY_LENGTHS:
        r = mit.unpack_reply(data, ranges or mit.DRIVE_MODELS["ak80-9"].ranges)
        return f"MIT reply of {r.node_id}: p={r.position:.3f} v={r.velocity:.3f} " \
               f"t={r.torque:.3f}"
    if protocol == "mit" and msg.arbitration_id < 32 and len(data) == 8:
        if data in (mit.ENTER, mit.EXIT, mit.ZERO):
            return f"MIT to {msg.arbitration_id}: " + \
                {mit.ENTER: "enter motor mode", mit.EXIT: "exit motor mode",
                 mit.ZERO: "zero"}[data]
        c = mit.unpack_command(data, ranges or mit.DRIVE_MODELS["ak80-9"].ranges)
        return f"MIT command to {msg.arbitration_id}: t={c.torque:.3f} kp={c.kp:.1f} " \
               f"kd={c.kd:.2f}"
    try:
        _, command, v = odrive.decode(msg.arbitration_id, data, firmware)
    except ValueError:
        return "?"
    if msg.is_remote_frame:
        return f"ODrive {node} {command.name} (asked)"
    return f"ODrive {node} {odrive.MESSAGES[firmware][command]}: " + ", ".join(
        f"{k}={x:g}" for k, x in v.items())


def _fields(frame: Any) -> dict[str, Any]:
    return {k: getattr(frame, k) for k in frame.__slots__}


@dataclass
class BusTraffic:
    """What ``monitor`` saw: frames by id, their newest words, and the bits carried."""

    counts: Counter[int] = field(default_factory=Counter)
    last: dict[int, str] = field(default_factory=dict)
    bits: int = 0
    start: float = field(default_factory=time.monotonic)

    def load(self, bitrate: int) -> float:
        """The fraction of ``bitrate`` the frames seen took (worst-case stuffing)."""
        return self.bits / max(time.monotonic() - self.start, 1e-9) / bitrate


def monitor(bus: can.BusABC, seconds: float | None, bitrate: int,
            show: Callable[[BusTraffic], None], every: float = 1.0,
            describe_frame: Callable[[can.Message], str] = describe) -> BusTraffic:
    """Watch ``bus`` (for ``seconds``, or until interrupted), calling ``show`` every
    ``every`` s with what was seen so far: python-can's viewer's table, by our protocols."""
    traffic = BusTraffic()
    end = math.inf if seconds is None else time.monotonic() + seconds
    shown = time.monotonic()
    while time.monotonic() < end:
        msg = bus.recv(0.05)
        if msg is not None:
            traffic.counts[msg.arbitration_id] += 1
            traffic.bits += frame_bits(len(msg.data), msg.is_extended_id)
            traffic.last[msg.arbitration_id] = describe_frame(msg)
        if time.monotonic() - shown >= every:
            shown = time.monotonic()
            show(traffic)
    show(traffic)
    return traffic
