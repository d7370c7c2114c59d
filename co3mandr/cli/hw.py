"""``co3mandr hw``: bring-up tools for a real module over python-can (scan, check, monitor)."""

from __future__ import annotations

import argparse
import json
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
    """Add ``hw scan``, ``hw check`` and ``hw monitor``."""
    hw = sub.add_parser("hw", help="bring-up tools for a real module (scan, check, monitor)",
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
    from co3mandr.hw import scan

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

    from co3mandr.hw import check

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
    from co3mandr.hw import BusTraffic, describe, monitor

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
