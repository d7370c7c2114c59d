"""What every experiment is: its figures (:class:`Result`), and an :class:`Experiment` that runs,
tabulates and draws itself beside the paper's figures."""

from __future__ import annotations

import json
import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from schemas.rig import Rig

Progress = Callable[[float], None]  # fraction done, 0..1
Row = tuple[str, Any, Any]  # (figure, ours, the paper's)
SLOWEST = 0.1
"""The lowest real-time factor a live run (on the sim's clock) waits for before it gives up."""


def nothing(_: float) -> None:
    """A progress callback that shows nothing."""
    return None


@dataclass
class Result:
    """One experiment's figures (``ours``) and the series its plot draws."""

    name: str
    rig: str
    live: bool
    ours: dict[str, Any]
    series: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def fmt(value: Any) -> str:
    """A figure as the reports print it (``-`` for none)."""
    if value is None:
        return "-"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else f"{value:.4g}"
    return str(value)


class Experiment(ABC):
    """One of the paper's experiments: ``run`` gives a :class:`Result`; ``rows`` and ``draw``
    put ours beside ``paper`` (the paper's figures, ``note`` in its words) in ``report.md``
    and the PNG; ``live``: it can also run on the multi-process rig."""

    name: str
    title: str
    paper: ClassVar[dict[str, Any]]
    note: str
    live: bool = False

    @abstractmethod
    def run(self, rig: Rig, progress: Progress = nothing, live: bool = False,
            work: Path | None = None) -> Result:
        """Run it (``live``: on the multi-process rig, with ``work`` for its files)."""

    @abstractmethod
    def rows(self, result: Result) -> list[Row]:
        """The report table's rows: (figure, ours, the paper's)."""

    @abstractmethod
    def draw(self, result: Result, ax: Any, side: Any) -> None:
        """Our series on ``ax``, our figures beside the paper's on ``side``."""

    def figures(self, result: Result) -> dict[str, Any]:
        """The content of ``figures.json``."""
        return {"experiment": result.name, "rig": result.rig, "live": result.live,
                "ours": result.ours, "paper": self.paper}

    def report(self, result: Result) -> str:
        """``report.md``: what ran, our figures beside the paper's, the plot."""
        mode = ("live: the multi-process rig over zenoh, in real time" if result.live else
                "fast: agents, coordinator and world stepped in one process on a simulated "
                "clock")
        lines = [f"# {self.title} (rig {result.rig})", "", f"Mode: {mode}.", "",
                 "| figure | ours | paper |", "|---|---|---|"]
        lines += [f"| {name} | {fmt(ours)} | {fmt(paper)} |"
                  for name, ours, paper in self.rows(result)]
        lines += ["", f"Paper: {self.note}.", ""]
        lines += [f"- {note}" for note in result.notes]
        lines += ["", f"![{result.name}]({result.name}.png)", ""]
        return "\n".join(lines)

    def plot(self, result: Result, path: Path) -> None:
        """The experiment's figure: ours on the left, the paper's figures beside it."""
        from co3mandr.plotting import pyplot, save

        fig, (ax, side) = pyplot().subplots(1, 2, figsize=(12, 4.5),
                                            gridspec_kw={"width_ratios": [2, 1]})
        self.draw(result, ax, side)
        ax.set_title(f"{self.title}: ours ({'live' if result.live else 'fast'})")
        side.set_title("ours beside the paper's figures")
        ax.legend(fontsize=8)
        side.legend(fontsize=8)
        save(fig, path)

    def write(self, result: Result, out: Path) -> Path:
        """Write ``report.md``, ``figures.json`` and ``<name>.png`` under ``out/<name>/``."""
        folder = out / result.name
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "figures.json").write_text(json.dumps(self.figures(result), indent=2) + "\n",
                                             encoding="utf-8")
        (folder / "report.md").write_text(self.report(result), encoding="utf-8")
        self.plot(result, folder / f"{result.name}.png")
        return folder
