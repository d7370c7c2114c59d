"""``co3mandr sim``, ``co3mandr agent`` and ``co3mandr router``: the rig's processes (the
coordinator's is ``coordinator run``, with its group)."""

from __future__ import annotations

import argparse

from co3mandr.cli.common import (
    CliError,
    SubParsers,
    clock_option,
    command,
    load,
    module_list,
    option,
    process_options,
    security,
    setup_process,
    stop_on_signals,
    unknown_module,
)


def hardware_names() -> str:
    """The registered hardware backends, for help texts."""
    from agents.backends import HARDWARE

    return ", ".join(HARDWARE.names())


def _drive(text: str) -> tuple[str, str, str]:
    module_id, sep, rest = text.partition("=")
    protocol, at, channel = rest.partition("@")
    if not sep or not at or protocol not in ("mit", "odrive") or not channel.startswith("udp/"):
        raise argparse.ArgumentTypeError(f"{text!r} is not MODULE=mit|odrive@udp/HOST:PORT")
    return module_id.strip(), protocol, channel


def register(sub: SubParsers) -> None:
    """Add ``sim``, ``agent`` and ``router``."""
    sim = command(sub, "sim", _sim, help="the simulated world, as a process",
                  description="Step the rig's world model in real time at the sim rate, "
                              "publish each module's sensor frames and the true payload pose, "
                              "and take each module's actuator commands.")
    process_options(sim)
    clock_option(sim)
    sim.add_argument("--seed", type=int, default=0, help="seed of the sensor noise")
    sim.add_argument("--link", default="udp/127.0.0.1:0", metavar="ENDPOINT",
                     help="UDP endpoint of the simulated hardware bus, where agents send their "
                          "commands and get their frames (default: a free port on 127.0.0.1, "
                          "answered on co3mandr/<rig>/sim/link)")
    sim.add_argument("--drive", type=_drive, action="append", default=[],
                     metavar="MODULE=mit|odrive@udp/HOST:PORT",
                     help="emulate MODULE's CAN drive (MIT protocol or ODrive CANSimple) and "
                          "its sensor node on a co3mandr-udp CAN bus listening there; "
                          "repeatable")
    sim.add_argument("--plant", type=_plant, action="append", default=[],
                     metavar="MODULE=FAULT",
                     help="plant a fault in MODULE's emulated drive or sensor node, for the "
                          "bring-up tools to find: reversed-motor, load-cell-sign, "
                          "watchdog-off, drive-error; or put it on the bench: slack-cable "
                          "(unhooked), tied-cable (the payload held), hanging-mass (the "
                          "payload hanging from its cable alone); repeatable")

    agent = command(sub, "agent", _agent, help="one module's agent (its tension loop)",
                    description="Run one module: its 1 kHz tension loop on its hardware's "
                                "frames, its state, liveliness token and info, and the modes "
                                "and safety rules of the design.")
    process_options(agent)
    clock_option(agent)
    agent.add_argument("--module", required=True, type=module_list, metavar="ID[,ID...]",
                       help="module id in the rig; several (a stack on one computer) each get "
                            "their own tension loop, state, token and mode in this process")
    agent.add_argument("--hardware", default=None, metavar="NAME",
                       help="hardware backend (default: the rig file's; registered: "
                            f"{hardware_names()}; a lab's own from the entry-point group "
                            "co3mandr.hardware)")
    agent.add_argument("--hardware-option", type=option, action="append", default=[],
                       metavar="KEY=VALUE",
                       help="a backend option over the rig file's hardware_options (sim: "
                            "link=udp/127.0.0.1:PORT, default: ask the sim); repeatable")

    router = command(sub, "router", _router, help="a zenoh router for a rig across machines",
                     description="Run a zenoh router (no zenohd binary is packaged) that "
                                 "module computers and the coordinator connect to.")
    process_options(router, rig=False)


def _plant(text: str) -> tuple[str, str]:
    module, sep, fault = text.partition("=")
    if not sep or not module or not fault:
        raise argparse.ArgumentTypeError(f"{text!r} is not MODULE=FAULT")
    return module, fault


def _sim(args: argparse.Namespace) -> int:
    import asyncio

    from sim.service import run_sim

    rig = load(args)
    for module_id, _, _ in args.drive:
        try:
            rig.module(module_id)
        except KeyError as exc:
            raise unknown_module(exc, "--drive") from None
    setup_process(args, "sim")
    try:
        return asyncio.run(run_sim(rig, args.listen, args.connect, args.config, args.duration,
                                   args.seed, args.link, args.drive,
                                   security(args, rig, "sim"), args.clock, args.plant))
    except ValueError as exc:
        raise CliError(str(exc)) from None
    except OSError as exc:
        raise CliError(f"cannot open the link {args.link}: {exc.strerror or exc}") from None


def _agent(args: argparse.Namespace) -> int:
    import asyncio

    from agents.backends import HARDWARE
    from agents.service import run_agent
    from runtime.security import agent_role

    rig = load(args)
    try:
        specs = [rig.module(m) for m in args.module]
    except KeyError as exc:
        raise unknown_module(exc) from None
    if len(set(args.module)) != len(args.module):
        raise CliError("--module names a module twice")
    for spec in specs:
        backend = args.hardware or spec.hardware
        if backend not in HARDWARE:
            raise CliError(f"unknown hardware backend {backend!r} (module {spec.id}); "
                           f"known: {', '.join(HARDWARE.names())}")
    try:
        role = agent_role(rig, args.module) if args.tls else ""
    except ValueError as exc:
        raise CliError(str(exc)) from None
    secured = security(args, rig, role)
    setup_process(args, "agent-" + "+".join(s.id for s in specs))
    try:
        return asyncio.run(run_agent(rig, [s.id for s in specs], args.hardware, args.listen,
                                     args.connect, args.config, args.duration,
                                     dict(args.hardware_option), secured, args.clock))
    except ValueError as exc:
        raise CliError(str(exc)) from None


def _router(args: argparse.Namespace) -> int:
    from runtime.session import open_session

    secured = None
    if args.tls:
        if not args.rig:
            raise CliError("--tls needs --rig (access control is the rig's)")
        secured = security(args, load(args), "router")
    setup_process(args, "router")
    session = open_session(args.listen, args.connect, mode="router", config_file=args.config,
                           security=secured)
    stop = stop_on_signals()
    print(f"zenoh router listening on {', '.join(args.listen)}", flush=True)
    stop.wait(args.duration)
    session.close()
    return 0
