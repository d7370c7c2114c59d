"""``co3mandr bench qp|loop|calibrate|scale``: the hot paths, the calibration and what a
module costs, measured."""

from __future__ import annotations

import argparse
import json

from agents.backends import backends_with
from co3mandr.cli import calibrate
from co3mandr.cli.common import CliError, SubParsers, clock_option, command, module_list
from co3mandr.shipped import rig_path


def register(sub: SubParsers) -> None:
    """Add ``bench qp``, ``bench loop``, ``bench calibrate`` and ``bench scale``."""
    bench = sub.add_parser("bench", help="benchmarks (qp, loop, calibrate, scale)",
                           description="Measure the control software's hot paths.")
    what = bench.add_subparsers(dest="bench", required=True, metavar="WHAT")
    qp = command(
        what, "qp", _qp, "bench qp",
        help="QP solve time per backend at 2..32 modules, 3- and 6-DoF",
        description="Solve time per call (p50, p99, max) of each QP backend and of scipy's "
                    "bounded least squares over a smooth sequence of poses, with the largest "
                    "tension difference from the first backend.")
    qp.add_argument("--sizes", type=lambda s: [int(x) for x in s.split(",")],
                    default=[2, 4, 8, 16, 32], metavar="N,...")
    qp.add_argument("--steps", type=int, default=2000, help="poses per backend and size")
    qp.add_argument("--reference-steps", type=int, default=300, help="poses for scipy")
    qp.add_argument("--backends", type=module_list, default=["daqp", "osqp", "scipy"],
                    metavar="NAME,...")
    qp.add_argument("--edge", type=int, default=400, metavar="POSES",
                    help="poses near the edge of the 8-cable box's workspace at which the "
                         "QP's answer is checked against its flag and an LP (0: none)")

    loop = command(
        what, "loop", _loop, "bench loop",
        help="loop rates, cycle times, round trips and CPU of a running local rig",
        description="Launch a local simulated rig, let it lift and hold, then measure each "
                    "agent's tension-loop rate and intervals, the coordinator's cycle time, "
                    "the state-to-setpoint round trip and the CPU of every process.")
    loop.add_argument("--rig", default="paper-planar4", type=rig_path, metavar="FILE|NAME",
                      help="rig file, or a shipped rig's name (default paper-planar4)")
    loop.add_argument("--seconds", type=float, default=10.0, help="measurement window")
    loop.add_argument("--settle", type=float, default=6.0, help="lift time before measuring")
    loop.add_argument("--realtime", action="store_true", help="run the rig with --realtime")
    loop.add_argument("--port", type=int, default=None)
    clock_option(loop)
    loop.add_argument("--hogs", type=int, default=0, metavar="N",
                      help="run N CPU hogs beside the rig while it is measured")
    loop.add_argument("--hardware", default="sim",
                      choices=backends_with(sim_clock=True),
                      help="the modules' hardware: sim (the default), or an emulated CAN drive "
                           "and sensor node each (all their I/O over the emulated CAN bus)")
    loop.add_argument("--agents", choices=("module", "stack"), default="module",
                      help="one agent process per module (the default), or per module "
                           "computer (stack: the rig file's computer setting, else the modules "
                           "on one post)")
    loop.add_argument("--json", action="store_true", help="print the figures as JSON")
    calibrate.register_bench(what)
    scale = command(
        what, "scale", _scale, "bench scale",
        help="what a module costs: the rig launched as processes at each size (CPU, the "
             "coordinator's cycle and its parts, rates, round trip, errors), and the "
             "coordinator's cost alone in the in-process harness",
        description="For each size of --modules (4: the paper rig, 8: the spatial box, 16 "
                    "and more: the bridge segment rig of that many modules) the rig is "
                    "launched as processes, one per module computer: it lifts, holds for the "
                    "window and follows a square path, and its CPU, the coordinator's cycle "
                    "and parts, rates, round trip and errors are measured. For each size of "
                    "--harness, the rig lifts in the in-process harness and every "
                    "coordinator cycle (and its parts), world step and agent step is timed, "
                    "and the last QP checked against scipy's solve. Prints the tables with "
                    "the machine's calibration and the projection of the modules one "
                    "coordinator core can lead; a plot of each figure against the modules "
                    "with --plot.")
    sizes = lambda s: [int(x) for x in s.split(",")]  # noqa: E731
    scale.add_argument("--modules", type=sizes, default=[4, 8, 16, 32], metavar="N,...",
                       help="sizes launched as processes (4, 8, or a bridge rig of "
                            "deploy/rigs: 16, 32, 64; default 4,8,16,32)")
    scale.add_argument("--harness", type=sizes, default=[4, 8, 16, 32, 64], metavar="N,...",
                       help="sizes in the harness (4, 8, or a multiple of 4 from 16; default "
                            "4,8,16,32,64)")
    scale.add_argument("--no-launch", action="store_true", help="the harness's sizes only")
    clock_option(scale, default="sim")
    scale.add_argument("--agents", choices=("module", "stack"), default="stack",
                       help="one agent process per module computer (stack, the default) or "
                            "per module")
    scale.add_argument("--window", type=float, default=10.0,
                       help="s of wall clock each launched size is measured while it holds")
    scale.add_argument("--square", type=float, default=0.3,
                       help="side of the launched rigs' square path, m (0: none)")
    scale.add_argument("--seconds", type=float, default=1.0,
                       help="of the rig's time measured at each harness size (default 1)")
    scale.add_argument("--cable-mass", type=float, default=0.0, metavar="KG_PER_M",
                       help="the harness's cables weigh this much per metre: they hang, and "
                            "the coordinator works out their catenaries (issue 32; default "
                            "0, straight)")
    scale.add_argument("--plot", default=None, metavar="PNG", help="write the plot here")
    scale.add_argument("--json", action="store_true", help="print the figures as JSON")


def _scale(args: argparse.Namespace) -> int:
    import sys
    from pathlib import Path

    from co3mandr.bench.loop import calibration, format_calibration
    from co3mandr.bench.scale import (
        bench_scale,
        format_launched,
        format_rows,
        launched,
        plot,
        projection,
        rows_json,
        scale_rig_file,
    )

    bad = [n for n in args.harness if n not in (4, 8) and (n < 16 or n % 4)]
    if bad:
        raise CliError(f"--harness: {bad} are no sizes (4, 8, or a multiple of 4 from 16)")
    sizes = [] if args.no_launch else args.modules
    for n in sizes:
        try:
            scale_rig_file(n)
        except FileNotFoundError as exc:
            raise CliError(f"--modules: {exc}") from None
    if not args.seconds > 0 or not args.window > 0 or args.square < 0:
        raise CliError(f"--seconds and --window must be positive and --square not negative, "
                       f"got {args.seconds}, {args.window}, {args.square}")
    machine = format_calibration(calibration())

    def say(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    live = launched(sizes, args.window, clock=args.clock, group_by=args.agents,
                    square=args.square, progress=say)
    if not args.cable_mass >= 0.0:
        raise CliError(f"--cable-mass must not be negative, got {args.cable_mass}")
    rows = bench_scale(args.harness, args.seconds, say, args.cable_mass)
    if args.plot:
        plot(rows, Path(args.plot), machine, live)
    if args.json:
        out: dict[str, object] = {"calibration": machine, "rows": rows_json(rows),
                                  "launched": rows_json(live)}
        if len(live) >= 2:
            a, b, n = projection([r.modules for r in live],
                                 [r.coordinator_us_per_cycle for r in live], 500.0)
            out["projection"] = {"intercept_us": a, "us_per_module": b,
                                 "modules_per_core_at_500_hz": n}
        print(json.dumps(out, indent=1))
        return 0
    print(machine)
    if live:
        print(format_launched(live))
        print()
    print(format_rows(rows))
    return 0


def _qp(args: argparse.Namespace) -> int:
    from co3mandr.bench.qp import bench_qp, edge_check, format_edge, format_rows

    if args.edge < 0:
        raise CliError(f"--edge must be >= 0, got {args.edge}")
    rows = bench_qp(sizes=args.sizes, steps=args.steps, reference_steps=args.reference_steps,
                    backends=args.backends)
    print(format_rows(rows))
    if args.edge:
        print("\n" + format_edge(edge_check(args.edge, backend=args.backends[0])))
    return 0


def _loop(args: argparse.Namespace) -> int:
    import dataclasses

    from co3mandr.bench.loop import bench_loop, format_loop

    if args.hogs < 0:
        raise CliError(f"--hogs must be >= 0, got {args.hogs}")
    figures = bench_loop(args.rig, args.seconds, args.settle, args.realtime, args.port,
                         args.clock, args.hogs, args.hardware, args.agents)
    print(json.dumps(dataclasses.asdict(figures), indent=2) if args.json
          else format_loop(figures))
    return 0
