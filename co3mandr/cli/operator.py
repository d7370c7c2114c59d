"""``co3mandr estop``, ``reset`` and ``teleop``: an operator at a running rig."""

from __future__ import annotations

import argparse

from co3mandr.cli.common import (
    FAILED,
    CliError,
    SubParsers,
    client_options,
    command,
    duration_option,
    load,
    module_list,
    security,
)


def register(sub: SubParsers) -> None:
    """Add ``estop``, ``reset`` and ``teleop``."""
    estop = command(
        sub, "estop", _estop, help="engage (or --release) the rig's e-stop",
        description="Publish an EStop: every module locks its cable and the coordinator "
                    "commands SAFE; --release lets them resume when the coordinator's "
                    "setpoints flow again.")
    client_options(estop, "operator")
    estop.add_argument("--release", action="store_true", help="release the e-stop")
    estop.add_argument("--source", default="co3mandr-cli", help="who sends it")
    estop.add_argument("--reason", default="", help="why, for the logs")

    reset = command(
        sub, "reset", _reset, help="reset the faults of modules (--module ID,... or all)",
        description="The fault reset, a deliberate act of its own (an e-stop's release "
                    "clears no fault): each module named goes from FAULT to SAFE and resumes "
                    "when the coordinator's setpoints flow; a module whose fault's cause is "
                    "still there (no frames, a drive in error, a cable still slack) refuses, "
                    "and says why. Exit 1 if any refused.")
    client_options(reset, "operator")
    reset.add_argument("--module", type=module_list, default=None, metavar="ID,...",
                       help="the modules to reset (default: every module of the rig)")

    teleop = command(
        sub, "teleop", _teleop, help="keyboard teleoperation in the terminal",
        description="Jog the payload with the arrow keys (and page up/down on a spatial rig) "
                    "while a live panel shows the pose, the target, each module's tension and "
                    "mode and the QP rate; +/- speed, h hold, a amplify, space e-stop, r "
                    "release, f fault reset, q quit. Releasing a key or losing the terminal "
                    "stops the payload.")
    client_options(teleop, "operator")
    duration_option(teleop, "quit after S seconds")


def _estop(args: argparse.Namespace) -> int:
    import time

    from co3mandr.rig.client import RigClient

    rig = load(args)
    with RigClient(rig.name, args.connect, security=security(args, rig, "operator")) as client:
        time.sleep(0.2)  # let the session meet the rig before the one message goes out
        client.estop(not args.release, args.reason)
    print(f"{'released' if args.release else 'ENGAGED'} e-stop of rig {rig.name}")
    return 0


def _reset(args: argparse.Namespace) -> int:
    from co3mandr.rig.client import RigClient

    rig = load(args)
    modules = args.module or list(rig.module_ids)
    unknown = [m for m in modules if m not in rig.module_ids]
    if unknown:
        raise CliError(f"no module {', '.join(unknown)} in rig {rig.name} "
                       f"(modules: {', '.join(rig.module_ids)})")
    with RigClient(rig.name, args.connect, security=security(args, rig, "operator")) as client:
        replies = client.reset(modules)
    for reply in replies:
        print(("" if reply.ok else "REFUSED ") + reply.message)
    if not all(r.ok for r in replies):
        raise CliError("a reset was refused", FAILED)
    return 0


def _teleop(args: argparse.Namespace) -> int:
    from co3mandr.rig.teleop import run_teleop

    rig = load(args)
    return run_teleop(rig, args.connect, args.duration, security(args, rig, "operator"))
