"""The coordinator's membership, directly: who is in, joining (taut, ramped in), leaving
(ramped out), lost while carrying (the held share), the cable watch's verdict and its reset."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from agents.core import module_info
from coordinator.membership import JOIN_TAUT, Membership
from schemas.messages import LEAVING, ModuleMode, ModuleState
from schemas.rig import Rig
from tests.support.states import POSE, states_at


def ready(rig: Rig, tension: float = 100.0, now: float = 0.0) -> Membership:
    members = Membership(rig)
    for m in rig.module_ids:
        members.on_alive(m, True)
        members.on_info(module_info(rig, m))
    for s in states_at(rig, POSE, tension):
        members.on_state(s, now)
    return members


def test_members_need_token_info_and_fresh_state(paper_rig: Rig) -> None:
    members = ready(paper_rig)
    assert members.current(0.0) == paper_rig.module_ids
    members.on_alive("left-low", False)
    assert "left-low" not in members.current(0.0)
    lost = paper_rig.safety.lost_after
    assert members.current(lost + 0.01) == ()  # every state stale
    bad = dataclasses.replace(module_info(paper_rig, "right-up"), anchor=(9.0, 0.0, 9.0))
    assert "differs from the rig file" in members.on_info(bad)
    assert "right-up" not in members.current(0.0)
    assert "not in rig" in members.on_info(dataclasses.replace(bad, id="nobody"))


def test_fault_modules_are_not_members_and_say_why(paper_rig: Rig) -> None:
    members = ready(paper_rig)
    faulted = dataclasses.replace(states_at(paper_rig, POSE)[0], mode=ModuleMode.FAULT,
                                  faults=("drive: overcurrent",))
    members.on_state(faulted, 0.0)
    assert faulted.id not in members.current(0.0)
    assert members.members[faulted.id].out_reason == "drive: overcurrent"


def test_a_slack_module_joins_once_its_cable_is_taken_up(paper_rig: Rig) -> None:
    """Counted on at its floor while still slack, a joining module would let the payload down
    by its slack; a member that dips below its floor stays one (the cable watch judges it)."""
    members = ready(paper_rig)
    floor = paper_rig.module(paper_rig.module_ids[1]).t_min
    slack = [dataclasses.replace(s, tension=0.3 * s.tension, mode=ModuleMode.STANDBY)
             for s in states_at(paper_rig, POSE, tension=floor)]
    for s in slack:
        members.on_state(s, 0.0)
    assert members.current(0.0) == ()
    just_short = dataclasses.replace(slack[1], tension=JOIN_TAUT * floor - 0.01)
    members.on_state(just_short, 0.0)
    assert members.current(0.0) == ()
    taut = dataclasses.replace(slack[1], tension=JOIN_TAUT * floor)
    members.on_state(taut, 0.0)
    assert members.update(0.0, None).ids == (taut.id,)
    members.on_state(dataclasses.replace(taut, seq=2, tension=5.0), 0.001)
    assert members.current(0.001) == (taut.id,)


def test_update_records_who_joined_and_left(paper_rig: Rig) -> None:
    members = ready(paper_rig)
    change = members.update(0.0, None)
    assert change.ids == paper_rig.module_ids
    assert change.joined == paper_rig.module_ids and change.left == ()
    members.on_alive("right-low", False)
    change = members.update(0.001, None)
    assert "right-low" not in change.ids and members.active == change.ids
    assert change.joined == () and change.left == ("right-low",)


def test_a_module_leaves_when_its_state_is_older_than_lost_after(paper_rig: Rig) -> None:
    members = ready(paper_rig)
    lost = paper_rig.safety.lost_after
    fresh = [s for s in states_at(paper_rig, POSE) if s.id != "left-low"]
    for now in (lost * 0.9, lost * 1.1):
        for s in fresh:
            members.on_state(s, now)
        ids = members.current(now)
        assert ("left-low" in ids) is (now < lost), now  # its state is from t = 0
        assert {s.id for s in fresh} <= set(ids)


def test_bounds_ramp_in_from_the_join_tension_and_out_to_the_floor(paper_rig: Rig) -> None:
    """Joined at 100 N: the bounds start pinned there and widen linearly to the module's
    own over ``ramp_in``; once a member says it leaves, its ceiling falls linearly from what
    it held to its floor over ``ramp_in``."""
    members = ready(paper_rig, tension=100.0)
    ids = members.update(0.0, None).ids
    ramp = paper_rig.safety.ramp_in
    t_min, whole = members.full_bounds(ids)
    t_max = members.ceilings(ids)  # Tmax less its headroom (issue 34)
    assert t_max == pytest.approx(whole - paper_rig.safety.tension_headroom * (whole - t_min))
    assert paper_rig.safety.tension_headroom == 0.1
    lo, hi = members.bounds(ids, 0.0)
    assert lo == pytest.approx([100.0] * 4) and hi == pytest.approx([100.0] * 4)
    lo, hi = members.bounds(ids, ramp / 4)
    assert lo == pytest.approx(100.0 + (t_min - 100.0) / 4)
    assert hi == pytest.approx(100.0 + (t_max - 100.0) / 4)
    lo, hi = members.bounds(ids, 2 * ramp)
    assert lo == pytest.approx(t_min) and hi == pytest.approx(t_max)
    leaving = dataclasses.replace(states_at(paper_rig, POSE, 80.0)[0], faults=(LEAVING,))
    members.on_state(leaving, 2 * ramp)
    _, hi = members.bounds(ids, 2 * ramp)
    assert hi[0] == pytest.approx(80.0)
    _, hi = members.bounds(ids, 2.5 * ramp)
    assert hi[0] == pytest.approx(80.0 + (t_min[0] - 80.0) / 2)
    _, hi = members.bounds(ids, 3 * ramp)
    assert hi[0] == pytest.approx(t_min[0])


def test_a_raised_floor_lifts_a_members_bound_never_past_its_ceiling(paper_rig: Rig) -> None:
    """A glide's raised floors (issue 31): a member's lower bound is its raised floor, no
    higher than its ceiling; the others keep their own; cleared,
    every floor is the module's own again."""
    members = ready(paper_rig)
    ids = members.update(0.0, None).ids
    ramp = paper_rig.safety.ramp_in
    t_min, t_max = members.full_bounds(ids)[0], members.ceilings(ids)
    members.floors = {ids[0]: 2.0 * t_min[0], ids[1]: 2.0 * t_max[1]}
    lo, hi = members.bounds(ids, 2 * ramp)
    assert lo[0] == pytest.approx(2.0 * t_min[0]) and lo[1] == pytest.approx(t_max[1])
    assert lo[2:] == pytest.approx(t_min[2:]) and hi == pytest.approx(t_max)
    members.floors.clear()
    assert members.bounds(ids, 2 * ramp)[0] == pytest.approx(t_min)


def test_a_member_lost_while_it_carried_keeps_its_share_ramped_out(paper_rig: Rig) -> None:
    members = ready(paper_rig, tension=100.0)
    ids = members.update(0.0, None).ids
    J = np.arange(6 * len(ids), dtype=float).reshape(6, len(ids))
    members.on_alive("left-up", False)
    members.update(0.01, (ids, J))
    k = ids.index("left-up")
    assert set(members.held) == {"left-up"}
    ramp = paper_rig.safety.ramp_in
    assert members.held_wrench(0.01) == pytest.approx(J[:, k] * 100.0)
    assert members.held_wrench(0.01 + ramp / 2) == pytest.approx(J[:, k] * 50.0)
    assert members.held_wrench(0.01 + ramp) == pytest.approx(np.zeros(6))
    assert members.held == {}  # ramped out: forgotten


def test_no_share_is_held_for_a_leaver_or_a_broken_cable(paper_rig: Rig) -> None:
    members = ready(paper_rig)
    ids = members.update(0.0, None).ids
    J = np.ones((6, len(ids)))
    leaving = dataclasses.replace(states_at(paper_rig, POSE)[0], faults=(LEAVING,))
    members.on_state(leaving, 0.0)
    members.bounds(ids, 0.0)  # where a leaver is noticed
    members.on_alive(leaving.id, False)
    members.update(0.01, (ids, J))
    assert members.held == {}
    members.members["right-low"].cable.verdict = "cable broken"
    members.update(0.02, (members.active, np.ones((6, len(members.active)))))
    assert "right-low" not in members.active and members.held == {}


def test_a_joining_member_no_longer_has_a_held_share(paper_rig: Rig) -> None:
    members = ready(paper_rig)
    ids = members.update(0.0, None).ids
    members.on_alive("left-up", False)
    members.update(0.01, (ids, np.ones((6, len(ids)))))
    assert "left-up" in members.held
    members.on_alive("left-up", True)
    members.on_state(states_at(paper_rig, POSE)[ids.index("left-up")], 0.02)
    assert "left-up" in members.update(0.02, None).joined and members.held == {}


def test_the_loop_rate_from_the_states_seq(paper_rig: Rig) -> None:
    members = ready(paper_rig)
    first = states_at(paper_rig, POSE, seq=1)[0]
    members.on_state(first, 0.0)
    members.on_state(dataclasses.replace(first, seq=1001), 1.0)
    assert members.loop_hz[members.index[first.id]] == pytest.approx(1000.0)


def test_a_reset_is_refused_while_the_cable_reads_slack(paper_rig: Rig) -> None:
    members = ready(paper_rig)
    member = members.members["right-low"]
    member.cable.verdict = member.out_reason = "cable broken"
    slack: ModuleState = dataclasses.replace(states_at(paper_rig, POSE, tension=0.0)[3])
    member.state = slack
    assert members.reset("right-low")  # still slack: refused with the reason
    member.state = states_at(paper_rig, POSE, tension=100.0)[3]
    assert members.reset("right-low") == "" and member.out_reason == ""
    with pytest.raises(KeyError, match="nobody"):
        members.reset("nobody")


def test_a_moving_member_is_ramped_to_its_floor_held_there_and_ramped_back(
        paper_rig: Rig) -> None:
    members = ready(paper_rig, tension=100.0)
    ids = members.update(0.0, None).ids
    ramp = paper_rig.safety.ramp_in
    members.bounds(ids, 2 * ramp)  # joined and ramped in
    with pytest.raises(ValueError, match="not a member"):
        Membership(paper_rig).begin_move("left-up", 0.0)
    members.begin_move("left-up", 2 * ramp)
    floor = paper_rig.module("left-up").t_min
    _, hi = members.bounds(ids, 2.5 * ramp)
    assert hi[0] == pytest.approx(100.0 + (floor - 100.0) / 2)
    assert not members.moved("left-up", 2.5 * ramp) and members.moved("left-up", 3.01 * ramp)
    lo, hi = members.bounds(ids, 10 * ramp)
    assert lo[0] == pytest.approx(floor) and hi[0] == pytest.approx(floor)  # held there
    assert members.placed(ids) == ids[1:]  # out of the pose estimate while it moves
    members.end_move("left-up", 10 * ramp)
    assert members.placed(ids) == ids
    _, hi = members.bounds(ids, 10.5 * ramp)
    t_max = members.ceilings(("left-up",))[0]
    assert hi[0] == pytest.approx(floor + (t_max - floor) / 2)  # ramped back in
