"""The cable-break campaign (issue 34): its pure parts on made-up breaks, and a short
campaign on the paper rig in the harness held to the issue's targets."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from co3mandr.experiments.breaks import PHASES, Break, Breaks, _recovered, campaign, figures
from schemas.rig import Rig


def _break(**changes: object) -> Break:
    fields: dict[str, object] = dict(
        rig="r", phase="hold", module="m", t=1.0, out_before=0, can_carry=True,
        detected_s=0.004,
        isolated=True, safe=False, recovered_s=0.1, worst_mm=5.0, rms_after_mm=2.0,
        tension_peak_pct=80.0, lost=False, why="")
    fields.update(changes)
    return Break(**fields)  # type: ignore[arg-type]


def test_recovery_starts_where_the_payload_stays_back_for_the_dwell() -> None:
    ok = [False, True, True, False, True, True, True, True]
    assert _recovered(ok, 3, 0.5) == pytest.approx(2.5)  # steps 4..6: from the 5th step
    assert _recovered(ok, 5, 0.5) is None
    assert _recovered([True] * 4, 4, 0.001) == pytest.approx(0.001)
    assert _recovered([], 1, 0.001) is None


def test_figures_split_by_whether_the_rest_can_carry() -> None:
    breaks = [_break(), _break(detected_s=0.010, recovered_s=0.3),
              _break(can_carry=False, lost=True, why="off", recovered_s=None,
                     rms_after_mm=None, worst_mm=300.0, isolated=False),
              _break(lost=True, why="on the ground", recovered_s=None, rms_after_mm=None)]
    f = figures(breaks)
    assert (f["breaks"], f["can_carry"], f["cannot_carry"]) == (4, 3, 1)
    assert f["lost_can_carry"] == 1 and f["lost_pct_can_carry"] == pytest.approx(100 / 3)
    assert f["lost_cannot_carry"] == 1
    assert f["isolated_pct"] == 75.0
    assert f["detect_median_ms"] == pytest.approx(4.0) and f["detect_max_ms"] == 10.0
    assert f["recovered_can_carry"] == 2 and f["recover_median_s"] == pytest.approx(0.2)
    assert f["worst_mm_can_carry"] == 5.0  # the set-down case is not in it
    assert f["by_phase"]["hold"] == {"breaks": 4, "lost": 2}
    assert math.isnan(figures([])["lost_pct_can_carry"])


@pytest.mark.slow
def test_ten_breaks_on_the_paper_rig_drop_nothing(paper_rig: Rig, tmp_path: Path) -> None:
    """Every cut detected within the watch's confirm time and a few periods (the agent's
    2 ms, then its state and the coordinator's cycle: 3-4 ms measured), the right cable
    isolated, no SAFE and nothing lost where the three left can carry; recovery and the
    RMS after it within issue 34's targets (0.3 s, 5 mm median); deterministic for a seed."""
    experiment = Breaks(10, 0)
    result = experiment.run(paper_rig)
    breaks = [Break(**b) for b in result.series["breaks"]]
    assert [b.phase for b in breaks] == list(PHASES) * 2
    bound = (paper_rig.safety.cable.confirm_time + 2.0 / paper_rig.rates.qp
             + 2.0 / paper_rig.rates.sim)
    carry = [b for b in breaks if b.can_carry]
    assert len(carry) >= 8, breaks  # the planar rig holds on any three at its hold
    for b in breaks:
        assert b.detected_s is not None and b.detected_s <= bound + 1e-9, b
        assert b.isolated, b
    for b in carry:
        assert not b.lost and not b.safe and b.out_before == 0, b
        assert b.tension_peak_pct <= 100.0, b
    o = result.ours
    assert o["recovered_can_carry"] >= 0.6 * len(carry), breaks
    assert o["recover_median_s"] <= 0.3 and o["rms_after_mm"] <= 5.0, o
    assert o["detect_median_ms"] <= 10.0
    experiment.write(result, tmp_path)
    written = json.loads((tmp_path / "breaks" / "figures.json").read_text())
    assert written["ours"]["breaks"] == 10 and len(written["breaks"]) == 10
    assert written["breaks"][0]["module"] == breaks[0].module
    assert (tmp_path / "breaks" / "breaks.png").stat().st_size > 0
    assert "IPAnema" in (tmp_path / "breaks" / "report.md").read_text()
    # the same seed, the same breaks; in a process per rig too
    again = campaign(2, 0, [paper_rig])
    assert again == breaks[:2]
    twice = [paper_rig, paper_rig]
    assert campaign(2, 0, twice, workers=2) == campaign(2, 0, twice)


@pytest.mark.slow
def test_bridge32_follows_its_path_with_no_false_trip() -> None:
    """Fault-free, at full speed with the sim's noise: no module of the 32-module bridge goes
    FAULT, and the coordinator takes none out, along the campaign's square path (issue 34:
    the campaign's path and amplification took 25 members out before this, a tension loop
    overshooting to slack judged a snap)."""
    import copy

    from co3mandr.experiments.breaks import phases
    from co3mandr.shipped import rig_path
    from schemas.messages import ModuleMode
    from schemas.rigfile import load_rig

    rig = load_rig(rig_path("bridge32"))
    path = phases(rig, 0)["path"]
    h = copy.deepcopy(path.harness)
    path.start(h)
    members = set(h.coordinator.membership.active)
    assert len(members) == 32
    slack = 0
    for _ in range(round(path.duration / h.dt)):
        h.step()
        slack += int(min(h.world.tensions) < rig.safety.cable.slack)
    assert set(h.coordinator.membership.active) == members, h.coordinator.status(h.t).out
    assert all(a.mode is not ModuleMode.FAULT for a in h.agents.values())
    assert slack > 0, "the path still drives some cable slack a moment: the test's point"
