"""``co3mandr solve`` and ``co3mandr workspace``: the tension QP at one pose, and where the rig
can hold its payload."""

from __future__ import annotations

import argparse
import json

from co3mandr.cli.common import (
    INFEASIBLE,
    CliError,
    SubParsers,
    command,
    finite,
    load,
    module_list,
    rig_option,
    unknown_module,
)


def register(sub: SubParsers) -> None:
    """Add ``solve`` and ``workspace``."""
    solve = command(
        sub, "solve", _solve, help="tensions that hold (or push) the payload at one pose",
        description="Solve the tension QP of a rig at a pose of the payload's COM and print "
                    "each module's tension, the achieved wrench, the residual and whether the "
                    "wrench is feasible. Exit status 3 when it is not.")
    rig_option(solve)
    solve.add_argument("--position", required=True, nargs=3, type=finite,
                       metavar=("X", "Y", "Z"), help="COM position, m, world frame")
    solve.add_argument("--rpy", nargs=3, type=finite, default=[0.0, 0.0, 0.0],
                       metavar=("R", "P", "Y"), help="roll, pitch, yaw, rad (default 0 0 0)")
    solve.add_argument("--wrench", nargs=6, type=finite, default=None,
                       metavar=("FX", "FY", "FZ", "MX", "MY", "MZ"),
                       help="desired wrench on the payload, N and N m (default: gravity "
                            "compensation, +m g along z)")
    solve.add_argument("--modules", type=module_list, default=None, metavar="ID,...",
                       help="use only these modules (default: all)")
    solve.add_argument("--backend", default=None, help="QP backend (default: the rig's)")
    solve.add_argument("--json", action="store_true", help="print JSON instead of a table")

    workspace = command(
        sub, "workspace", _workspace, help="where the rig can hold its payload (a PNG map)",
        description="Over a grid of poses in the rig's workspace box (the x-z plane of a "
                    "planar rig, a horizontal slice of a spatial one), where the modules can "
                    "hold the payload with every tension inside its limits, and where they "
                    "still can with any one module lost. Prints the feasible fractions; "
                    "--out writes the map.")
    rig_option(workspace)
    workspace.add_argument("--payload", type=finite, default=None, metavar="KG",
                           help="payload mass (default: the rig file's)")
    workspace.add_argument("--out", default=None, metavar="FILE.png")
    workspace.add_argument("--resolution", type=finite, default=0.05, metavar="M",
                           help="grid step (default 0.05 m)")
    workspace.add_argument("--level", type=finite, default=None, metavar="Z",
                           help="height of a spatial rig's slice (default: the hold pose's)")


def _solve(args: argparse.Namespace) -> int:
    import numpy as np

    from coordinator.geometry import GeometryError
    from coordinator.statics import rig_solver, solve_at_pose
    from schemas.frames import rpy_to_matrix
    from schemas.rig import DOF_NAMES

    rig = load(args)
    try:
        solution = solve_at_pose(rig, args.position, rpy_to_matrix(args.rpy), args.wrench,
                                 args.modules, rig_solver(rig, args.backend))
    except KeyError as exc:
        raise unknown_module(exc) from None
    except (GeometryError, ValueError) as exc:
        raise CliError(f"at position {args.position}: {exc}") from None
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
    return 0 if r.feasible else INFEASIBLE


def _workspace(args: argparse.Namespace) -> int:
    from co3mandr.bringup.workspace import plot_workspace
    from coordinator.workspace import workspace_map

    rig = load(args)
    if args.resolution <= 0.0:
        raise CliError("--resolution must be > 0 m")
    if args.payload is not None and args.payload <= 0.0:
        raise CliError("--payload must be > 0 kg")
    ws = workspace_map(rig, args.resolution, args.payload, args.level)
    mass = args.payload or rig.payload.mass
    axes = "".join("xyz"[a] for a in ws.axes)
    where = f"the {axes} plane at {'xyz'[ws.fixed[0]]} = {ws.fixed[1]:g} m"
    print(f"rig {rig.name}, payload {mass:g} kg, {where}, {ws.in_box.sum()} poses every "
          f"{args.resolution:g} m")
    print(f"  wrench-feasible with every module:    {ws.full_fraction * 100:5.1f} %")
    print(f"  wrench-feasible with any one lost:    {ws.spare_fraction * 100:5.1f} %")
    if args.out:
        plot_workspace(rig, ws, mass, args.out)
        print(f"map written to {args.out}")
    return 0
