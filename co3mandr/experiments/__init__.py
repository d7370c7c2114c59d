"""The paper's four experiments, reproduced in simulation (``co3mandr experiment``).

Each experiment steps the same agent and coordinator code as the processes. By default it runs
in one process on a simulated clock (deterministic, faster than real time: the
:class:`~co3mandr.bench.harness.Harness`); ``live`` runs scaling and amplify through the
multi-process rig over zenoh instead, on the sim's clock. Each writes ``report.md``,
``figures.json`` and a PNG (matplotlib, Agg backend) under ``DIR/<name>/``. One module each,
an :class:`Experiment`; the fault report (:mod:`~co3mandr.experiments.faults`) beside them:

- :mod:`~co3mandr.experiments.step` (E1): one module, its cable tied to the ground, 30 N then
  steps of 50-200 N;
- :mod:`~co3mandr.experiments.backdrive` (E2): constant tensions 0-200 N while the cable is
  pulled out and in by hand;
- :mod:`~co3mandr.experiments.scaling` (E3): a 1 m square with the upper two modules, then with
  all four;
- :mod:`~co3mandr.experiments.amplify` (E4): a scripted operator walks the payload through +-X
  and +-Z by a handle;
- :mod:`~co3mandr.experiments.cross` (E5, issue 31): a bridge part carried over an 8 m gap by
  modules that relocate;
- :mod:`~co3mandr.experiments.sag` (E6, issue 32): a bridge part on 30 m of hanging steel
  rope, held and driven round a square with straight cables believed, then the catenary;
- :mod:`~co3mandr.experiments.breaks` (issue 34): the cable-break campaign, seeded breaks
  during every kind of motion on the paper rig, the spatial box and the 32-module bridge.
"""

from __future__ import annotations

from pathlib import Path

from co3mandr.experiments.amplify import Amplify, run_amplify
from co3mandr.experiments.backdrive import Backdrive, run_backdrive
from co3mandr.experiments.base import Experiment, Progress, Result, fmt, nothing
from co3mandr.experiments.breaks import Breaks
from co3mandr.experiments.cross import Cross, run_cross
from co3mandr.experiments.sag import Sag, run_sag
from co3mandr.experiments.scaling import Scaling, run_scaling
from co3mandr.experiments.step import Step, run_step
from schemas.rig import Rig

EXPERIMENTS: dict[str, Experiment] = {e.name: e for e in (Step(), Backdrive(), Scaling(),
                                                          Amplify(), Cross(), Sag(), Breaks())}
"""Every experiment, by name, in the paper's order, then E5 and E6 (issues 31 and 32's,
beyond the paper) and the cable-break campaign (issue 34's)."""
NAMES = tuple(EXPERIMENTS)
LIVE = tuple(name for name, e in EXPERIMENTS.items() if e.live)

__all__ = ["EXPERIMENTS", "LIVE", "NAMES", "Experiment", "Result", "fmt", "run",
           "run_amplify", "run_backdrive", "run_cross", "run_sag", "run_scaling", "run_step",
           "write"]


def write(result: Result, out: Path) -> Path:
    """Write a result's ``report.md``, ``figures.json`` and PNG under ``out/<name>/``."""
    return EXPERIMENTS[result.name].write(result, out)


def run(name: str, rig: Rig, out: Path, live: bool = False,
        progress: Progress = nothing) -> Result:
    """Run one experiment (``live`` only where it can) and write its outputs."""
    experiment = EXPERIMENTS.get(name)
    if experiment is None:
        raise ValueError(f"unknown experiment {name!r}; use {', '.join(NAMES)} or all")
    result = experiment.run(rig, progress, live and experiment.live, out / name / "live")
    experiment.write(result, out)
    return result
