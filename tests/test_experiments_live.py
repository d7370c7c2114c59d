"""Scaling (E3) and amplify (E4) through the multi-process rig over zenoh (``--live``), made
shorter than the reports' runs: the same figures, within the same physical bands."""

from __future__ import annotations

from pathlib import Path

import pytest

from co3mandr import experiments
from schemas.rig import Rig

pytestmark = pytest.mark.integration


def test_live_amplify(paper_rig: Rig, tmp_path: Path) -> None:
    result = experiments.run_amplify(paper_rig, distance=0.3, height=0.2, seconds=1.5,
                                     live=True, work=tmp_path)
    assert result.live
    ours = result.ours
    assert 3.0 < ours["operator_force_mean_pct_weight"] < 20.0
    assert ours["operator_force_max_pct_weight"] < 40.0
    assert ours["x_range_m"] > 0.35 and ours["z_range_m"] > 0.2  # it walked +-X and +-Z


def test_live_scaling(paper_rig: Rig, tmp_path: Path) -> None:
    result = experiments.run_scaling(paper_rig, size=0.5, live=True, work=tmp_path)
    ours = result.ours
    assert result.live
    # The paper's "about half"; this rig's minimum-tension QP gives 0.58 for this square (the
    # fast harness, docs/experiments/scaling); the band is the live loops' ripple around it.
    assert ours["mean_tension_ratio"] == pytest.approx(0.58, abs=0.12)
    assert ours["max_path_error_m"] < 0.137
