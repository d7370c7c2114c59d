"""``co3mandr bench qp|loop``: the control software's hot paths, measured."""

from __future__ import annotations

import argparse
import json

from co3mandr.cli.common import SubParsers, command, module_list


def register(sub: SubParsers) -> None:
    """Add ``bench qp`` and ``bench loop``."""
    bench = sub.add_parser("bench", help="benchmarks (qp, loop)",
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

    loop = command(
        what, "loop", _loop, "bench loop",
        help="loop rates, cycle times, round trips and CPU of a running local rig",
        description="Launch a local simulated rig, let it lift and hold, then measure each "
                    "agent's tension-loop rate and intervals, the coordinator's cycle time, "
                    "the state-to-setpoint round trip and the CPU of every process.")
    loop.add_argument("--rig", default="deploy/rigs/paper-planar4.toml", help="rig file")
    loop.add_argument("--seconds", type=float, default=10.0, help="measurement window")
    loop.add_argument("--settle", type=float, default=6.0, help="lift time before measuring")
    loop.add_argument("--realtime", action="store_true", help="run the rig with --realtime")
    loop.add_argument("--port", type=int, default=None)
    loop.add_argument("--json", action="store_true", help="print the figures as JSON")


def _qp(args: argparse.Namespace) -> int:
    from co3mandr.bench_qp import bench_qp, format_rows

    rows = bench_qp(sizes=args.sizes, steps=args.steps, reference_steps=args.reference_steps,
                    backends=args.backends)
    print(format_rows(rows))
    return 0


def _loop(args: argparse.Namespace) -> int:
    import dataclasses

    from co3mandr.bench_loop import bench_loop, format_loop

    figures = bench_loop(args.rig, args.seconds, args.settle, args.realtime, args.port)
    print(json.dumps(dataclasses.asdict(figures), indent=2) if args.json
          else format_loop(figures))
    return 0
