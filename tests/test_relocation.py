"""A relocation's check before anything moves (issue 31): the others hold the payload with
margin all along the moving base's path, or it is refused at the first point they cannot,
naming the cable that runs out there."""

from __future__ import annotations

import numpy as np
import pytest

from coordinator.relocation import PATH_STEP, RelocationCheck
from schemas.frames import rpy_to_matrix
from schemas.rig import Rig


def _check(rig: Rig, module_id: str, to_x: float, margin: float):  # type: ignore[no-untyped-def]
    spec = rig.module(module_id)
    base = np.asarray(spec.base_position)
    return RelocationCheck(rig).check(
        module_id, rig.anchors(), rig.control.hold_position, rpy_to_matrix(rig.control.hold_rpy),
        [base, (to_x, base[1], base[2])], spec.heading, spec.heading, margin)


def test_the_others_carry_a_module_moving_outward_with_margin(paper_rig: Rig) -> None:
    found = _check(paper_rig, "left-up", -5.0, 50.0)
    assert found.ok and found.reason == ""
    assert found.headroom > 100.0  # three cables of 400 N hold 267 N with room


def test_the_check_refuses_at_its_boundary_and_names_the_cable(paper_rig: Rig) -> None:
    """left-up's base driven inward, toward the payload, with 100 N of margin: its cable
    pulls the payload ever more sideways, and left-low must pull against it; the check
    refuses at the first point where left-low has no 100 N left below its ceiling. A path
    that stops a step short of it passes."""
    refused = _check(paper_rig, "left-up", 1.0, 100.0)
    assert not refused.ok and refused.cable == "left-low"
    assert refused.where is not None
    x = refused.where[0]
    assert -2.0 < x < 1.0
    assert "left-low" in refused.reason and "100 N" in refused.reason
    assert _check(paper_rig, "left-up", x - PATH_STEP, 100.0).ok
    assert not _check(paper_rig, "left-up", x, 100.0).ok
    assert _check(paper_rig, "left-up", 1.0, 50.0).ok  # with less margin the way is clear


def test_a_margin_that_leaves_no_range_or_no_other_module_is_refused(paper_rig: Rig) -> None:
    assert "no tension range" in _check(paper_rig, "left-up", -3.0, 200.0).reason
    spec = paper_rig.module("left-up")
    alone = RelocationCheck(paper_rig).check(
        "left-up", paper_rig.anchors(), paper_rig.control.hold_position, np.eye(3),
        [spec.base_position], spec.heading, spec.heading, 10.0, members=["left-up"])
    assert not alone.ok and "no other module" in alone.reason
    with pytest.raises(KeyError):
        _check(paper_rig, "nobody", 0.0, 10.0)
