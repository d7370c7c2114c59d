"""``co3mandr record|replay|view|plot``: runs kept, played back and seen."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from co3mandr.cli.common import (
    DEFAULT_PORT,
    CliError,
    SubParsers,
    client_options,
    command,
    duration_option,
    endpoints,
    load,
    out_option,
    security,
    stop_on_signals,
)


def register(sub: SubParsers) -> None:
    """Add ``record``, ``replay``, ``view`` and ``plot``."""
    record = command(
        sub, "record", _record, help="record a rig's wire into an MCAP file",
        description="Record every message on co3mandr/<rig>/** into an MCAP file: a channel "
                    "per key, each message as JSON with its JSON Schema, the rig file attached, "
                    "the version and command line as metadata (Foxglove opens it). Ctrl-C or "
                    "--duration ends it. --recover rewrites a cut-off recording as a whole file.")
    client_options(record, "observer", rig=False)
    out_option(record, required=False, metavar="RUN.mcap")
    duration_option(record)
    record.add_argument("--recover", default=None, metavar="RUN.mcap",
                        help="read a cut-off recording up to its last chunk and write it "
                             "whole to --out (default RUN.recovered.mcap)")

    replay = command(
        sub, "replay", _replay, help="publish a recording back onto zenoh",
        description="Publish every message of an MCAP recording on its key, with its "
                    "original timing (--speed scales it), listening on 127.0.0.1:--port: "
                    "coordinator status, the live view and any client see the recorded rig.")
    replay.add_argument("file", metavar="RUN.mcap")
    replay.add_argument("--speed", type=float, default=1.0)
    replay.add_argument("--port", type=int, default=DEFAULT_PORT,
                        help="127.0.0.1 port where clients connect (default 7447)")
    replay.add_argument("--connect", type=endpoints, default=[], metavar="ENDPOINT,...",
                        help="also connect to these endpoints")
    replay.add_argument("--wait", type=float, default=5.0, metavar="S",
                        help="wait up to S seconds for a subscriber of every recorded key "
                             "before starting (default 5)")

    view = command(
        sub, "view", _view, help="the rig live in Foxglove (WebSocket)",
        description="Serve Foxglove's WebSocket protocol: a 3D scene of the frame, modules, "
                    "cables coloured by tension, the payload at its estimate and target, the "
                    "operator's force when amplifying; channels of tensions, modes and QP rate "
                    "for plot panels. deploy/foxglove/paper-planar4.json is a layout for it.")
    client_options(view, "observer")
    view.add_argument("--port", type=int, default=8765, help="WebSocket port (default 8765)")
    view.add_argument("--host", default="127.0.0.1",
                      help="address to serve on (default 127.0.0.1)")
    duration_option(view)

    plot = command(
        sub, "plot", _plot, help="PNG plots and a summary of a recorded run",
        description="Plot a recording (co3mandr record): each module's measured and "
                    "commanded tension, the payload's position and its target, the modes, the "
                    "QP rate and cycle time, and summary.md.")
    plot.add_argument("file", metavar="RUN.mcap")
    out_option(plot)


def _record(args: argparse.Namespace) -> int:
    import shlex

    from co3mandr.runs.record import read_run, recover, run_record
    from runtime.session import open_session

    if args.recover:
        source = Path(args.recover)
        out = Path(args.out) if args.out else source.with_suffix(".recovered.mcap")
        try:
            run = recover(source, out)
        except (OSError, ValueError) as exc:
            raise CliError(f"--recover: {exc}") from None
        print(f"{len(run.messages)} messages on {len({m[1] for m in run.messages})} keys "
              f"recovered from {source}" + ("" if run.complete else " (it was cut off)")
              + f" into {out}")
        return 0
    if not args.rig or not args.out:
        raise CliError("--rig and --out are needed (or --recover FILE)")
    rig = load(args)
    secured = security(args, rig, "observer")
    stop = stop_on_signals()
    session = open_session([], args.connect, security=secured)
    try:
        recorder = run_record(session, rig.name, Path(args.rig), Path(args.out),
                              shlex.join(sys.argv), args.duration, stop)
    except FileExistsError as exc:
        raise CliError(f"--out: {exc}") from None
    finally:
        session.close()
    print(f"{args.out}: {recorder.summary()}")
    read_run(Path(args.out))  # it reads back
    return 0


def _read_run(path: str) -> Any:
    """A recording read back, or CliError saying why not."""
    from co3mandr.runs.record import read_run

    try:
        return read_run(Path(path))
    except (OSError, ValueError) as exc:
        raise CliError(str(exc)) from None


def _replay(args: argparse.Namespace) -> int:
    from co3mandr.runs.record import replay
    from runtime.session import endpoint, open_session

    run = _read_run(args.file)
    if args.speed <= 0:
        raise CliError(f"--speed must be > 0, got {args.speed}")
    stop = stop_on_signals()
    where = endpoint(args.port)
    session = open_session([where], args.connect)
    print(f"replaying {len(run.messages)} messages of rig {run.rig_name} from {args.file} at "
          f"{args.speed:g}x on {where}", flush=True)
    try:
        sent = replay(session, run, args.speed, stop, args.wait)
    finally:
        session.close()
    print(f"{sent} messages replayed")
    return 0


def _view(args: argparse.Namespace) -> int:
    from co3mandr.runs.view import View, run_view
    from runtime.session import open_session

    rig = load(args)
    secured = security(args, rig, "observer")
    stop = stop_on_signals()
    session = open_session([], args.connect, security=secured)
    try:
        view = View(rig, session, args.port, args.host)
    except RuntimeError as exc:
        session.close()
        raise CliError(f"cannot serve on {args.host}:{args.port}: {exc}") from None
    print(f"Foxglove live view of rig {rig.name} on ws://{args.host}:{view.port} (open it in "
          f"Foxglove: Open connection, Foxglove WebSocket)", flush=True)
    try:
        run_view(view, stop, args.duration)
    finally:
        view.close()
        session.close()
    return 0


def _plot(args: argparse.Namespace) -> int:
    from co3mandr.runs.plots import plot_run

    run = _read_run(args.file)
    try:
        written = plot_run(run, Path(args.out))
    except OSError as exc:
        raise CliError(f"--out {args.out}: {exc.strerror or exc}") from None
    print(f"{len(written)} files in {args.out}: " + ", ".join(p.name for p in written))
    return 0
