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

from schemas.errors import RigError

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
    from coordinator.bench import bench_qp, format_rows

    rows = bench_qp(sizes=args.sizes, steps=args.steps, reference_steps=args.reference_steps,
                    backends=args.backends)
    print(format_rows(rows))
    return 0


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

    bench = sub.add_parser("bench", help="benchmarks (qp)",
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
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``co3mandr`` console command."""
    args = build_parser().parse_args(argv)
    handler: Handler = args.handler
    try:
        return handler(args)
    except RigError as exc:
        print(f"co3mandr {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
