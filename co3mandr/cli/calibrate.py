"""``co3mandr calibrate`` (a running rig) and ``co3mandr bench calibrate`` (seeded placements in
the in-process harness): where the modules stand."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from co3mandr.cli.common import (
    CliError,
    SubParsers,
    client_options,
    command,
    load,
    rig_option,
    security,
)

if TYPE_CHECKING:
    from co3mandr.bringup.calibrate import Run
    from schemas.rig import Rig


def register(sub: SubParsers) -> None:
    """Add ``calibrate``."""
    p = command(sub, "calibrate", _calibrate,
                help="find where the modules stand by moving the payload",
                description="From the rig as its file believes it (base poses off by a tape "
                            "measure's error): the coordinator's readings at rest before its "
                            "lift (the world frame's pose: the payload where it rested), then "
                            "the payload moved through planned poses that make every unknown "
                            "observable (the problem's condition is printed), every module "
                            "read while it is still; each module's base position, heading "
                            "and drum-length zero by bounded least squares. Writes the "
                            "calibrated rig file (the diff printed, comments kept) and a "
                            "report: each estimate with its 3-sigma bound, the residuals.")
    client_options(p, "operator")
    p.add_argument("--out", required=True, metavar="CALIBRATED.toml",
                   help="the calibrated rig file to write (the rig file is left as it is)")
    p.add_argument("--poses", type=int, default=12, metavar="N",
                   help="poses to move through (default 12, at most 25)")
    p.add_argument("--no-watch", dest="watch", action="store_false",
                   help="leave the running rig's anchor watch as it is (by default the rig "
                        "keeps the modules where they were found and starts watching them)")
    p.add_argument("--report", default=None, metavar="REPORT.md",
                   help="the report's file (default: beside --out, .md)")
    p.add_argument("--cables", action="store_true",
                   help="estimate each cable's mass per metre too (a rig whose cables hang: "
                        "issue 32), reported with its 3-sigma bound beside the rig file's")
    p.add_argument("--by-hand", action="store_true",
                   help="for a rig too uncertain to lift: no coordinator runs, every module "
                        "holds its cable at its floor while a person carries the payload from "
                        "rest to still poses near the planned ones (printed), turned a little "
                        "at each; each still pose far enough from the others is read, and the "
                        "solve goes without the balance of forces")
    p.add_argument("--sim-hand", action="store_true",
                   help="with --by-hand on a simulated rig: the sim's scripted hand carries "
                        "the payload (through the sim's disturbance)")
    p.add_argument("--hand-timeout", type=float, default=600.0, metavar="S",
                   help="with --by-hand: the longest to wait for the poses (default 600 s)")


def _calibrate(args: argparse.Namespace) -> int:
    from co3mandr.bringup.calibrate import RigMover, calibrated_text, report, run
    from co3mandr.rig.client import RigClient
    from co3mandr.rig.observe import RigObserver

    rig = load(args)
    if not 1 <= args.poses <= 25:
        raise CliError(f"--poses must be 1-25, got {args.poses}")
    if args.sim_hand and not args.by_hand:
        raise CliError("--sim-hand goes with --by-hand")
    if args.cables and args.by_hand:
        raise CliError("--cables goes without --by-hand: a cable's mass tells in the balance "
                       "of a still payload that the cables alone hold")
    say = lambda line: print(line, flush=True)  # noqa: E731
    with RigClient(rig.name, args.connect, security=security(args, rig, "operator")) as client:
        observer = RigObserver(client.bridge, rig.name, setpoints=False,
                               poses=args.sim_hand, history=4000)
        try:
            if args.by_hand:
                result = _by_hand(args, rig, client.bridge, observer, say)
            else:
                result = run(rig, RigMover(client, observer, rig), args.poses, log=say,
                             watch=args.watch, cables=args.cables)
        except (RuntimeError, ValueError) as exc:
            raise CliError(str(exc), 1) from None
    text, diff = calibrated_text(rig.source, result.result)
    out = Path(args.out)
    print(diff or "(no change)")
    out.write_text(text)
    path = Path(args.report) if args.report else out.with_suffix(".md")
    path.write_text(report(rig, result))
    print(report(rig, result))
    print(f"wrote {out} and {path}")
    return 0


def _by_hand(args: argparse.Namespace, rig: Rig, bridge: Any, observer: Any,
             say: Callable[[str], None]) -> Run:
    from co3mandr.bringup.calibrate import RigWatcher, run_by_hand
    from schemas import keys

    if bridge.tokens_alive(keys.alive_coordinator(rig.name), timeout=1.0):
        raise CliError(f"a coordinator commands rig {rig.name}: by hand, every module holds "
                       f"its floor with none; stop it (or calibrate without --by-hand)", 1)
    watcher = RigWatcher(observer, rig)
    if not args.sim_hand:
        return run_by_hand(rig, watcher, args.poses, args.hand_timeout, log=say)
    # the sim's scripted hand: the bench's, only when asked for
    from co3mandr.bench.calibrate import WireHand, hand_poses
    from sim.hand import script_seconds

    _, poses = hand_poses(rig, args.poses)
    script = script_seconds(poses) + 2 * WireHand.LEAD
    with WireHand(bridge, observer, rig, poses):
        return run_by_hand(rig, watcher, args.poses, min(args.hand_timeout, script), log=say)


def register_bench(bench: SubParsers) -> None:
    """Add ``bench calibrate`` to the bench group."""
    p = command(bench, "calibrate", _bench, "bench calibrate",
                help="calibration over seeded placements in the in-process harness",
                description="For each seed, a placement of the rig's modules off by a tape "
                            "measure's error (the [sim] table's base_error, heading_error, "
                            "tilt_error and length_zero_error, or 0.2 m, 10 deg, 5 deg and "
                            "0.1 m) and the sim's noise: calibrate in the harness and compare "
                            "with the truth. Prints the table (RMS, max, 3-sigma coverage, "
                            "poses, motion, solve time).")
    rig_option(p)
    p.add_argument("--placements", type=int, default=20, metavar="N")
    p.add_argument("--first-seed", type=int, default=0, metavar="K")
    p.add_argument("--poses", type=int, default=12, metavar="N")
    p.add_argument("--by-hand", action="store_true",
                   help="calibrate by hand: no coordinator, the sim's scripted hand carries "
                        "the payload")
    p.add_argument("--json", action="store_true", help="print JSON")


def _bench(args: argparse.Namespace) -> int:
    from co3mandr.bench.calibrate import placement_table

    rig = load(args)
    rows, summary = placement_table(rig, range(args.first_seed,
                                               args.first_seed + args.placements),
                                    args.poses, log=lambda line: print(line, file=sys.stderr,
                                                                       flush=True),
                                    by_hand=args.by_hand)
    if args.json:
        print(json.dumps({"placements": rows, "summary": summary}, indent=1))
        return 0
    print(f"{rig.name}: {args.placements} placements ({len(rows)} module estimates), "
          f"{args.poses} poses each" + (", by hand" if args.by_hand else ""))
    for key, value in summary.items():
        print(f"  {key:28s} {value:.4g}" if isinstance(value, float) and math.isfinite(value)
              else f"  {key:28s} {value}")
    return 0
