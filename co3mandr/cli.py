"""The ``co3mandr`` command and its subcommands.

Each subcommand imports what it needs only when it runs, so ``co3mandr --help`` is quick and a
module computer without scipy can still run its agent.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from runtime.session import SessionError
from schemas.errors import RigError

if TYPE_CHECKING:
    import threading

    from co3mandr.client import RigClient
    from runtime.security import Security
    from schemas.rig import Rig

DEFAULT_PORT = 7447

Handler = Callable[[argparse.Namespace], int]


def _module_list(text: str) -> list[str]:
    ids = [part.strip() for part in text.split(",") if part.strip()]
    if not ids:
        raise argparse.ArgumentTypeError("expected module ids separated by commas")
    return ids


def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not finite")
    return value


# --------------------------------------------------------------------------- solve


def _cmd_solve(args: argparse.Namespace) -> int:
    import numpy as np

    from coordinator.geometry import GeometryError
    from coordinator.statics import rig_solver, solve_at_pose
    from schemas.frames import rpy_to_matrix
    from schemas.rig import DOF_NAMES, load_rig

    rig = load_rig(args.rig)
    try:
        solution = solve_at_pose(rig, args.position, rpy_to_matrix(args.rpy), args.wrench,
                                 args.modules, rig_solver(rig, args.backend))
    except KeyError as exc:
        raise SystemExit(f"co3mandr solve: {exc.args[0]}") from None
    except (GeometryError, ValueError) as exc:
        raise SystemExit(f"co3mandr solve: at position {args.position}: {exc}") from None
    r = solution.result
    rows = [DOF_NAMES[i] for i in rig.dof]
    if args.json:
        print(json.dumps({
            "rig": rig.name, "position": list(args.position), "rpy": list(args.rpy),
            "modules": list(solution.modules),
            "tensions": dict(zip(solution.modules, r.tensions.round(6).tolist(), strict=True)),
            "dof": rows, "wrench_des": dict(zip(rows, solution.wrench_des[list(rig.dof)].tolist(),
                                                strict=True)),
            "wrench": dict(zip(rows, r.wrench.tolist(), strict=True)),
            "residual": dict(zip(rows, r.residual.tolist(), strict=True)),
            "feasible": r.feasible, "status": r.status, "objective": r.objective,
            "solve_us": r.solve_us,
        }, indent=2))
        return 0
    print(f"rig {rig.name}: COM at {tuple(args.position)} m, rpy {tuple(args.rpy)} rad")
    print(f"{'module':<14}{'tension N':>11}  {'u (unit vector to the module)':>30}")
    for module_id, tension, u in zip(solution.modules, r.tensions, solution.structure[:3].T,
                                     strict=True):
        print(f"{module_id:<14}{tension:>11.2f}  {np.array2string(u, precision=3):>30}")
    print(f"{'dof':<6}{'desired':>11}{'achieved':>11}{'residual':>11}")
    for name, want, got, res in zip(rows, solution.wrench_des[list(rig.dof)], r.wrench,
                                    r.residual, strict=True):
        print(f"{name:<6}{want:>11.2f}{got:>11.2f}{res:>11.3f}")
    verdict = "feasible" if r.feasible else "NOT feasible (best effort)"
    print(f"{verdict}; status {r.status}; solve {r.solve_us:.0f} us")
    return 0 if r.feasible else 3


# --------------------------------------------------------------------------- bench


def _cmd_bench_qp(args: argparse.Namespace) -> int:
    from co3mandr.bench_qp import bench_qp, format_rows

    rows = bench_qp(sizes=args.sizes, steps=args.steps, reference_steps=args.reference_steps,
                    backends=args.backends)
    print(format_rows(rows))
    return 0


# --------------------------------------------------------------------------- processes


def _setup_process(args: argparse.Namespace, what: str) -> None:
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


def _security(args: argparse.Namespace, rig: Rig, role: str, what: str) -> Security | None:
    """The process's or client's part in a secured rig (``--tls``; a client's
    ``--tls-role`` over ``role``), or None; exits saying what is missing."""
    from runtime.security import Security

    if not getattr(args, "tls", None):
        return None
    role = getattr(args, "tls_role", None) or role
    try:
        security = Security(Path(args.tls), role, rig)
        security.check([*getattr(args, "listen", []), *args.connect])
    except (FileNotFoundError, KeyError, ValueError) as exc:
        raise SystemExit(f"co3mandr {what}: {exc.args[0]}") from None
    return security


def _cmd_sim(args: argparse.Namespace) -> int:
    import asyncio

    from schemas.rig import load_rig
    from sim.service import run_sim

    rig = load_rig(args.rig)
    for module_id, _, _ in args.drive:
        try:
            rig.module(module_id)
        except KeyError as exc:
            raise SystemExit(f"co3mandr sim: --drive: {exc.args[0]}") from None
    _setup_process(args, "sim")
    try:
        return asyncio.run(run_sim(rig, args.listen, args.connect, args.config, args.duration,
                                   args.seed, args.link, args.drive,
                                   _security(args, rig, "sim", "sim")))
    except ValueError as exc:
        raise SystemExit(f"co3mandr sim: {exc}") from None
    except OSError as exc:
        raise SystemExit(f"co3mandr sim: cannot open the link {args.link}: "
                         f"{exc.strerror or exc}") from None


def _cmd_agent(args: argparse.Namespace) -> int:
    import asyncio

    from agents.hardware import HARDWARE
    from agents.service import run_agent
    from runtime.security import agent_role
    from schemas.rig import load_rig

    rig = load_rig(args.rig)
    try:
        specs = [rig.module(m) for m in args.module]
    except KeyError as exc:
        raise SystemExit(f"co3mandr agent: {exc.args[0]}") from None
    if len(set(args.module)) != len(args.module):
        raise SystemExit("co3mandr agent: --module names a module twice")
    for spec in specs:
        backend = args.hardware or spec.hardware
        if backend not in HARDWARE:
            raise SystemExit(f"co3mandr agent: unknown hardware backend {backend!r} "
                             f"(module {spec.id}); known: {', '.join(HARDWARE.names())}")
    try:
        role = agent_role(rig, args.module) if args.tls else ""
    except ValueError as exc:
        raise SystemExit(f"co3mandr agent: {exc}") from None
    security = _security(args, rig, role, "agent")
    _setup_process(args, "agent-" + "+".join(s.id for s in specs))
    try:
        return asyncio.run(run_agent(rig, [s.id for s in specs], args.hardware, args.listen,
                                     args.connect, args.config, args.duration,
                                     dict(args.hardware_option), security))
    except ValueError as exc:
        raise SystemExit(f"co3mandr agent: {exc}") from None


def _cmd_coordinator_run(args: argparse.Namespace) -> int:
    import asyncio

    from coordinator.service import run_coordinator
    from schemas.rig import load_rig

    rig = load_rig(args.rig)
    security = _security(args, rig, "coordinator", "coordinator run")
    _setup_process(args, "coordinator")
    return asyncio.run(run_coordinator(rig, args.listen, args.connect, args.config,
                                       args.duration, args.backend, args.pose_source,
                                       args.qp_rate, security))


def _cmd_coordinator_status(args: argparse.Namespace) -> int:
    from co3mandr.status import watch
    from schemas.rig import load_rig

    rig = load_rig(args.rig)
    return watch(rig.name, args.connect, args.live, args.json, args.timeout,
                 _security(args, rig, "observer", "coordinator status"))


def _cmd_estop(args: argparse.Namespace) -> int:
    import time

    from co3mandr.client import RigClient
    from schemas.rig import load_rig

    rig = load_rig(args.rig)
    with RigClient(rig.name, args.connect,
                   security=_security(args, rig, "operator", "estop")) as client:
        time.sleep(0.2)  # let the session meet the rig before the one message goes out
        client.estop(not args.release, args.reason)
    print(f"{'released' if args.release else 'ENGAGED'} e-stop of rig {rig.name}")
    return 0


def _motion_args(args: argparse.Namespace) -> dict[str, object]:
    """The OperatorCommand arguments of a motion subcommand."""
    import math

    action = args.action
    out: dict[str, object] = {}
    if getattr(args, "speed", None) is not None:
        out["speed"] = args.speed
    if action == "goto":
        out["position"] = [args.x, args.y, args.z]
        if args.rpy is not None:
            out["rpy"] = [math.radians(a) if args.degrees else a for a in args.rpy]
    elif action == "path":
        if args.square is not None:
            out["square"] = args.square
            if args.plane:
                out["plane"] = args.plane
        else:
            from co3mandr.client import read_waypoints

            try:
                out["waypoints"] = read_waypoints(args.file)
            except ValueError as exc:
                raise SystemExit(f"co3mandr coordinator path: {exc}") from None
        out["loops"] = args.loops
    elif action == "amplify":
        out["on"] = not args.off
        if args.mass is not None:
            out["mass"] = args.mass
        if args.damping is not None:
            out["damping"] = args.damping
    return out


def _cmd_motion(args: argparse.Namespace) -> int:
    """goto, path, jog, amplify, hold, stop: send the command; --wait follows it."""
    import math
    import time

    from co3mandr.client import ClientError, RigClient
    from schemas.rig import load_rig

    rig = load_rig(args.rig)
    where = f"co3mandr coordinator {args.action}"
    command = _motion_args(args)  # a bad waypoint file is said before anything connects
    with RigClient(rig.name, args.connect,
                   security=_security(args, rig, "operator", where[len("co3mandr "):])
                   ) as client:
        try:
            if args.action == "jog":
                return _jog(client, args, where)
            reply = client.command(args.action, command)
        except ClientError as exc:
            print(f"{where}: {exc}", file=sys.stderr)
            return 1
        if not reply.ok:
            print(f"{where}: refused: {reply.message}", file=sys.stderr)
            return 1
        print(reply.message, flush=True)
        if not getattr(args, "wait", False):
            return 0
        motion = int(reply.data.get("motion", 0))
        duration = float(reply.data.get("duration_s", 0.0))
        t0 = time.monotonic()
        outcome = client.follow(motion, max(duration, 0.0), args.timeout)
        errors = ""
        if not math.isnan(outcome.position_error):
            errors = (f": position error {outcome.position_error * 1000:.1f} mm, orientation "
                      f"error {math.degrees(outcome.orientation_error):.2f} deg")
        took = f" after {time.monotonic() - t0:.1f} s"
        if outcome.ok:
            print(f"arrived{took}{errors}")
            return 0
        print(f"{where}: failed{took}: {outcome.message}{errors}", file=sys.stderr)
        return 1


def _jog(client: RigClient, args: argparse.Namespace, where: str) -> int:
    """Renew a jog every 0.1 s for --seconds, then stop (the payload decelerates and holds)."""
    import time

    command = {"velocity": [args.vx, args.vy, args.vz], "ttl_ms": 300.0}
    if args.angular is not None:
        command["angular_velocity"] = list(args.angular)
    end = time.monotonic() + args.seconds
    first = True
    for _ in range(int(args.seconds / 0.1) + 2):
        reply = client.command("jog", command)
        if not reply.ok:
            print(f"{where}: refused: {reply.message}", file=sys.stderr)
            return 1
        if first:
            print(f"jogging at {command['velocity']} m/s for {args.seconds:g} s", flush=True)
            first = False
        if time.monotonic() + 0.1 >= end:
            break
        time.sleep(0.1)
    client.command("stop")
    status = client.status(1.0)
    if status is not None:
        p = status.position
        print(f"stopped at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m")
    return 0


def _cmd_experiment(args: argparse.Namespace) -> int:

    from rich.progress import Progress, TaskID

    from co3mandr.experiments import LIVE, NAMES, TITLES, _fmt, _rows, run
    from schemas.rig import load_rig

    rig = load_rig(args.rig)
    if args.name == "faults":
        return _faults(args)
    names = list(NAMES) if args.name == "all" else [args.name]
    if args.live and not set(names) & set(LIVE):
        raise SystemExit(f"co3mandr experiment: --live runs {' and '.join(LIVE)} only")
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SystemExit(f"co3mandr experiment: --out {out}: {exc.strerror or exc}") from None
    results = []
    with Progress(transient=False) as bar:
        for name in names:
            live = args.live and name in LIVE
            task = bar.add_task(f"{name} ({'live' if live else 'fast'})", total=1.0)
            def advance(fraction: float, task: TaskID = task) -> None:
                bar.update(task, completed=min(fraction, 1.0))

            try:
                results.append(run(name, rig, out, live, advance))
            except (RuntimeError, ValueError) as exc:
                bar.stop()
                raise SystemExit(f"co3mandr experiment {name}: {exc}") from None
            bar.update(task, completed=1.0)
    for result in results:
        print(f"\n{TITLES[result.name]} -> {out / result.name}/report.md")
        for figure, ours, paper in _rows(result):
            print(f"  {figure:<40} ours {_fmt(ours):>10}   paper {_fmt(paper)}")
    return 0


def _faults(args: argparse.Namespace) -> int:

    from rich.progress import Progress

    from co3mandr.faults import run_faults

    out = Path(args.out)
    with Progress() as bar:
        task = bar.add_task("faults (live)", total=1.0)
        try:
            results = run_faults(args.rig, out, lambda f: bar.update(task, completed=f))
        except RuntimeError as exc:
            raise SystemExit(f"co3mandr experiment faults: {exc}") from None
    print(f"fault scenarios -> {out / 'faults'}/report.md")
    for s in results:
        print(f"  {s.name:<30} detected {s.detected_ms:7.0f} ms  moved "
              f"{s.max_displacement_m * 1000:6.1f} mm  max {s.max_tension_n:5.0f} N  "
              f"{'recovered' if s.recovered else 'NOT recovered'}")
    return 0


def _cmd_certs_make(args: argparse.Namespace) -> int:

    from co3mandr.certs import make_certs
    from runtime.security import roles
    from schemas.rig import load_rig

    rig = load_rig(args.rig)
    try:
        written = make_certs(rig, Path(args.out), args.host)
    except FileExistsError as exc:
        raise SystemExit(f"co3mandr certs make: {exc}") from None
    except OSError as exc:
        raise SystemExit(f"co3mandr certs make: --out {args.out}: {exc.strerror or exc}") \
            from None
    print(f"{len(written)} files in {args.out}: ca.pem, ca.key and a certificate and key for "
          + ", ".join(roles(rig)))
    return 0


def _cmd_workspace(args: argparse.Namespace) -> int:
    from co3mandr.workspace_plot import plot_workspace
    from coordinator.workspace import workspace_map
    from schemas.rig import load_rig

    rig = load_rig(args.rig)
    if args.resolution <= 0.0:
        raise SystemExit("co3mandr workspace: --resolution must be > 0 m")
    if args.payload is not None and args.payload <= 0.0:
        raise SystemExit("co3mandr workspace: --payload must be > 0 kg")
    ws = workspace_map(rig, args.resolution, args.payload, args.level)
    mass = args.payload or rig.payload.mass
    axes = "".join("xyz"[a] for a in ws.axes)
    where = f"the {axes} plane" + (f" at {'xyz'[ws.fixed[0]]} = {ws.fixed[1]:g} m")
    print(f"rig {rig.name}, payload {mass:g} kg, {where}, {ws.in_box.sum()} poses every "
          f"{args.resolution:g} m")
    print(f"  wrench-feasible with every module:    {ws.full_fraction * 100:5.1f} %")
    print(f"  wrench-feasible with any one lost:    {ws.spare_fraction * 100:5.1f} %")
    if args.out:
        plot_workspace(rig, ws, mass, args.out)
        print(f"map written to {args.out}")
    return 0


def _stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM (a tool's clean stop)."""
    import signal
    import threading

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop


def _cmd_record(args: argparse.Namespace) -> int:
    import shlex

    from co3mandr.recording import read_run, recover, run_record
    from runtime.session import open_session
    from schemas.rig import load_rig

    if args.recover:
        source = Path(args.recover)
        out = Path(args.out) if args.out else source.with_suffix(".recovered.mcap")
        try:
            run = recover(source, out)
        except (OSError, ValueError) as exc:
            raise SystemExit(f"co3mandr record --recover: {exc}") from None
        print(f"{len(run.messages)} messages on {len({m[1] for m in run.messages})} keys "
              f"recovered from {source}" + ("" if run.complete else " (it was cut off)")
              + f" into {out}")
        return 0
    if not args.rig or not args.out:
        raise SystemExit("co3mandr record: --rig and --out are needed (or --recover FILE)")
    rig = load_rig(args.rig)
    security = _security(args, rig, "observer", "record")
    stop = _stop_on_signals()
    session = open_session([], args.connect, security=security)
    try:
        recorder = run_record(session, rig.name, Path(args.rig), Path(args.out),
                              shlex.join(sys.argv), args.duration, stop)
    except FileExistsError as exc:
        raise SystemExit(f"co3mandr record: --out: {exc}") from None
    finally:
        session.close()
    print(f"{args.out}: {recorder.summary()}")
    read_run(Path(args.out))  # it reads back
    return 0


def _read_run(path: str, what: str) -> Any:
    """A recording read back, or exit saying why not."""
    from co3mandr.recording import read_run

    try:
        return read_run(Path(path))
    except (OSError, ValueError) as exc:
        raise SystemExit(f"co3mandr {what}: {exc}") from None


def _cmd_replay(args: argparse.Namespace) -> int:
    from co3mandr.recording import replay
    from runtime.session import endpoint, open_session

    run = _read_run(args.file, "replay")
    if args.speed <= 0:
        raise SystemExit(f"co3mandr replay: --speed must be > 0, got {args.speed}")
    stop = _stop_on_signals()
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


def _cmd_view(args: argparse.Namespace) -> int:
    from co3mandr.view import View, run_view
    from runtime.session import open_session
    from schemas.rig import load_rig

    rig = load_rig(args.rig)
    security = _security(args, rig, "observer", "view")
    stop = _stop_on_signals()
    session = open_session([], args.connect, security=security)
    try:
        view = View(rig, session, args.port, args.host)
    except RuntimeError as exc:
        session.close()
        raise SystemExit(f"co3mandr view: cannot serve on {args.host}:{args.port}: {exc}") \
            from None
    print(f"Foxglove live view of rig {rig.name} on ws://{args.host}:{view.port} (open it in "
          f"Foxglove: Open connection, Foxglove WebSocket)", flush=True)
    try:
        run_view(view, stop, args.duration)
    finally:
        view.close()
        session.close()
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    from co3mandr.plot_run import plot_run

    run = _read_run(args.file, "plot")
    try:
        written = plot_run(run, Path(args.out))
    except OSError as exc:
        raise SystemExit(f"co3mandr plot: --out {args.out}: {exc.strerror or exc}") from None
    print(f"{len(written)} files in {args.out}: " + ", ".join(p.name for p in written))
    return 0


def _cmd_teleop(args: argparse.Namespace) -> int:
    from co3mandr.teleop import run_teleop
    from schemas.rig import load_rig

    rig = load_rig(args.rig)
    return run_teleop(rig, args.connect, args.duration,
                      _security(args, rig, "operator", "teleop"))


def _cmd_launch(args: argparse.Namespace) -> int:

    from co3mandr.launch import run_launch

    try:
        return run_launch(args.rig, args.modules, args.duration, args.port, args.realtime,
                          Path(args.log_dir) if args.log_dir else None, args.hardware,
                          args.group_by, Path(args.tls) if args.tls else None,
                          Path(args.record) if args.record else None, args.view,
                          args.transport)
    except KeyError as exc:
        raise SystemExit(f"co3mandr launch: {exc.args[0]}") from None


def _cmd_router(args: argparse.Namespace) -> int:
    from runtime.session import open_session

    security = None
    if args.tls:
        from schemas.rig import load_rig

        if not args.rig:
            raise SystemExit("co3mandr router: --tls needs --rig (access control is the rig's)")
        security = _security(args, load_rig(args.rig), "router", "router")
    _setup_process(args, "router")
    session = open_session(args.listen, args.connect, mode="router", config_file=args.config,
                           security=security)
    stop = _stop_on_signals()
    print(f"zenoh router listening on {', '.join(args.listen)}", flush=True)
    stop.wait(args.duration)
    session.close()
    return 0


def _option(text: str) -> tuple[str, object]:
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


def _drive(text: str) -> tuple[str, str, str]:
    module_id, sep, rest = text.partition("=")
    protocol, at, channel = rest.partition("@")
    if not sep or not at or protocol not in ("mit", "odrive") or not channel.startswith("udp/"):
        raise argparse.ArgumentTypeError(f"{text!r} is not MODULE=mit|odrive@udp/HOST:PORT")
    return module_id.strip(), protocol, channel


def _endpoints(text: str) -> list[str]:
    items = [part.strip() for part in text.split(",") if part.strip()]
    for item in items:
        if "/" not in item:
            raise argparse.ArgumentTypeError(f"{item!r} is not a zenoh endpoint like "
                                             "tcp/127.0.0.1:7447")
    return items


def _tls_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--tls", default=None, metavar="DIR",
                   help="a secured rig: TLS with mutual authentication and access control, "
                        "with the certificates `co3mandr certs make` wrote to DIR (every "
                        "endpoint quic/HOST:PORT or tls/HOST:PORT)")


def _process_options(p: argparse.ArgumentParser, rig: bool = True) -> None:
    p.add_argument("--rig", required=rig, help="rig file (TOML)" if rig else
                   "rig file (TOML): with --tls, whose access control to enforce")
    _tls_option(p)
    p.add_argument("--listen", type=_endpoints, default=[], metavar="ENDPOINT,...",
                   help="zenoh endpoints to listen on, e.g. tcp/127.0.0.1:7448")
    p.add_argument("--connect", type=_endpoints, default=[], metavar="ENDPOINT,...",
                   help="zenoh endpoints to connect to, e.g. tcp/127.0.0.1:7447")
    p.add_argument("--config", default=None, metavar="FILE",
                   help="zenoh JSON5 configuration (deploy/zenoh/); --listen/--connect "
                        "override its endpoints")
    p.add_argument("--realtime", action="store_true",
                   help="real-time priority (SCHED_RR) and locked memory where permitted")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S seconds (default: run until Ctrl-C)")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])


def _client_options(p: argparse.ArgumentParser) -> None:
    """The options of a tool that talks to a running rig."""
    p.add_argument("--rig", required=True, help="rig file (TOML)")
    p.add_argument("--connect", type=_endpoints, default=None, metavar="ENDPOINT,...",
                   help="the rig's endpoint (default tcp/127.0.0.1:7447, with --tls "
                        "quic/127.0.0.1:7447)")
    _tls_option(p)
    p.add_argument("--tls-role", default=None, metavar="ROLE",
                   help="with --tls, whose certificate to present (default: operator for "
                        "commands, observer for status)")


def _motion_parsers(coord_sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``co3mandr coordinator goto|path|jog|amplify|hold|stop``."""

    def add(name: str, help_text: str, description: str) -> argparse.ArgumentParser:
        p = coord_sub.add_parser(name, help=help_text, description=description)
        _client_options(p)
        p.set_defaults(handler=_cmd_motion)
        return p

    def wait(p: argparse.ArgumentParser) -> None:
        p.add_argument("--wait", action="store_true",
                       help="follow the payload until it arrives (within the rig's position "
                            "tolerance), print the error; exit 1 if it fails or times out")
        p.add_argument("--timeout", type=float, default=None, metavar="S",
                       help="give up waiting after S seconds (default: the expected time "
                            "plus 15 s)")

    def speed(p: argparse.ArgumentParser) -> None:
        p.add_argument("--speed", type=_finite, default=None, metavar="V",
                       help="top speed, m/s (default and most: the rig's control.max_speed)")

    goto = add("goto", "move the payload in a straight line to a pose",
               "Move the payload's COM in a straight line to X Y Z (m, world frame) and, on a "
               "6-DoF rig, turn it to --rpy; refused outside the workspace.")
    for axis in "XYZ":
        goto.add_argument(axis.lower(), type=_finite, metavar=axis,
                          help=f"{axis.lower()} of the COM, m (world frame)")
    goto.add_argument("--rpy", nargs=3, type=_finite, default=None, metavar=("R", "P", "Y"),
                      help="roll, pitch, yaw, rad (default: keep the orientation)")
    goto.add_argument("--degrees", action="store_true", help="--rpy is in degrees")
    speed(goto)
    wait(goto)
    path = add("path", "follow a square or a list of waypoints",
               "Follow a square (centred on where the payload is, in the rig's plane) or the "
               "waypoints of a CSV file (x,y,z[,roll,pitch,yaw] per row; m, rad), stopping at "
               "each; refused if any pose along it is outside the workspace.")
    shape = path.add_mutually_exclusive_group(required=True)
    shape.add_argument("--square", type=_finite, default=None, metavar="SIZE",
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
        jog.add_argument(f"v{axis.lower()}", type=_finite, metavar=f"V{axis}",
                         help=f"velocity along {axis.lower()}, m/s")
    jog.add_argument("--angular", nargs=3, type=_finite, default=None,
                     metavar=("WX", "WY", "WZ"), help="angular velocity, rad/s (6-DoF rigs)")
    jog.add_argument("--seconds", type=float, default=1.0, metavar="S")
    amplify = add("amplify", "force amplification on (or --off)",
                  "Let an operator push the payload around while the rig carries its weight: "
                  "the payload follows the external force through an admittance.")
    amplify.add_argument("--off", action="store_true", help="stop amplifying and hold")
    amplify.add_argument("--mass", type=_finite, default=None, metavar="KG",
                         help="virtual mass (default: the rig file's amplify.mass)")
    amplify.add_argument("--damping", type=_finite, default=None, metavar="NS_PER_M",
                         help="virtual damping, N s/m (default: the rig file's)")
    add("hold", "hold the payload where its reference is", "Hold the current pose.")
    add("stop", "decelerate and hold", "Decelerate at the rig's acceleration limit, then "
        "hold.")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = argparse.ArgumentParser(
        prog="co3mandr",
        description="Control software for modular cable-driven robots (Co3MaNDR).")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    solve = sub.add_parser(
        "solve", help="tensions that hold (or push) the payload at one pose",
        description="Solve the tension QP of a rig at a pose of the payload's COM and print "
                    "each module's tension, the achieved wrench, the residual and whether the "
                    "wrench is feasible. Exit status 3 when it is not.")
    solve.add_argument("--rig", required=True, help="rig file (TOML)")
    solve.add_argument("--position", required=True, nargs=3, type=_finite,
                       metavar=("X", "Y", "Z"), help="COM position, m, world frame")
    solve.add_argument("--rpy", nargs=3, type=_finite, default=[0.0, 0.0, 0.0],
                       metavar=("R", "P", "Y"), help="roll, pitch, yaw, rad (default 0 0 0)")
    solve.add_argument("--wrench", nargs=6, type=_finite, default=None,
                       metavar=("FX", "FY", "FZ", "MX", "MY", "MZ"),
                       help="desired wrench on the payload, N and N m (default: gravity "
                            "compensation, +m g along z)")
    solve.add_argument("--modules", type=_module_list, default=None, metavar="ID,...",
                       help="use only these modules (default: all)")
    solve.add_argument("--backend", default=None, help="QP backend (default: the rig's)")
    solve.add_argument("--json", action="store_true", help="print JSON instead of a table")
    solve.set_defaults(handler=_cmd_solve)

    bench = sub.add_parser("bench", help="benchmarks (qp, loop)",
                           description="Measure the control software's hot paths.")
    bench_sub = bench.add_subparsers(dest="bench", required=True, metavar="WHAT")
    qp = bench_sub.add_parser(
        "qp", help="QP solve time per backend at 2..32 modules, 3- and 6-DoF",
        description="Solve time per call (p50, p99, max) of each QP backend and of scipy's "
                    "bounded least squares over a smooth sequence of poses, with the largest "
                    "tension difference from the first backend.")
    qp.add_argument("--sizes", type=lambda s: [int(x) for x in s.split(",")],
                    default=[2, 4, 8, 16, 32], metavar="N,...")
    qp.add_argument("--steps", type=int, default=2000, help="poses per backend and size")
    qp.add_argument("--reference-steps", type=int, default=300, help="poses for scipy")
    qp.add_argument("--backends", type=_module_list, default=["daqp", "osqp", "scipy"],
                    metavar="NAME,...")
    qp.set_defaults(handler=_cmd_bench_qp)

    loop = bench_sub.add_parser(
        "loop", help="loop rates, cycle times, round trips and CPU of a running local rig",
        description="Launch a local simulated rig, let it lift and hold, then measure each "
                    "agent's tension-loop rate and intervals, the coordinator's cycle time, "
                    "the state-to-setpoint round trip and the CPU of every process.")
    loop.add_argument("--rig", default="deploy/rigs/paper-planar4.toml", help="rig file")
    loop.add_argument("--seconds", type=float, default=10.0, help="measurement window")
    loop.add_argument("--settle", type=float, default=6.0, help="lift time before measuring")
    loop.add_argument("--realtime", action="store_true", help="run the rig with --realtime")
    loop.add_argument("--port", type=int, default=None)
    loop.add_argument("--json", action="store_true", help="print the figures as JSON")
    loop.set_defaults(handler=_cmd_bench_loop)

    sim = sub.add_parser("sim", help="the simulated world, as a process",
                         description="Step the rig's world model in real time at the sim rate, "
                                     "publish each module's sensor frames and the true payload "
                                     "pose, and take each module's actuator commands.")
    _process_options(sim)
    sim.add_argument("--seed", type=int, default=0, help="seed of the sensor noise")
    sim.add_argument("--link", default="udp/127.0.0.1:0", metavar="ENDPOINT",
                     help="UDP endpoint of the simulated hardware bus, where agents send their "
                          "commands and get their frames (default: a free port on 127.0.0.1, "
                          "answered on co3mandr/<rig>/sim/link)")
    sim.add_argument("--drive", type=_drive, action="append", default=[],
                     metavar="MODULE=mit|odrive@udp/HOST:PORT",
                     help="emulate MODULE's CAN drive (MIT protocol or ODrive CANSimple) on a "
                          "co3mandr-udp CAN bus listening there; repeatable")
    sim.set_defaults(handler=_cmd_sim)

    agent = sub.add_parser("agent", help="one module's agent (its tension loop)",
                           description="Run one module: its 1 kHz tension loop on its hardware's "
                                       "frames, its state, liveliness token and info, and the "
                                       "modes and safety rules of the design.")
    _process_options(agent)
    agent.add_argument("--module", required=True, type=_module_list, metavar="ID[,ID...]",
                       help="module id in the rig; several (a stack on one computer) each get "
                            "their own tension loop, state, token and mode in this process")
    agent.add_argument("--hardware", default=None, metavar="NAME",
                       help="hardware backend (default: the rig file's; built in: sim; more "
                            "from the entry-point group co3mandr.hardware)")
    agent.add_argument("--hardware-option", type=_option, action="append", default=[],
                       metavar="KEY=VALUE",
                       help="a backend option over the rig file's hardware_options (sim: "
                            "link=udp/127.0.0.1:PORT, default: ask the sim); repeatable")
    agent.set_defaults(handler=_cmd_agent)

    coordinator = sub.add_parser("coordinator", help="the rig's coordinator (run, status, "
                                 "goto, path, jog, amplify, hold, stop)",
                                 description="Run or watch the rig's coordinator.")
    coord_sub = coordinator.add_subparsers(dest="action", required=True, metavar="ACTION")
    run = coord_sub.add_parser(
        "run", help="membership, pose estimate, pose PID and the tension QP",
        description="Track the modules, estimate the payload pose, solve the tension QP at the "
                    "QP rate and publish one setpoint per module.")
    _process_options(run)
    run.add_argument("--backend", default=None, help="QP backend (default: the rig's)")
    run.add_argument("--pose-source", default=None, choices=["fk", "mocap"],
                     help="pose feedback (default: the rig's control.pose_source)")
    run.add_argument("--qp-rate", type=float, default=None, metavar="HZ",
                     help="QP rate (default: the rig's, 500 Hz; up to 1000)")
    run.set_defaults(handler=_cmd_coordinator_run)
    status = coord_sub.add_parser(
        "status", help="members, modes, tensions, pose and loop rates of a running rig",
        description="Print the coordinator's status once, or live.")
    _client_options(status)
    status.add_argument("--live", action="store_true", help="keep printing until Ctrl-C")
    status.add_argument("--json", action="store_true", help="print JSON")
    status.add_argument("--timeout", type=float, default=3.0, metavar="S")
    status.set_defaults(handler=_cmd_coordinator_status)

    _motion_parsers(coord_sub)

    estop = sub.add_parser(
        "estop", help="engage (or --release) the rig's e-stop",
        description="Publish an EStop: every module locks its cable and the coordinator "
                    "commands SAFE; --release lets them resume when the coordinator's "
                    "setpoints flow again.")
    _client_options(estop)
    estop.add_argument("--release", action="store_true", help="release the e-stop")
    estop.add_argument("--source", default="co3mandr-cli", help="who sends it")
    estop.add_argument("--reason", default="", help="why, for the logs")
    estop.set_defaults(handler=_cmd_estop)

    launch = sub.add_parser(
        "launch", help="a whole simulated rig on this machine (the main job)",
        description="Start the sim, one agent process per module and the coordinator on "
                    "127.0.0.1, lift the payload to its hold pose and show a live status line; "
                    "Ctrl-C or --duration stops every process and prints a summary.")
    launch.add_argument("--rig", required=True, help="rig file (TOML)")
    launch.add_argument("--modules", type=_module_list, default=None, metavar="ID,...",
                        help="modules to start (default: all)")
    launch.add_argument("--duration", type=float, default=None, metavar="S")
    launch.add_argument("--port", type=int, default=7447,
                        help="127.0.0.1 port where outside zenoh clients see the rig "
                             "(default 7447)")
    launch.add_argument("--realtime", action="store_true",
                        help="run every process with --realtime")
    launch.add_argument("--log-dir", default=None, help="write each process's log here")
    launch.add_argument("--hardware", default="sim",
                        choices=["sim", "mit-can-emulated", "odrive-can-emulated"],
                        help="every module's backend: the sim's link, or a CAN driver to a "
                             "drive the sim emulates (default sim)")
    launch.add_argument("--group-by", choices=["module", "stack"], default=None,
                        help="one agent process per module, or per module computer (a stack: "
                             "the rig file's computer setting, else the modules on one post; "
                             "with emulated CAN they share a bus). Default: stack when the rig "
                             "file names computers, else module")
    _tls_option(launch)
    launch.add_argument("--transport", choices=["quic", "tls"], default="quic",
                        help="with --tls, the links: quic (TLS 1.3 over UDP, the default) or "
                             "tls (over TCP: a silently dead link stalls the others for up "
                             "to 10 s, see README)")
    launch.add_argument("--record", default=None, metavar="RUN.mcap",
                        help="record the run into an MCAP file (co3mandr record)")
    launch.add_argument("--view", type=int, nargs="?", const=8765, default=None,
                        metavar="PORT", help="serve the Foxglove live view (co3mandr view) on "
                                             "PORT (default 8765)")
    launch.set_defaults(handler=_cmd_launch)

    certs = sub.add_parser("certs", help="certificates for a secured rig (make)",
                           description="Certificates for zenoh's TLS transport.")
    certs_sub = certs.add_subparsers(dest="certs", required=True, metavar="ACTION")
    make = certs_sub.add_parser(
        "make", help="a CA and a certificate and key per role of the rig",
        description="Make ca.pem (and ca.key) and <role>.pem, <role>.key for coordinator, "
                    "sim, operator, observer, router, module-<id> per module and "
                    "computer-<name> per module computer; the common name is the role. "
                    "Refuses to overwrite.")
    make.add_argument("--rig", required=True, help="rig file (TOML)")
    make.add_argument("--out", required=True, metavar="DIR")
    make.add_argument("--host", action="append", default=[], metavar="NAME_OR_IP",
                      help="a host name or address the certificates are also valid for "
                           "(besides localhost and 127.0.0.1); repeatable")
    make.set_defaults(handler=_cmd_certs_make)

    record = sub.add_parser(
        "record", help="record a rig's wire into an MCAP file",
        description="Record every message on co3mandr/<rig>/** into an MCAP file: a channel "
                    "per key, each message as JSON with its JSON Schema, the rig file attached, "
                    "the version and command line as metadata (Foxglove opens it). Ctrl-C or "
                    "--duration ends it. --recover rewrites a cut-off recording as a whole file.")
    record.add_argument("--rig", default=None, help="rig file (TOML)")
    record.add_argument("--connect", type=_endpoints, default=None, metavar="ENDPOINT,...",
                        help="the rig's endpoint (default tcp/127.0.0.1:7447, with --tls "
                             "quic/127.0.0.1:7447)")
    _tls_option(record)
    record.add_argument("--tls-role", default=None, metavar="ROLE",
                        help="with --tls, whose certificate to present (default observer)")
    record.add_argument("--out", default=None, metavar="RUN.mcap")
    record.add_argument("--duration", type=float, default=None, metavar="S")
    record.add_argument("--recover", default=None, metavar="RUN.mcap",
                        help="read a cut-off recording up to its last chunk and write it "
                             "whole to --out (default RUN.recovered.mcap)")
    record.set_defaults(handler=_cmd_record)

    replay = sub.add_parser(
        "replay", help="publish a recording back onto zenoh",
        description="Publish every message of an MCAP recording on its key, with its "
                    "original timing (--speed scales it), listening on 127.0.0.1:--port: "
                    "coordinator status, the live view and any client see the recorded rig.")
    replay.add_argument("file", metavar="RUN.mcap")
    replay.add_argument("--speed", type=float, default=1.0)
    replay.add_argument("--port", type=int, default=DEFAULT_PORT,
                        help="127.0.0.1 port where clients connect (default 7447)")
    replay.add_argument("--connect", type=_endpoints, default=[], metavar="ENDPOINT,...",
                        help="also connect to these endpoints")
    replay.add_argument("--wait", type=float, default=5.0, metavar="S",
                        help="wait up to S seconds for a first subscriber before starting "
                             "(default 5)")
    replay.set_defaults(handler=_cmd_replay)

    view = sub.add_parser(
        "view", help="the rig live in Foxglove (WebSocket)",
        description="Serve Foxglove's WebSocket protocol: a 3D scene of the frame, modules, "
                    "cables coloured by tension, the payload at its estimate and target, the "
                    "operator's force when amplifying; channels of tensions, modes and QP rate "
                    "for plot panels. deploy/foxglove/paper-planar4.json is a layout for it.")
    _client_options(view)
    view.add_argument("--port", type=int, default=8765, help="WebSocket port (default 8765)")
    view.add_argument("--host", default="127.0.0.1",
                      help="address to serve on (default 127.0.0.1)")
    view.add_argument("--duration", type=float, default=None, metavar="S")
    view.set_defaults(handler=_cmd_view)

    plot = sub.add_parser(
        "plot", help="PNG plots and a summary of a recorded run",
        description="Plot a recording (co3mandr record): each module's measured and "
                    "commanded tension, the payload's position and its target, the modes, the "
                    "QP rate and cycle time, and summary.md.")
    plot.add_argument("file", metavar="RUN.mcap")
    plot.add_argument("--out", required=True, metavar="DIR")
    plot.set_defaults(handler=_cmd_plot)

    teleop = sub.add_parser(
        "teleop", help="keyboard teleoperation in the terminal",
        description="Jog the payload with the arrow keys (and page up/down on a spatial rig) "
                    "while a live panel shows the pose, the target, each module's tension and "
                    "mode and the QP rate; +/- speed, h hold, a amplify, space e-stop, r "
                    "release, q quit. Releasing a key or losing the terminal stops the payload.")
    _client_options(teleop)
    teleop.add_argument("--duration", type=float, default=None, metavar="S",
                        help="quit after S seconds")
    teleop.set_defaults(handler=_cmd_teleop)

    workspace = sub.add_parser(
        "workspace", help="where the rig can hold its payload (a PNG map)",
        description="Over a grid of poses in the rig's workspace box (the x-z plane of a "
                    "planar rig, a horizontal slice of a spatial one), where the modules can "
                    "hold the payload with every tension inside its limits, and where they "
                    "still can with any one module lost. Prints the feasible fractions; "
                    "--out writes the map.")
    workspace.add_argument("--rig", required=True, help="rig file (TOML)")
    workspace.add_argument("--payload", type=_finite, default=None, metavar="KG",
                           help="payload mass (default: the rig file's)")
    workspace.add_argument("--out", default=None, metavar="FILE.png")
    workspace.add_argument("--resolution", type=_finite, default=0.05, metavar="M",
                           help="grid step (default 0.05 m)")
    workspace.add_argument("--level", type=_finite, default=None, metavar="Z",
                           help="height of a spatial rig's slice (default: the hold pose's)")
    workspace.set_defaults(handler=_cmd_workspace)

    experiment = sub.add_parser(
        "experiment", help="the paper's experiments (step, backdrive, scaling, amplify, all)",
        description="Reproduce the paper's experiments E1-E4 in simulation and write, for "
                    "each, DIR/<name>/report.md, figures.json and a PNG beside the paper's "
                    "figures. Fast by default (one process on a simulated clock); --live runs "
                    "scaling and amplify through the multi-process rig in real time.")
    experiment.add_argument("name", choices=["step", "backdrive", "scaling", "amplify", "all",
                                             "faults"],
                            help="a paper experiment, all four, or the fault scenarios (live, "
                                 "on the multi-process rig)")
    experiment.add_argument("--rig", required=True, help="rig file (TOML)")
    experiment.add_argument("--out", required=True, metavar="DIR")
    experiment.add_argument("--live", action="store_true",
                            help="scaling and amplify through the multi-process rig")
    experiment.set_defaults(handler=_cmd_experiment)

    router = sub.add_parser(
        "router", help="a zenoh router for a rig across machines",
        description="Run a zenoh router (no zenohd binary is packaged) that module computers "
                    "and the coordinator connect to.")
    _process_options(router, rig=False)
    router.set_defaults(handler=_cmd_router)
    return parser


def _cmd_bench_loop(args: argparse.Namespace) -> int:
    import dataclasses

    from co3mandr.bench_loop import bench_loop, format_loop

    figures = bench_loop(args.rig, args.seconds, args.settle, args.realtime, args.port)
    print(json.dumps(dataclasses.asdict(figures), indent=2) if args.json
          else format_loop(figures))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``co3mandr`` console command."""
    import signal

    # Ctrl-C raises KeyboardInterrupt even when this process was started with SIGINT ignored
    # (a background job of a shell inherits that, and Python then leaves it ignored)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    args = build_parser().parse_args(argv)
    if "connect" in args and args.connect is None:  # a client's default: this machine's rig
        from runtime.session import endpoint

        args.connect = [endpoint(DEFAULT_PORT, protocol="quic" if args.tls else "tcp")]
    handler: Handler = args.handler
    try:
        code = handler(args)
    except (RigError, SessionError) as exc:
        print(f"co3mandr {args.command}: {exc}", file=sys.stderr)
        code = 2
    except KeyboardInterrupt:
        code = 130
    _exit_if_a_close_is_pending(code)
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
