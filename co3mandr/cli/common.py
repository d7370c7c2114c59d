"""What every command group shares: the one error type, the argument types, the options
declared once (a process's, a client's, ``--rig``, ``--tls``), and the small steps every
process or client takes (its security, its logging, its stop on a signal)."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from co3mandr.shipped import rig_path

if TYPE_CHECKING:
    import threading

    from runtime.security import Security
    from schemas.rig import Rig

DEFAULT_PORT = 7447
USAGE, FAILED, INFEASIBLE = 2, 1, 3
"""Exit codes: bad input or usage, a command that failed, a wrench the modules cannot make."""

Handler = Callable[[argparse.Namespace], int]
SubParsers = argparse._SubParsersAction


class CliError(Exception):
    """A command that cannot go on: the dispatcher prints ``co3mandr <command>: <message>`` on
    one line and exits with ``code`` (:data:`USAGE` by default, :data:`FAILED`)."""

    def __init__(self, message: str, code: int = USAGE) -> None:
        super().__init__(message)
        self.code = code


def command(sub: SubParsers, name: str, handler: Handler, where: str | None = None,
            **kwargs: object) -> argparse.ArgumentParser:
    """Add subcommand ``name`` run by ``handler``; ``where`` names it in error messages
    (default ``name``; ``coordinator goto`` for an action of a group)."""
    parser: argparse.ArgumentParser = sub.add_parser(name, **kwargs)  # type: ignore[arg-type]
    parser.set_defaults(handler=handler, where=where or name)
    return parser


# --------------------------------------------------------------------------- argument types


def module_list(text: str) -> list[str]:
    """``ID,ID,...``: module ids."""
    ids = [part.strip() for part in text.split(",") if part.strip()]
    if not ids:
        raise argparse.ArgumentTypeError("expected module ids separated by commas")
    return ids


def finite(text: str) -> float:
    """A finite number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not finite")
    return value


def endpoints(text: str) -> list[str]:
    """``ENDPOINT,...``: zenoh endpoints like ``tcp/127.0.0.1:7447``."""
    items = [part.strip() for part in text.split(",") if part.strip()]
    for item in items:
        if "/" not in item:
            raise argparse.ArgumentTypeError(f"{item!r} is not a zenoh endpoint like "
                                             "tcp/127.0.0.1:7447")
    return items


def option(text: str) -> tuple[str, object]:
    """``KEY=VALUE``, the value an int or float where it reads as one."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"{text!r} is not KEY=VALUE")
    parsed: object = value
    for kind in (int, float):
        try:
            parsed = kind(value)
            break
        except ValueError:
            continue
    return key.strip(), parsed


# --------------------------------------------------------------------------- shared options


def rig_option(p: argparse.ArgumentParser, required: bool = True,
               help_text: str = "rig file (TOML)") -> None:
    """``--rig FILE``: a rig file's path or a shipped rig's name
    (:func:`co3mandr.shipped.rig_path`)."""
    p.add_argument("--rig", required=required, type=rig_path, metavar="FILE|NAME",
                   help=f"{help_text}, or a shipped rig's name (paper-planar4, ...)")


def tls_option(p: argparse.ArgumentParser, role_default: str | None = None) -> None:
    """``--tls DIR`` (and, for a client, ``--tls-role``: ``role_default`` says whose
    certificate it presents by default)."""
    p.add_argument("--tls", default=None, metavar="DIR",
                   help="a secured rig: TLS with mutual authentication and access control, "
                        "with the certificates `co3mandr certs make` wrote to DIR (every "
                        "endpoint quic/HOST:PORT or tls/HOST:PORT)")
    if role_default is not None:
        p.add_argument("--tls-role", default=None, metavar="ROLE",
                       help=f"with --tls, whose certificate to present (default {role_default})")


CLOCK_HELP = ("what the rig steps on: wall (real time) or sim (the sim's time, "
              "in lockstep: a simulated or emulated rig keeps its 1 kHz loops and its QP rate "
              "in its own time however slow the machine, and runs slower than real time when "
              "it must)")


def clock_option(p: argparse.ArgumentParser, default: str = "wall") -> None:
    """``--clock wall|sim``."""
    from schemas.link import CLOCKS

    p.add_argument("--clock", default=default, choices=CLOCKS,
                   help=f"{CLOCK_HELP}; default {default}")


def process_options(p: argparse.ArgumentParser, rig: bool = True) -> None:
    """The options of a rig process (sim, agent, coordinator, router)."""
    rig_option(p, rig, "rig file (TOML)" if rig else
               "rig file (TOML): with --tls, whose access control to enforce")
    tls_option(p)
    p.add_argument("--listen", type=endpoints, default=[], metavar="ENDPOINT,...",
                   help="zenoh endpoints to listen on, e.g. tcp/127.0.0.1:7448")
    p.add_argument("--connect", type=endpoints, default=[], metavar="ENDPOINT,...",
                   help="zenoh endpoints to connect to, e.g. tcp/127.0.0.1:7447")
    p.add_argument("--config", default=None, metavar="FILE",
                   help="zenoh JSON5 configuration (deploy/zenoh/); --listen/--connect "
                        "override its endpoints")
    p.add_argument("--realtime", action="store_true",
                   help="real-time priority (SCHED_RR) and locked memory where permitted")
    duration_option(p, "stop after S seconds (default: run until Ctrl-C)")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])


def client_options(p: argparse.ArgumentParser, role_default: str = "operator for commands, "
                   "observer for status", rig: bool = True) -> None:
    """The options of a tool that talks to a running rig (its default endpoint: this
    machine's launched rig, set by the dispatcher)."""
    rig_option(p, rig)
    p.add_argument("--connect", type=endpoints, default=None, metavar="ENDPOINT,...",
                   help="the rig's endpoint (default tcp/127.0.0.1:7447, with --tls "
                        "quic/127.0.0.1:7447)")
    tls_option(p, role_default)


def duration_option(p: argparse.ArgumentParser, help_text: str | None = None) -> None:
    """``--duration S``."""
    p.add_argument("--duration", type=float, default=None, metavar="S", help=help_text)


def out_option(p: argparse.ArgumentParser, required: bool = True, metavar: str = "DIR",
               help_text: str | None = None) -> None:
    """``--out PATH``."""
    p.add_argument("--out", required=required, default=None, metavar=metavar, help=help_text)


# --------------------------------------------------------------------------- shared steps


def load(args: argparse.Namespace) -> Rig:
    """The rig file of ``--rig`` (a bad one is a :class:`schemas.errors.RigError`)."""
    from schemas.rigfile import load_rig

    return load_rig(args.rig)


def security(args: argparse.Namespace, rig: Rig, role: str) -> Security | None:
    """The process's or client's part in a secured rig (``--tls``; a client's ``--tls-role``
    over ``role``), or None; CliError saying what is missing."""
    from runtime.security import Security

    if not getattr(args, "tls", None):
        return None
    role = getattr(args, "tls_role", None) or role
    try:
        found = Security(Path(args.tls), role, rig)
        found.check([*getattr(args, "listen", []), *args.connect])
    except (FileNotFoundError, KeyError, ValueError) as exc:
        raise CliError(str(exc.args[0])) from None
    return found


def setup_process(args: argparse.Namespace, what: str) -> None:
    """A rig process's logging (named ``what``), its stack dump on SIGUSR1 and, with
    ``--realtime``, its scheduling."""
    import faulthandler
    import logging
    import signal

    faulthandler.register(signal.SIGUSR1, all_threads=True)  # kill -USR1 PID: dump stacks
    logging.basicConfig(level=getattr(logging, args.log_level.upper()),
                        format=f"%(asctime)s {what} %(levelname)s %(message)s")
    if args.realtime:
        from runtime.realtime import enable_realtime

        for warning in enable_realtime():
            logging.getLogger("co3mandr").warning("--realtime: %s", warning)


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM (a tool's clean stop)."""
    import signal
    import threading

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop


def unknown_module(exc: KeyError, flag: str = "") -> CliError:
    """A rig's KeyError for a module it does not have, as bad input."""
    return CliError((f"{flag}: " if flag else "") + str(exc.args[0]))
