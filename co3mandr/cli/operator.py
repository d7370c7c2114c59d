"""``co3mandr estop`` and ``co3mandr teleop``: an operator at a running rig."""

from __future__ import annotations

import argparse

from co3mandr.cli.common import SubParsers, client_options, command, duration_option, load, security


def register(sub: SubParsers) -> None:
    """Add ``estop`` and ``teleop``."""
    estop = command(
        sub, "estop", _estop, help="engage (or --release) the rig's e-stop",
        description="Publish an EStop: every module locks its cable and the coordinator "
                    "commands SAFE; --release lets them resume when the coordinator's "
                    "setpoints flow again.")
    client_options(estop, "operator")
    estop.add_argument("--release", action="store_true", help="release the e-stop")
    estop.add_argument("--source", default="co3mandr-cli", help="who sends it")
    estop.add_argument("--reason", default="", help="why, for the logs")

    teleop = command(
        sub, "teleop", _teleop, help="keyboard teleoperation in the terminal",
        description="Jog the payload with the arrow keys (and page up/down on a spatial rig) "
                    "while a live panel shows the pose, the target, each module's tension and "
                    "mode and the QP rate; +/- speed, h hold, a amplify, space e-stop, r "
                    "release, q quit. Releasing a key or losing the terminal stops the payload.")
    client_options(teleop, "operator")
    duration_option(teleop, "quit after S seconds")


def _estop(args: argparse.Namespace) -> int:
    import time

    from co3mandr.client import RigClient

    rig = load(args)
    with RigClient(rig.name, args.connect, security=security(args, rig, "operator")) as client:
        time.sleep(0.2)  # let the session meet the rig before the one message goes out
        client.estop(not args.release, args.reason)
    print(f"{'released' if args.release else 'ENGAGED'} e-stop of rig {rig.name}")
    return 0


def _teleop(args: argparse.Namespace) -> int:
    from co3mandr.teleop import run_teleop

    rig = load(args)
    return run_teleop(rig, args.connect, args.duration, security(args, rig, "operator"))
