"""``co3mandr launch``: a whole simulated rig on this machine (the main job)."""

from __future__ import annotations

import argparse
from pathlib import Path

from co3mandr.cli.common import (
    DEFAULT_PORT,
    CliError,
    SubParsers,
    clock_option,
    command,
    duration_option,
    module_list,
    rig_option,
    tls_option,
    unknown_module,
)
from co3mandr.cli.processes import hardware_names


def register(sub: SubParsers) -> None:
    """Add ``launch``."""
    launch = command(
        sub, "launch", _launch, help="a whole simulated rig on this machine (the main job)",
        description="Start the sim, one agent process per module and the coordinator on "
                    "127.0.0.1, lift the payload to its hold pose and show a live status line; "
                    "Ctrl-C or --duration stops every process and prints a summary.")
    rig_option(launch)
    launch.add_argument("--modules", type=module_list, default=None, metavar="ID,...",
                        help="modules to start (default: all)")
    duration_option(launch)
    launch.add_argument("--port", type=int, default=DEFAULT_PORT,
                        help="127.0.0.1 port where outside zenoh clients see the rig "
                             "(default 7447)")
    launch.add_argument("--realtime", action="store_true",
                        help="run every process with --realtime")
    launch.add_argument("--log-dir", default=None, help="write each process's log here")
    launch.add_argument("--hardware", default="sim", metavar="NAME",
                        help="every module's backend: sim (the sim's link, the default), a CAN "
                             "driver to a drive the sim emulates (mit-can-emulated, "
                             "odrive-can-emulated), or any registered backend, a lab's plugin "
                             f"included (registered: {hardware_names()})")
    launch.add_argument("--group-by", choices=["module", "stack"], default=None,
                        help="one agent process per module, or per module computer (a stack: "
                             "the rig file's computer setting, else the modules on one post; "
                             "with emulated CAN they share a bus). Default: stack when the rig "
                             "file names computers, else module")
    clock_option(launch)
    tls_option(launch)
    launch.add_argument("--transport", choices=["quic", "tls"], default="quic",
                        help="with --tls, the links: quic (TLS 1.3 over UDP, the default) or "
                             "tls (over TCP: a silently dead link stalls the others for up "
                             "to 10 s, see docs/design.md)")
    launch.add_argument("--record", default=None, metavar="RUN.mcap",
                        help="record the run into an MCAP file (co3mandr record)")
    launch.add_argument("--no-coordinator", dest="coordinator", action="store_false",
                        help="start no coordinator: every module holds its cable at its floor "
                             "(for calibrate --by-hand)")
    launch.add_argument("--view", type=int, nargs="?", const=8765, default=None,
                        metavar="PORT", help="serve the Foxglove live view (co3mandr view) on "
                                             "PORT (default 8765)")


def _launch(args: argparse.Namespace) -> int:
    from agents.backends import HARDWARE
    from co3mandr.rig.launch import run_launch

    if args.hardware not in HARDWARE:
        raise CliError(f"--hardware: unknown hardware backend {args.hardware!r}; known: "
                       f"{', '.join(HARDWARE.names())}")
    try:
        return run_launch(args.rig, args.modules, args.duration, args.port, args.realtime,
                          Path(args.log_dir) if args.log_dir else None, args.hardware,
                          args.group_by, Path(args.tls) if args.tls else None,
                          Path(args.record) if args.record else None, args.view,
                          args.transport, args.clock, args.coordinator)
    except KeyError as exc:
        raise unknown_module(exc) from None
    except FileExistsError as exc:
        raise CliError(str(exc)) from None
    except FileNotFoundError as exc:
        raise CliError(str(exc.args[0])) from None
    except ValueError as exc:
        raise CliError(f"--tls: {exc}" if args.tls else str(exc)) from None
    except OSError as exc:
        raise CliError(f"--log-dir {args.log_dir}: {exc.strerror or exc}") from None
