"""The ``co3mandr`` command: a dispatcher over one module per command group, each holding its
parsers and its handlers side by side (python-can's tool modules, dora's one file per
command). Each handler imports what it needs only when it runs, so ``co3mandr --help`` is quick
and a module computer without scipy can still run its agent.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from co3mandr.cli import (
    bench,
    calibrate,
    certs,
    coordinator,
    docs,
    experiment,
    hw,
    launch,
    operator,
    processes,
    runs,
    statics,
)
from co3mandr.cli.common import DEFAULT_PORT, USAGE, CliError, Handler

GROUPS = (statics, bench, processes, coordinator, operator, launch, hw, calibrate, certs, runs,
          experiment, docs)
"""The command groups, in the order ``--help`` lists them."""


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = argparse.ArgumentParser(
        prog="co3mandr",
        description="Control software for modular cable-driven robots (Co3MaNDR).")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for group in GROUPS:
        group.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``co3mandr`` console command: :func:`run`, then leave at once if a
    zenoh session's close is still pending."""
    import signal

    # Ctrl-C raises KeyboardInterrupt even when this process was started with SIGINT ignored
    # (a background job of a shell inherits that, and Python then leaves it ignored)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    code = run(argv)
    _exit_if_a_close_is_pending(code)
    return code


def run(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv``, run its handler and return the exit code; a :class:`CliError` (or a
    bad rig file, or a session that cannot open) is one line on stderr that names the
    command. Usage errors and ``--help`` leave through argparse's SystemExit."""
    from co3mandr.shipped import missing_rig
    from runtime.session import SessionError, endpoint
    from schemas.errors import RigError

    args = build_parser().parse_args(argv)
    if getattr(args, "rig", None) and not Path(args.rig).is_file():
        print(f"co3mandr {args.where}: {missing_rig(args.rig)}", file=sys.stderr)
        return USAGE
    if "connect" in args and args.connect is None:  # a client's default: this machine's rig
        args.connect = [endpoint(DEFAULT_PORT, protocol="quic" if args.tls else "tcp")]
    handler: Handler = args.handler
    try:
        code = handler(args)
    except CliError as exc:
        print(f"co3mandr {args.where}: {exc}", file=sys.stderr)
        code = exc.code
    except (RigError, SessionError) as exc:
        print(f"co3mandr {args.where}: {exc}", file=sys.stderr)
        code = USAGE
    except KeyboardInterrupt:
        code = 130
    return code


def _exit_if_a_close_is_pending(code: int) -> None:
    """Leave at once when a zenoh session's close still runs on its thread (see
    :func:`runtime.bridge.close_pending`), with ``code``, the output flushed."""
    import logging
    import os

    from runtime.bridge import close_pending

    if close_pending():
        sys.stdout.flush()
        sys.stderr.flush()
        logging.shutdown()
        os._exit(code)


if __name__ == "__main__":
    sys.exit(main())
