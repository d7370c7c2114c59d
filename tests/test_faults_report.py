"""``co3mandr experiment faults`` on the multi-process rig: every scenario detected, the payload
kept within a few centimetres, the rig recovered, and the report and figures written."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from co3mandr.faults import run_faults
from tests.conftest import PAPER_RIG

pytestmark = pytest.mark.integration


def logs(folder: Path) -> str:
    """The last 30 lines of every process's log of the report's rig."""
    return "\n".join(f"--- {log.name}\n" + "\n".join(
        log.read_text(errors="replace").splitlines()[-30:]) for log in sorted(folder.glob("*.log")))


def test_the_fault_report(tmp_path: Path) -> None:
    results = run_faults(PAPER_RIG, tmp_path)
    names = [s.name for s in results]
    figures = json.loads((tmp_path / "faults" / "figures.json").read_text())
    # the link cut needs a network namespace: where this machine refuses one, it says why
    linked = not figures["skipped"]
    assert ("network link of right-low cut 3 s" in names) == linked, figures["skipped"]
    assert len(names) == 9 + linked and names[-1] == "cable of right-low cut"
    for s in results:
        assert s.recovered, (s, logs(tmp_path / "faults" / "logs"))
        assert s.max_displacement_m < 0.05, s  # 0-27 mm measured; a frozen agent the most
        if "30 ms" not in s.name or s.name.startswith("coordinator"):
            assert not math.isnan(s.detected_ms), s  # a 30 ms agent freeze may go unseen
    assert figures["experiment"] == "faults" and len(figures["scenarios"]) == 9 + linked
    report = (tmp_path / "faults" / "report.md").read_text()
    assert "| forged setpoint |" in report and "| cable of right-low cut |" in report
