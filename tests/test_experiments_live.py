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


def test_live_breaks(paper_rig: Rig, tmp_path: Path) -> None:
    """Issue 34's sample on the multi-process rig: a cut at the hold and one during a goto,
    each on a rig launched afresh, seen on the wire: detected within the agent's confirm
    time, its state's way to the coordinator and a few 5 ms poses (20 ms), the right cable
    isolated, nothing lost and no SAFE where the three left can carry, the rest under
    ``t_max``."""
    from co3mandr.experiments.breaks import Break, Breaks

    result = Breaks(2, 0).run(paper_rig, live=True, work=tmp_path)
    assert result.live
    breaks = [Break(**b) for b in result.series["breaks"]]
    assert [b.phase for b in breaks] == ["hold", "goto"]
    for b in breaks:
        assert b.can_carry, b  # the planar rig holds on any three near its hold
        assert b.detected_s is not None and b.detected_s <= 0.02, b
        assert b.isolated and not b.safe and not b.lost, b
        assert b.tension_peak_pct < 100.0 and b.worst_mm < 50.0, b
