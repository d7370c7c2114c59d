"""``co3mandr coordinator run|status|goto|path|jog|amplify|hold|stop|relocate``: the rig's
coordinator, run, watched and commanded. The commands' logic is
:class:`co3mandr.rig.client.RigClient`'s."""

from __future__ import annotations

import argparse
import math
import sys
import time
from typing import TYPE_CHECKING

from co3mandr.cli.common import (
    FAILED,
    CliError,
    SubParsers,
    client_options,
    clock_option,
    command,
    finite,
    load,
    process_options,
    security,
    setup_process,
)

if TYPE_CHECKING:
    from co3mandr.rig.client import RigClient


def register(sub: SubParsers) -> None:
    """Add ``coordinator`` and its actions."""
    coordinator = sub.add_parser("coordinator", help="the rig's coordinator (run, status, "
                                 "goto, path, jog, amplify, hold, stop, relocate)",
                                 description="Run or watch the rig's coordinator.")
    actions = coordinator.add_subparsers(dest="action", required=True, metavar="ACTION")
    run = command(
        actions, "run", _run, "coordinator run",
        help="membership, pose estimate, pose PID and the tension QP",
        description="Track the modules, estimate the payload pose, solve the tension QP at the "
                    "QP rate and publish one setpoint per module.")
    process_options(run)
    clock_option(run)
    run.add_argument("--backend", default=None, help="QP backend (default: the rig's)")
    run.add_argument("--pose-source", default=None, choices=["fk", "mocap"],
                     help="pose feedback (default: the rig's control.pose_source)")
    run.add_argument("--qp-rate", type=float, default=None, metavar="HZ",
                     help="QP rate (default: the rig's, 500 Hz; up to 1000)")
    status = command(
        actions, "status", _status, "coordinator status",
        help="members, modes, tensions, pose and loop rates of a running rig",
        description="Print the coordinator's status once, or live.")
    client_options(status)
    status.add_argument("--live", action="store_true", help="keep printing until Ctrl-C")
    status.add_argument("--json", action="store_true", help="print JSON")
    status.add_argument("--timeout", type=float, default=3.0, metavar="S")
    _motions(actions)
    relocate = command(
        actions, "relocate", _relocate, "coordinator relocate",
        help="move a module's base to another of its sites while the others hold the payload",
        description="Check that the other modules carry the payload where it is all along the "
                    "module's way, with --margin inside their bounds (refused, naming the "
                    "cable that runs out and where, if they cannot); then ramp its share out, "
                    "drive its base to X Y (one of its sites in the rig file), find its new "
                    "base from its odometry and its cable, and ramp it back in. An e-stop "
                    "stops its base; a release drives on.")
    client_options(relocate)
    relocate.add_argument("module", metavar="MODULE", help="the module whose base moves")
    relocate.add_argument("--to", nargs=2, type=finite, required=True, metavar=("X", "Y"),
                          help="the site to drive to, m (world frame; z is the site's)")
    relocate.add_argument("--heading", type=finite, default=None, metavar="DEG",
                          help="the heading to turn to, degrees (default: the one it has)")
    relocate.add_argument("--margin", type=finite, default=None, metavar="N",
                          help="the least each other cable keeps inside its bounds, N "
                               "(default 20)")
    _wait_options(relocate, "follow it phase by phase until it is over; exit 1 if it is "
                            "stuck or times out", "its expected time plus 15 s")
    carry = command(
        sub, "carry", _carry,
        help="carry the payload beyond its modules' reach: moves and relocations (or glides), "
             "planned",
        description="Plan a sequence of payload moves (along the line to X Y Z) and "
                    "relocations of one module at a time to its sites (with --glide: glides, a "
                    "stack of modules driving to its next sites while it carries), every step with "
                    "--margin inside every cable's bounds, from where the coordinator has the "
                    "payload and the bases now; print it; then make it (the coordinator checks "
                    "each step anew as it begins). Refused, naming the first step that cannot "
                    "be made, when no plan exists. An e-stop holds it; a release goes on.")
    client_options(carry, "operator")
    carry.add_argument("--to", nargs=3, type=finite, required=True, metavar=("X", "Y", "Z"),
                       help="the payload's goal, m (its COM, world frame)")
    carry.add_argument("--margin", type=finite, default=None, metavar="N",
                       help="the least every tension keeps inside its bounds, N (default 40)")
    carry.add_argument("--plan-only", action="store_true", help="print the plan, move nothing")
    carry.add_argument("--glide", action="store_true",
                       help="walk the payload by glides: stacks of modules drive to their next "
                            "sites while they carry, the payload going with them")
    _wait_options(carry, "follow it step by step until it is done; exit 1 if it fails",
                  "the plan's time plus 60 s")


def _carry(args: argparse.Namespace) -> int:
    """carry: plan here (a plan takes up to seconds), print it, make it."""
    from co3mandr.rig.client import ClientError, RigClient

    rig = load(args)
    with RigClient(rig.name, args.connect,
                   security=security(args, rig, "operator")) as client:
        try:
            plan = client.carry_plan(rig, args.to, args.margin, glide=args.glide)
            print("\n".join(plan.lines()), flush=True)
            if not plan.ok:
                raise CliError(f"no plan: {plan.reason}", FAILED)
            if args.plan_only:
                return 0
            reply = client.send("carry", {"steps": [s.args() for s in plan.steps],
                                          "margin": plan.margin})
            print(reply.message, flush=True)
            if not args.wait:
                return 0
            outcome = client.follow_carry(plan.time, args.timeout,
                                          on_step=lambda words: print(f"  {words}",
                                                                      flush=True))
        except ClientError as exc:
            raise CliError(str(exc), FAILED) from None
    if not outcome.ok:
        raise CliError(outcome.message, FAILED)
    print(outcome.message)
    return 0


def _wait_options(p: argparse.ArgumentParser, follows: str, default: str,
                  of: str = " of the rig's time") -> None:
    """``--wait`` (``follows``: what it does) and its ``--timeout`` (``default``: in words)."""
    p.add_argument("--wait", action="store_true", help=follows)
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help=f"give up waiting after S seconds{of} (default: {default})")


def _relocate(args: argparse.Namespace) -> int:
    """relocate: the site by its x and y among the module's sites; --wait follows it."""
    from co3mandr.rig.client import ClientError, RigClient

    rig = load(args)
    if args.module not in rig.module_ids:
        raise CliError(f"no module {args.module} in rig {rig.name} "
                       f"(modules: {', '.join(rig.module_ids)})")
    mobility = rig.module(args.module).mobility
    if mobility is None:
        raise CliError(f"module {args.module} has no mobile base in {rig.name}'s rig file")
    sites = [s for s in mobility.sites if math.dist(s[:2], args.to) <= 0.05]
    if not sites:
        raise CliError(f"({args.to[0]:g}, {args.to[1]:g}) is not one of module "
                       f"{args.module}'s sites: " + "; ".join(
                           f"({s[0]:g}, {s[1]:g})" for s in mobility.sites))
    heading = None if args.heading is None else math.radians(args.heading)
    with RigClient(rig.name, args.connect,
                   security=security(args, rig, "operator")) as client:
        try:
            outcome = client.relocate(
                args.module, sites[0], heading, args.margin, args.wait, args.timeout,
                on_phase=lambda phase: print(f"  {args.module}: {phase}", flush=True),
                on_accept=lambda reply: print(reply.message, flush=True))
        except ClientError as exc:
            raise CliError(str(exc), FAILED) from None
    if not outcome.ok:
        raise CliError(outcome.message, FAILED)
    if args.wait:
        print(outcome.message)
    return 0


def _motions(actions: SubParsers) -> None:
    def add(name: str, help_text: str, description: str) -> argparse.ArgumentParser:
        p = command(actions, name, _motion, f"coordinator {name}", help=help_text,
                    description=description)
        client_options(p)
        return p

    def wait(p: argparse.ArgumentParser) -> None:
        _wait_options(p, "follow the payload until it arrives (within the rig's position "
                         "tolerance), print the error; exit 1 if it fails or times out",
                      "the expected time plus 15 s", "")

    def speed(p: argparse.ArgumentParser) -> None:
        p.add_argument("--speed", type=finite, default=None, metavar="V",
                       help="top speed, m/s (default and most: the rig's control.max_speed)")

    goto = add("goto", "move the payload in a straight line to a pose",
               "Move the payload's COM in a straight line to X Y Z (m, world frame) and, on a "
               "6-DoF rig, turn it to --rpy; refused outside the workspace.")
    for axis in "XYZ":
        goto.add_argument(axis.lower(), type=finite, metavar=axis,
                          help=f"{axis.lower()} of the COM, m (world frame)")
    goto.add_argument("--rpy", nargs=3, type=finite, default=None, metavar=("R", "P", "Y"),
                      help="roll, pitch, yaw, rad (default: keep the orientation)")
    goto.add_argument("--degrees", action="store_true", help="--rpy is in degrees")
    speed(goto)
    wait(goto)
    path = add("path", "follow a square or a list of waypoints",
               "Follow a square (centred on where the payload is, in the rig's plane) or the "
               "waypoints of a CSV file (x,y,z[,roll,pitch,yaw] per row; m, rad), stopping at "
               "each; refused if any pose along it is outside the workspace.")
    shape = path.add_mutually_exclusive_group(required=True)
    shape.add_argument("--square", type=finite, default=None, metavar="SIZE",
                       help="side of the square, m")
    shape.add_argument("--file", default=None, metavar="WAYPOINTS.csv")
    path.add_argument("--plane", choices=["xz", "xy", "yz"], default=None,
                      help="the square's plane (default: xz on a planar rig, else xy)")
    path.add_argument("--loops", type=int, default=1, metavar="N")
    speed(path)
    wait(path)
    jog = add("jog", "move the payload at a velocity for a while",
              "Teleoperate by velocity: renew a jog of VX VY VZ (m/s) every 0.1 s for "
              "--seconds, then stop and hold. If this client dies the payload stops within "
              "the jog's 300 ms.")
    for axis in "XYZ":
        jog.add_argument(f"v{axis.lower()}", type=finite, metavar=f"V{axis}",
                         help=f"velocity along {axis.lower()}, m/s")
    jog.add_argument("--angular", nargs=3, type=finite, default=None,
                     metavar=("WX", "WY", "WZ"), help="angular velocity, rad/s (6-DoF rigs)")
    jog.add_argument("--seconds", type=float, default=1.0, metavar="S")
    amplify = add("amplify", "force amplification on (or --off)",
                  "Let an operator push the payload around while the rig carries its weight: "
                  "the payload follows the external force through an admittance.")
    amplify.add_argument("--off", action="store_true", help="stop amplifying and hold")
    amplify.add_argument("--mass", type=finite, default=None, metavar="KG",
                         help="virtual mass (default: the rig file's amplify.mass)")
    amplify.add_argument("--damping", type=finite, default=None, metavar="NS_PER_M",
                         help="virtual damping, N s/m (default: the rig file's)")
    add("hold", "hold the payload where its reference is", "Hold the current pose.")
    add("stop", "decelerate and hold", "Decelerate at the rig's acceleration limit, then "
        "hold.")


def _run(args: argparse.Namespace) -> int:
    import asyncio

    from coordinator.service import run_coordinator

    rig = load(args)
    secured = security(args, rig, "coordinator")
    setup_process(args, "coordinator")
    return asyncio.run(run_coordinator(rig, args.listen, args.connect, args.config,
                                       args.duration, args.backend, args.pose_source,
                                       args.qp_rate, secured, args.clock))


def _status(args: argparse.Namespace) -> int:
    from co3mandr.rig.status import watch

    rig = load(args)
    return watch(rig.name, args.connect, args.live, args.json, args.timeout,
                 security(args, rig, "observer"))


def _arguments(args: argparse.Namespace) -> dict[str, object]:
    """The OperatorCommand arguments of a motion subcommand."""
    out: dict[str, object] = {}
    if getattr(args, "speed", None) is not None:
        out["speed"] = args.speed
    if args.action == "goto":
        out["position"] = [args.x, args.y, args.z]
        if args.rpy is not None:
            out["rpy"] = [math.radians(a) if args.degrees else a for a in args.rpy]
    elif args.action == "path":
        if args.square is not None:
            out["square"] = args.square
            if args.plane:
                out["plane"] = args.plane
        else:
            from co3mandr.rig.client import read_waypoints

            try:
                out["waypoints"] = read_waypoints(args.file)
            except ValueError as exc:
                raise CliError(str(exc)) from None
        out["loops"] = args.loops
    elif args.action == "amplify":
        out["on"] = not args.off
        if args.mass is not None:
            out["mass"] = args.mass
        if args.damping is not None:
            out["damping"] = args.damping
    return out


def _motion(args: argparse.Namespace) -> int:
    """goto, path, jog, amplify, hold, stop: send the command; --wait follows it."""
    from co3mandr.rig.client import ClientError, RigClient

    rig = load(args)
    arguments = _arguments(args)  # a bad waypoint file is said before anything connects
    with RigClient(rig.name, args.connect,
                   security=security(args, rig, "operator")) as client:
        try:
            if args.action == "jog":
                return _jog(client, args)
            reply = client.send(args.action, arguments)
            print(reply.message, flush=True)
            if not getattr(args, "wait", False):
                return 0
            t0 = time.monotonic()
            outcome = client.follow_reply(reply, args.timeout)
        except ClientError as exc:
            raise CliError(str(exc), FAILED) from None
    errors = ""
    if not math.isnan(outcome.position_error):
        errors = (f": position error {outcome.position_error * 1000:.1f} mm, orientation "
                  f"error {math.degrees(outcome.orientation_error):.2f} deg")
    took = f" after {time.monotonic() - t0:.1f} s"
    if not outcome.ok:
        raise CliError(f"failed{took}: {outcome.message}{errors}", FAILED)
    print(f"arrived{took}{errors}")
    return 0


def _jog(client: RigClient, args: argparse.Namespace) -> int:
    velocity = [args.vx, args.vy, args.vz]
    late: list[str] = []

    def warn(words: str) -> None:
        if not late:  # said once, counted at the end
            print(f"warning: {words}", file=sys.stderr, flush=True)
        late.append(words)

    status = client.jog(velocity, args.seconds, args.angular, on_start=lambda _: print(
        f"jogging at {velocity} m/s for {args.seconds:g} s", flush=True), on_late=warn)
    if len(late) > 1:
        print(f"warning: {len(late)} renewals came after their jog had lapsed",
              file=sys.stderr)
    if status is not None:
        p = status.position
        print(f"stopped at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m")
    return 0


