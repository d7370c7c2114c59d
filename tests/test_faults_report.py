"""``co3mandr experiment faults`` on the multi-process rig, run once: each scenario asserted on
its own (detected, the payload kept within a few centimetres, the rig recovered), then the
report and figures written."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from co3mandr.experiments.faults import VICTIM, Scenario, run_faults
from tests.support.rigs import PAPER_RIG

pytestmark = pytest.mark.integration

SCENARIOS = [*(f"coordinator frozen {ms} ms" for ms in (30, 300, 3000)),
             *(f"agent {VICTIM} frozen {ms} ms" for ms in (30, 300, 3000)),
             "forged setpoint", f"network link of {VICTIM} cut 3 s", f"agent {VICTIM} killed",
             f"cable of {VICTIM} cut"]
"""The report's scenarios, in their order."""


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[Scenario], Path]:
    out = tmp_path_factory.mktemp("faults")
    return run_faults(PAPER_RIG, out), out / "faults"


def logs(folder: Path) -> str:
    """The last 30 lines of every process's log of the report's rig."""
    return "\n".join(f"--- {log.name}\n" + "\n".join(
        log.read_text(errors="replace").splitlines()[-30:]) for log in sorted(folder.glob("*.log")))


def _figures(folder: Path) -> dict[str, Any]:
    figures: dict[str, Any] = json.loads((folder / "figures.json").read_text())
    return figures


@pytest.mark.parametrize("name", SCENARIOS)
def test_each_fault_is_detected_held_and_recovered(report: tuple[list[Scenario], Path],
                                                   name: str) -> None:
    results, folder = report
    found = {s.name: s for s in results}
    if name not in found:
        # the link cut needs a network namespace: where this machine refuses one, it says why
        skipped = _figures(folder)["skipped"]
        assert "link" in name and skipped, (name, list(found))
        pytest.skip(skipped[0])
    s = found[name]
    assert s.recovered, (s.standing, s, logs(folder / "logs"))
    assert s.max_displacement_m < 0.05, s  # 0-27 mm measured; a frozen agent the most
    if "30 ms" not in s.name or s.name.startswith("coordinator"):
        assert not math.isnan(s.detected_ms), s  # a 30 ms agent freeze may go unseen


def test_the_report_and_its_figures(report: tuple[list[Scenario], Path]) -> None:
    results, folder = report
    figures = _figures(folder)
    assert [s.name for s in results] == [n for n in SCENARIOS if n in
                                         {s.name for s in results}]
    assert len(results) == len(SCENARIOS) - (1 if figures["skipped"] else 0)
    assert not any(why.startswith("the rig's stop") for why in figures["skipped"]), figures
    assert figures["experiment"] == "faults" and len(figures["scenarios"]) == len(results)
    text = (folder / "report.md").read_text()
    assert "| forged setpoint |" in text and f"| cable of {VICTIM} cut |" in text
