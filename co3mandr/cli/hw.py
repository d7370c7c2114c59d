"""``co3mandr hw``: bring-up tools for a real module over python-can (scan, check, monitor)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from co3mandr.cli.common import (
    FAILED,
    CliError,
    SubParsers,
    command,
    finite,
    load,
    option,
    rig_option,
)


def _bus_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--interface", required=True,
                        help="python-can interface (socketcan, pcan, slcan, gs_usb...; an "
                             "emulated rig's: co3mandr-udp)")
    parser.add_argument("--channel", required=True, help="its channel (can0, PCAN_USBBUS1, "
                        "udp/127.0.0.1:PORT...)")
    parser.add_argument("--bitrate", type=int, default=1_000_000,
                        help="bit/s (default 1000000; not for virtual or co3mandr-udp)")


def register(sub: SubParsers) -> None:
    """Add ``hw scan``, ``hw check``, ``hw identify``, ``hw calibrate-load-cell`` and ``hw
    monitor``."""
    hw = sub.add_parser("hw", help="bring-up tools for a real module (scan, check, identify, "
                                   "calibrate-load-cell, monitor)",
                        description="Bring a real module up over python-can: who is on its "
                                    "bus, does it do what its rig file says, and its traffic.")
    actions = hw.add_subparsers(dest="action", required=True, metavar="ACTION")
    scan = command(actions, "scan", _scan, "hw scan", help="which nodes answer on a bus",
                   description="Ask every node id on the bus: ODrive axes (remote frames for "
                               "their heartbeat and version; their watchdog over SDO on 0.6), "
                               "MIT drives (an exit of motor mode, which they answer with their "
                               "state: a drive in motor mode leaves it) and sensor nodes "
                               "(heard). Prints each node's id, protocol, firmware, state, "
                               "errors by name and watchdog.")
    _bus_options(scan)
    scan.add_argument("--protocol", choices=("any", "mit", "odrive"), default="any",
                      help="the drives to ask for (default any: both)")
    scan.add_argument("--endpoints-file", default=None, metavar="FLAT_ENDPOINTS.json",
                      help="an ODrive 0.6 firmware's flat_endpoints.json, for the SDO ids of "
                           "its watchdog settings (default: the emulated firmware's)")
    scan.add_argument("--json", action="store_true", help="print JSON instead of a table")

    check = command(actions, "check", _check, "hw check",
                    help="does one module do what its rig file says",
                    description="With the module's cable slack (unhooked) or tied to a fixed "
                                "point: arm its drive (watchdog on, at most 50 ms), read its "
                                "sensor node, pull with a small torque: does the drum turn the "
                                "rig file's way, does the load cell read zero (slack) or the "
                                "pull (tied), does an MIT drive stop without commands. A table "
                                "of pass or fail, each fail with the rig-file line to change; "
                                "exit status 1 on a fail.")
    rig_option(check)
    check.add_argument("--module", required=True, metavar="ID")
    check.add_argument("--cable", choices=("slack", "tied"), default="slack",
                       help="how the cable is: slack (unhooked, the drum free; default) or "
                            "tied to a fixed point")
    check.add_argument("--pull", type=finite, default=None, metavar="N",
                       help="the pull at the cable, N (default: slack, the winch's friction "
                            "and 5 N; tied, twice its friction and 10 N)")
    check.add_argument("--move-seconds", type=finite, default=0.0, metavar="S",
                       help="then watch the direction encoders for S s while you move the "
                            "cable by hand (default 0: not checked)")
    check.add_argument("--hardware", default=None, metavar="NAME",
                       help="its CAN backend (default: the rig file's): mit-can, odrive-can, "
                            "mit-can-emulated, odrive-can-emulated")
    check.add_argument("--hardware-option", type=option, action="append", default=[],
                       metavar="KEY=VALUE", help="a backend option over the rig file's "
                       "(interface, channel...); repeatable")
    check.add_argument("--json", action="store_true", help="print JSON instead of a table")

    ident = command(actions, "identify", _identify, "hw identify",
                    help="identify one module's winch (friction, newtons per amp, current "
                         "lag) and write it into the rig file",
                    description="With the module's cable tied to a fixed point: a slow "
                                "triangle of pull and steps of current give the newtons per "
                                "amp (load cell against current), the Coulomb friction, the "
                                "breakaway force and the current lag. With it slack "
                                "(unhooked): steady speeds both ways, slow rises of pull and "
                                "coast-downs give the Coulomb and viscous friction, the "
                                "breakaway force and the stiction band. Each with its "
                                "uncertainty and each fit's residual; --write puts them into "
                                "the module's [[modules]] table (a diff shown, comments kept). "
                                "Run it tied, then slack: the slack procedure uses the newtons "
                                "per amp in the rig file.")
    _module_options(ident)
    ident.add_argument("--cable", choices=("tied", "slack"), required=True,
                       help="how the cable is: tied to a fixed point, or slack (unhooked)")
    ident.add_argument("--write", action="store_true",
                       help="put the identified settings into the rig file")

    cal = command(actions, "calibrate-load-cell", _calibrate, "hw calibrate-load-cell",
                  help="find one module's load-cell zero and scale with a known mass",
                  description="Its zero with the cable slack (unhooked, the drum braked), its "
                              "scale with a known mass hanging from the cable, held still "
                              "by the motor, then lifted and lowered a little: "
                              "the tension its current says must agree with the mass's weight "
                              "within the module's friction and 5 %, or nothing is written "
                              "(exit status 1). --write puts load_cell_offset and "
                              "load_cell_scale into the module's table (a diff shown). Run it "
                              "before hw identify --cable tied, which reads the load cell.")
    _module_options(cal)
    cal.add_argument("--mass", type=finite, default=None, metavar="KG",
                     help="the hanging mass, kg (weighed: the scale is as good as it); "
                          "needed but for --step zero")
    cal.add_argument("--step", choices=("both", "zero", "scale"), default="both",
                     help="both (default), or only the zero (the cable slack), or only the "
                          "scale (the mass hanging; the zero from the rig file)")
    cal.add_argument("--yes", action="store_true",
                     help="do not wait for Enter between the steps (the cable is already as "
                          "each step asks; with --sim always)")
    cal.add_argument("--write", action="store_true",
                     help="put the calibration into the rig file")

    mon = command(actions, "monitor", _monitor, "hw monitor",
                  help="the bus's frames decoded, live, with its load",
                  description="Every frame on the bus by id, decoded by co3mandr's protocols "
                              "(MIT or ODrive CANSimple, and the sensor node's), with its "
                              "count, its rate and the bus's load (python-can's viewer, in "
                              "co3mandr's words).")
    _bus_options(mon)
    mon.add_argument("--protocol", choices=("mit", "odrive"), default="mit",
                     help="the drives' protocol (their ids overlap; default mit)")
    mon.add_argument("--firmware", choices=("0.5", "0.6"), default="0.6",
                     help="ODrive firmware (default 0.6)")
    mon.add_argument("--seconds", type=finite, default=None, metavar="S",
                     help="stop after S s (default: at Ctrl-C)")


def _module_options(parser: argparse.ArgumentParser) -> None:
    """The options of a tool that drives one module."""
    rig_option(parser)
    parser.add_argument("--module", required=True, metavar="ID")
    parser.add_argument("--hardware", default=None, metavar="NAME",
                        help="its CAN backend (default: the rig file's): mit-can, "
                             "odrive-can, mit-can-emulated, odrive-can-emulated")
    parser.add_argument("--hardware-option", type=option, action="append", default=[],
                        metavar="KEY=VALUE", help="a backend option over the rig file's "
                        "(interface, channel...); repeatable")
    parser.add_argument("--sim", action="store_true",
                        help="no hardware: the rig's simulated winch on the bench in this "
                             "process (its [sim] table's truth; the cable as asked)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")


def _estimate_rows(spec: Any, estimates: Any) -> list[list[str]]:
    """One row an estimate: its name, value and uncertainty, its setting, the rig file's
    value now and the one it would write, both in the rig file's words."""
    import dataclasses

    from agents.identify import settings

    rows = []
    for e in estimates:
        new = settings(spec, {e.name: e})
        if not new:
            rows.append([e.name, e.line().split(": ", 1)[1], "-", "-", "-"])
            continue
        (setting, value), = new.items()
        now_value = spec.drive.newtons_per_amp() if e.name == "newtons per amp" else \
            getattr(spec.drive, setting, getattr(spec, setting, math.nan))
        now = settings(spec, {e.name: dataclasses.replace(e, value=now_value)})[setting]
        rows.append([e.name, e.line().split(": ", 1)[1], setting, str(now), str(value)])
    return rows


def _written(args: argparse.Namespace, module_id: str, values: dict[str, Any]) -> str:
    from co3mandr.bringup.rigedit import set_module_settings, write_module_settings

    if not values:
        return "nothing to write"
    if not args.write:
        _, diff = set_module_settings(args.rig, module_id, values)
        return diff + "(not written: --write puts these into the rig file)"
    return write_module_settings(args.rig, module_id, values) + f"written: {args.rig}"


def _identify(args: argparse.Namespace) -> int:
    import dataclasses

    from agents.identify import identify_slack, identify_tied, merged, settings
    from co3mandr.bringup.hw import armed

    rig = load(args)
    try:
        spec = rig.module(args.module)
        with armed(rig, args.module, dict(args.hardware_option), args.hardware,
                   args.cable if args.sim else "") as hw:
            found = identify_tied(hw, spec) if args.cable == "tied" else \
                identify_slack(hw, spec)
    except KeyError:
        raise CliError(f"no module {args.module!r} in rig {rig.name}") from None
    except ValueError as exc:
        raise CliError(f"module {args.module}, cable {args.cable}: {exc}") from None
    except RuntimeError as exc:
        raise CliError(str(exc), FAILED) from None
    estimates = merged(found)
    values = settings(spec, estimates)
    if args.json:
        print(json.dumps({"cable": found.cable, "settings": values,
                          "estimates": [dataclasses.asdict(e) for e in estimates.values()],
                          "residuals": found.residuals, "notes": found.notes}, indent=2))
    else:
        print(_table(_estimate_rows(spec, estimates.values()),
                     ["parameter", "identified", "setting", "rig file now", "new"]))
        for name, rms in found.residuals.items():
            print(f"residual, {name}: {rms:.3g} (RMS)")
        for note in found.notes:
            print(note)
    try:
        print(_written(args, args.module, values))
    except ValueError as exc:
        raise CliError(str(exc)) from None
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    import dataclasses

    from agents.identify import Estimate, load_cell_scale, load_cell_zero
    from co3mandr.bringup.hw import armed

    rig = load(args)
    if args.step != "zero" and not (args.mass is not None and args.mass > 0.0):
        raise CliError(f"--mass must be given and positive, got {args.mass} kg")

    def ready(what: str) -> None:
        if not (args.yes or args.sim):
            input(f"module {args.module}: {what}, then press Enter ")

    options = dict(args.hardware_option)
    fit = None
    try:
        spec = rig.module(args.module)
        if args.step == "scale":
            zero = Estimate("load cell zero", spec.load_cell_offset, 0.0, "N",
                            "load_cell_offset")
        else:
            ready("unhook the cable (slack), the drum braked")
            with armed(rig, args.module, options, args.hardware,
                       "slack" if args.sim else "") as hw:
                zero = load_cell_zero(hw, spec)
        if args.step != "zero":
            ready(f"hang {args.mass:g} kg from the cable, still, clear of the ground")
            with armed(rig, args.module, options, args.hardware,
                       f"hanging:{args.mass}" if args.sim else "") as hw:
                fit = load_cell_scale(hw, spec, args.mass, zero.value)
    except KeyError:
        raise CliError(f"no module {args.module!r} in rig {rig.name}") from None
    except ValueError as exc:
        raise CliError(f"module {args.module}: {exc}") from None
    except RuntimeError as exc:
        raise CliError(str(exc), FAILED) from None
    values: dict[str, str | float] = {"load_cell_offset": f"{zero.value:.4g} N"}
    if fit is not None:
        values["load_cell_scale"] = float(f"{fit.scale.value:.6g}")
    if args.json:
        print(json.dumps({"offset": dataclasses.asdict(zero)} | ({} if fit is None else {
            "scale": dataclasses.asdict(fit.scale), "weight": fit.weight,
            "by_current": fit.by_current, "friction_seen": fit.friction_seen,
            "allowed": fit.allowed, "agrees": fit.agrees}), indent=2))
    else:
        print(f"load cell zero: {zero.value:+.3f} +- {zero.sigma:.2g} N "
              f"(rig file now {spec.load_cell_offset:g})")
        if fit is not None:
            print(f"load cell scale: {fit.scale.value:.5f} +- {fit.scale.sigma:.2g} "
                  f"(rig file now {spec.load_cell_scale:g})")
            print(*fit.notes, sep="\n")
    if fit is not None and not fit.agrees:
        raise CliError(
            f"module {args.module}: refused: {args.mass:g} kg weighs {fit.weight:.1f} N and the "
            f"motor's current says {fit.by_current:.1f} N, "
            f"{abs(fit.weight - fit.by_current):.1f} N apart where the friction and the newtons "
            f"per amp explain {fit.allowed:.1f} N: "
            "is the mass hanging freely and weighed right, and the winch identified (hw "
            "identify --cable tied --write)? Nothing written", FAILED)
    try:
        print(_written(args, args.module, values))
    except ValueError as exc:
        raise CliError(str(exc)) from None
    return 0


def _open(args: argparse.Namespace) -> Any:
    import can

    from agents.can.bus import open_bus

    try:
        return open_bus(args.interface, args.channel, args.bitrate)
    except (can.CanError, OSError, ValueError) as exc:
        raise CliError(f"cannot open {args.channel} on {args.interface}: {exc}",
                       FAILED) from None


def _table(rows: list[list[str]], head: list[str]) -> str:
    widths = [max(len(str(r[i])) for r in [head, *rows]) for i in range(len(head))]
    return "\n".join("  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()
                     for r in [head, *rows])


def _scan(args: argparse.Namespace) -> int:
    import dataclasses

    from agents.can.drivers import load_endpoints
    from co3mandr.bringup.hw import scan

    try:
        endpoints = load_endpoints(path=args.endpoints_file) if args.endpoints_file else None
    except ValueError as exc:
        raise CliError(str(exc)) from None
    bus = _open(args)
    try:
        protocols = ("odrive", "mit") if args.protocol == "any" else (args.protocol,)
        nodes = scan(bus, protocols) if endpoints is None else \
            scan(bus, protocols, endpoints=endpoints)
    finally:
        bus.shutdown()
    if args.json:
        print(json.dumps([dataclasses.asdict(n) for n in nodes], indent=2))
        return 0
    if not nodes:
        print(f"no node answered on {args.channel}")
        return 0
    print(_table([[str(n.node_id), n.protocol, n.firmware, n.state,
                   ", ".join(n.errors) or "none", n.watchdog] for n in nodes],
                 ["node", "protocol", "firmware", "state", "errors", "watchdog"]))
    return 0


def _check(args: argparse.Namespace) -> int:
    import dataclasses

    from co3mandr.bringup.hw import check

    rig = load(args)
    try:
        rows = check(rig, args.module, dict(args.hardware_option), args.cable,
                     args.move_seconds, args.pull, args.hardware)
    except KeyError:
        raise CliError(f"no module {args.module!r} in rig {rig.name}") from None
    except ValueError as exc:
        raise CliError(str(exc)) from None
    if args.json:
        print(json.dumps([dataclasses.asdict(r) for r in rows], indent=2))
    else:
        word = {True: "pass", False: "FAIL", None: "-"}
        print(_table([[word[r.ok], r.name, r.seen, r.fix if r.ok is False else ""]
                      for r in rows],
                     ["", "check", "seen", "to change"]))
    return FAILED if any(r.ok is False for r in rows) else 0


def _monitor(args: argparse.Namespace) -> int:
    from co3mandr.bringup.hw import BusTraffic, describe, monitor

    bus = _open(args)

    def show(t: BusTraffic) -> None:
        seconds = max(__import__("time").monotonic() - t.start, 1e-9)
        rows = [[f"0x{i:03x}", str(n), f"{n / seconds:.0f}", t.last.get(i, "")]
                for i, n in sorted(t.counts.items())]
        print(_table(rows, ["id", "count", "per s", "last"]) +
              f"\nbus load {t.load(args.bitrate):.0%} of {args.bitrate / 1e6:g} Mbit/s "
              "(worst-case stuffing)\n", flush=True)

    try:
        monitor(bus, args.seconds, args.bitrate, show,
                describe_frame=lambda m: describe(m, args.protocol, args.firmware))
    except KeyboardInterrupt:
        pass
    finally:
        bus.shutdown()
    sys.stdout.flush()
    return 0
