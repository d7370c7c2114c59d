"""``co3mandr experiment``: the paper's experiments E1-E4, E5 the gap crossing (issue 31), E6
sag (issue 32), and the fault scenarios."""

from __future__ import annotations

import argparse
from pathlib import Path

from co3mandr.cli.common import FAILED, CliError, SubParsers, command, load, out_option, rig_option

NAMES = ("step", "backdrive", "scaling", "amplify")  # the paper's (co3mandr.experiments.NAMES)


def register(sub: SubParsers) -> None:
    """Add ``experiment``."""
    experiment = command(
        sub, "experiment", _experiment,
        help="the paper's experiments (step, backdrive, scaling, amplify, all), the gap "
             "crossing (cross), sag on hanging cables (sag)",
        description="Reproduce the paper's experiments E1-E4 in simulation and write, for "
                    "each, DIR/<name>/report.md, figures.json and a PNG beside the paper's "
                    "figures. Fast by default (one process on a simulated clock); --live runs "
                    "scaling and amplify through the multi-process rig, on the sim's clock "
                    "(the same figures on a slow or loaded machine). cross (E5, beyond the "
                    "paper) carries a bridge part over an 8 m gap by modules that relocate, on "
                    "the rig given if it has mobile modules, else on gap-crossing. sag (E6) "
                    "holds a bridge part on hanging cables and drives it round a square, "
                    "with straight cables believed and then the catenary, on the rig given if "
                    "its cables have weight, else on span30-steel.")
    experiment.add_argument("name", choices=[*NAMES, "cross", "sag", "all", "faults", "breaks"],
                            help="a paper experiment, all four, the gap crossing, sag, the "
                                 "fault scenarios (live, on the multi-process rig), or the "
                                 "cable-break campaign (issue 34: over the paper rig, the "
                                 "spatial box and the 32-module bridge, or on --rig alone)")
    rig_option(experiment, required=False, help_text="rig file (TOML; every experiment but "
               "breaks needs one)")
    out_option(experiment)
    experiment.add_argument("--live", action="store_true",
                            help="scaling and amplify through the multi-process rig (on the "
                                 "sim's clock: --clock sim); breaks: the sample of --count "
                                 "breaks there, each on a rig launched afresh")
    experiment.add_argument("--count", type=int, default=200, metavar="N",
                            help="breaks: how many (default 200)")
    experiment.add_argument("--seed", type=int, default=0, metavar="S",
                            help="breaks: the campaign's seed (default 0)")
    experiment.add_argument("--workers", type=int, default=1, metavar="W",
                            help="breaks: processes, one rig each (default 1; the same "
                                 "breaks either way)")


def _out(args: argparse.Namespace) -> Path:
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CliError(f"--out {out}: {exc.strerror or exc}") from None
    return out


def _experiment(args: argparse.Namespace) -> int:
    from rich.progress import Progress, TaskID

    from co3mandr.experiments import EXPERIMENTS, LIVE, fmt, run

    if args.name == "breaks":
        return _breaks(args)
    if args.rig is None:
        raise CliError(f"experiment {args.name} needs --rig")
    rig = load(args)
    if args.name == "faults":
        return _faults(args)
    names = list(NAMES) if args.name == "all" else [args.name]
    if args.live and not set(names) & set(LIVE):
        raise CliError(f"--live runs {' and '.join(LIVE)} only")
    out = _out(args)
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
                raise CliError(f"{name}: {exc}", FAILED) from None
            bar.update(task, completed=1.0)
    for result in results:
        experiment = EXPERIMENTS[result.name]
        print(f"\n{experiment.title} -> {out / result.name}/report.md")
        for figure, ours, paper in experiment.rows(result):
            print(f"  {figure:<40} ours {fmt(ours):>10}   paper {fmt(paper)}")
    return 0


def _faults(args: argparse.Namespace) -> int:
    from rich.progress import Progress

    from co3mandr.experiments.faults import run_faults

    out = _out(args)
    with Progress() as bar:
        task = bar.add_task("faults (live)", total=1.0)
        try:
            results = run_faults(args.rig, out, lambda f: bar.update(task, completed=f))
        except RuntimeError as exc:
            raise CliError(f"faults: {exc}", FAILED) from None
    print(f"fault scenarios -> {out / 'faults'}/report.md")
    for s in results:
        print(f"  {s.name:<30} detected {s.detected_ms:7.0f} ms  moved "
              f"{s.max_displacement_m * 1000:6.1f} mm  max {s.max_tension_n:5.0f} N  "
              f"{'recovered' if s.recovered else 'NOT recovered'}")
    return 0


def _breaks(args: argparse.Namespace) -> int:
    from rich.progress import Progress

    from co3mandr.experiments.base import fmt
    from co3mandr.experiments.breaks import Breaks

    if args.count < 1:
        raise CliError(f"--count must be at least 1, got {args.count}")
    if args.workers < 1:
        raise CliError(f"--workers must be at least 1, got {args.workers}")
    out = _out(args)
    experiment = Breaks(args.count, args.seed, args.workers)
    with Progress() as bar:
        task = bar.add_task(f"breaks ({args.count}{', live' if args.live else ''})",
                            total=1.0)
        try:
            result = experiment.run(None if args.rig is None else load(args),
                                    lambda f: bar.update(task, completed=f), args.live,
                                    out / "breaks" / "live")
        except RuntimeError as exc:
            raise CliError(f"breaks: {exc}", FAILED) from None
    experiment.write(result, out)
    print(f"\n{experiment.title} -> {out / result.name}/report.md")
    for figure, ours, paper in experiment.rows(result):
        print(f"  {figure:<48} ours {fmt(ours):>10}   theirs {fmt(paper)}")
    return 0
