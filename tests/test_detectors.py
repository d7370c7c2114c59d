"""The broken-cable detector (schemas/detectors.py) pinned at each of its boundaries, in
seconds: just inside, no trip; just outside, a trip."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas.detectors import (
    CableRules,
    CableWatch,
    CableWatches,
    LoadCellRules,
    LoadCellWatch,
    cable_fall_rate,
)

RULES = CableRules()  # the defaults of the rig's [safety] table
FLOOR = 30.0
MS = 0.001


def taut(rules: CableRules = RULES, seconds: float = 0.3, every: float = MS) -> tuple[
        CableWatch, float]:
    """A watch fed a cable carrying 100 N for ``seconds``; the time of its last sample."""
    watch, t = CableWatch(rules, FLOOR), 0.0
    for _ in range(round(seconds / every)):
        t += every
        watch.update(t, 100.0, 100.0, False)
    return watch, t


def test_it_is_armed_only_after_the_taut_time() -> None:
    watch, t = taut(seconds=RULES.taut_time * 0.9)
    assert not watch.armed
    for k in range(10):  # cut now: a cable not yet armed is being taken up, not broken
        watch.update(t + (k + 1) * MS, 0.2, 100.0, False)
    assert watch.verdict == ""
    watch, t = taut(seconds=RULES.taut_time * 1.1)
    assert watch.armed


@pytest.mark.parametrize("every", [0.002, 0.004])
def test_samples_further_apart_than_the_snap_time_are_not_judged(every: float) -> None:
    """States 2 ms apart (500 Hz) can tell a snap; 4 ms apart (a coordinator at 250 Hz) cannot,
    against a snap time of 3 ms."""
    watch, t = taut(every=every)
    for k in range(5):
        watch.update(t + (k + 1) * every, 0.2, 100.0, False)
    assert (watch.verdict != "") is (every <= RULES.snap_time), watch.verdict


def test_a_snap_is_broken_once_it_stays_slack_for_the_confirm_time() -> None:
    watch, t = taut()
    confirm = round(RULES.confirm_time / MS)
    for k in range(confirm):
        assert watch.update(t + (k + 1) * MS, 0.2, 100.0, False) == ""
    assert watch.update(t + (confirm + 1) * MS, 0.2, 100.0, False).startswith("cable: broken")


def test_a_snap_that_recovers_within_the_confirm_time_is_noise() -> None:
    watch, t = taut()
    watch.update(t + MS, 0.2, 100.0, False)
    watch.update(t + 2 * MS, 95.0, 100.0, False)
    for k in range(3, 50):
        watch.update(t + k * MS, 100.0, 100.0, False)
    assert watch.verdict == ""


def test_a_cable_not_tracked_at_the_floor_is_not_judged_slack() -> None:
    watch, t = taut()
    for k in range(10):
        watch.update(t + (k + 1) * MS, 0.2, FLOOR * 0.9, False)  # let down on purpose
    assert watch.verdict == ""


def test_after_a_held_stretch_the_take_up_time_is_the_boundary() -> None:
    for stays, broken in ((0.9, False), (1.1, True)):
        watch, t = taut()
        watch.update(t + 0.1, 0.2, 100.0, False, driven=False)  # SAFE: held
        t += 0.2
        for k in range(round(RULES.takeup_time * stays / MS)):
            watch.update(t + k * MS, 0.2, 100.0, False)
        assert (watch.verdict != "") is broken, stays


def test_two_samples_never_confirm_a_break() -> None:
    """States at 500 Hz: slack in two of them (2 ms, the confirm time) is not enough, a third
    is (one sample after the first could still be noise: seen as a false trip of the
    coordinator's in the growing-rig test while its agent, at 1 kHz, found none)."""
    watch, t = taut(every=0.002)
    for k in range(2):
        assert watch.update(t + (k + 1) * 0.002, 0.2, 100.0, False) == ""
    assert watch.update(t + 3 * 0.002, 0.2, 100.0, False).startswith("cable: broken")


def _slackening(watch: CableWatch, t: float, per_ms: float, fall_rate: float) -> float:
    """Feed ``watch`` a cable falling from 100 N by ``per_ms`` N a millisecond to slack, its
    own motion explaining ``fall_rate`` N/s; the time of the first slack sample."""
    tension = 100.0
    while tension > 0.2:
        t += MS
        tension = max(tension - per_ms, 0.2)
        watch.update(t, tension, FLOOR, True, fall_rate=fall_rate)
    return t


@pytest.mark.parametrize("explained", [0.9, 1.1])
def test_a_fall_the_cables_own_motion_explains_is_no_snap(explained: float) -> None:
    """A tension loop that overshoots a setpoint falling to the floor pays its cable out
    slack (bridge32's paths, issue 34: 13 N a millisecond at 0.4 m/s on a 6.7 m cable of
    200 kN): a fall no faster than the cable's stiffness times its speed is no snap, and one
    faster is (the boundary, just either side: the last fall, 20 N to slack, is the
    fastest)."""
    per_ms = 20.0
    watch, t = taut()
    t = _slackening(watch, t, per_ms, explained * per_ms / MS)
    for k in range(5):
        watch.update(t + (k + 1) * MS, 0.2, FLOOR, False, fall_rate=explained * per_ms / MS)
    assert (watch.verdict == "") is (explained > 1.0), watch.verdict


@pytest.mark.parametrize("stays", [0.9, 1.1])
def test_an_explained_slackening_is_broken_only_if_it_stays_slack_while_taken_up(
        stays: float) -> None:
    """A slack cable whose fall was explained is taken up: taut again, it is whole (judged
    anew once taut a while); slack through the take-up time, it is broken (a cut the
    drum's paying out hid)."""
    watch, t = taut()
    t = _slackening(watch, t, 20.0, 2.2e4)
    for k in range(round(RULES.takeup_time * stays / MS)):
        watch.update(t + (k + 1) * MS, 0.2, FLOOR, False, fall_rate=2.2e4)
    assert (watch.verdict != "") is (stays > 1.0), stays
    if stays < 1.0:  # taken up: armed again only after the taut time
        t += RULES.takeup_time
        watch.update(t, 60.0, FLOOR, False)
        assert not watch.armed
        for k in range(round(RULES.taut_time * 1.1 / MS)):
            watch.update(t + (k + 1) * MS, 60.0, FLOOR, False)
        assert watch.armed and watch.verdict == ""


def test_a_cut_before_the_cable_is_armed_anew_is_caught_by_the_take_up() -> None:
    """A cable that carried, went slack a moment (a tension loop's overshoot) and is cut
    within the taut time of being taken up is not armed, but it carried: slack through the
    take-up time, it is broken (bridge32's lift, issue 34: such a cut went unseen while the
    drum reeled in at 1 m/s); one that never carried since it was taken up anew is not
    judged, however long its slack."""
    watch, t = taut()
    t = _slackening(watch, t, 20.0, 2.2e4)  # explained: taken up
    watch.update(t + MS, 60.0, FLOOR, False)  # taken up: armed anew
    t += 2 * MS
    assert not watch.armed and watch.verdict == ""
    for k in range(round(0.5 * RULES.taut_time / MS)):
        watch.update(t + k * MS, 100.0, FLOOR, False)
    t += RULES.taut_time / 2
    assert not watch.armed
    for k in range(round(RULES.takeup_time * 0.9 / MS)):
        watch.update(t + k * MS, 0.2, FLOOR, False)
    assert watch.verdict == ""
    for k in range(round(RULES.takeup_time * 0.2 / MS)):
        watch.update(t + RULES.takeup_time * 0.9 + k * MS, 0.2, FLOOR, False)
    assert watch.verdict.startswith("cable: broken"), watch.verdict
    fresh = CableWatch(RULES, FLOOR)
    for k in range(2000):  # 2 s of slack while taken up for the first time
        fresh.update((k + 1) * MS, 0.2, FLOOR, False)
    assert fresh.verdict == ""
    watch.rearm()  # rejoined: taken up anew, not judged until it carried again
    assert not watch._carried


def test_the_fall_rate_is_the_stiffness_times_the_speed() -> None:
    """200 kN over 6.7 m, paying out at 0.4 m/s and the payload at 0.25 m/s: 19.4 N a
    millisecond; taking in counts as standing."""
    assert cable_fall_rate(2e5, 6.7, 0.4, 0.25) * MS == pytest.approx(2e5 / 6.7 * 0.65e-3)
    assert cable_fall_rate(2e5, 6.7, -0.4, 0.25) == cable_fall_rate(2e5, 6.7, 0.0, 0.25)


def _memory(w: CableWatch) -> str:
    return repr(w.memory())  # repr: a nan equals a nan


@pytest.mark.parametrize("seed", range(12))
def test_the_watches_of_many_cables_judge_as_each_alone(seed: int) -> None:
    """A coordinator's detectors over arrays (issue 33) against one CableWatch per cable,
    on random streams that take up, hold, snap, drop, go slack slowly, stop being driven,
    read non-finite, come with gaps, and are cleared and rearmed: the same verdicts sample
    for sample, and each watch in the same state, the quiet samples taken together."""
    rng = np.random.default_rng(seed)
    floors = [0.0, 10.0, 30.0, 30.0, 60.0, 150.0] * 3
    n = len(floors)
    alone = [CableWatch(RULES, f) for f in floors]
    many = CableWatches(RULES, floors)
    tension = np.full(n, 5.0)
    cut = np.zeros(n, dtype=int)  # samples left of a cut cable reading slack
    t = np.zeros(n)
    verdicts = 0
    for step in range(3000):
        size = rng.integers(1, 12) if rng.random() < 0.2 else rng.integers(12, n + 1)
        idx = np.sort(rng.choice(n, size=size, replace=False))  # a few cables, or most
        m = len(idx)
        t[idx] += np.where(rng.random(m) < 0.05, rng.uniform(0.002, 0.02, m), 0.001)
        event = rng.random(m)
        cut[idx] = np.where(event < 0.004, rng.integers(1, 12, m), np.maximum(cut[idx] - 1, 0))
        tension[idx] = np.where(cut[idx] > 0, rng.uniform(0.0, 2.0, m),  # cut
                                np.where(event < 0.02, tension[idx] * 0.4,  # a drop
                                         np.clip(tension[idx] + rng.normal(3.0, 8.0, m),
                                                 -5.0, 400.0)))
        readings = tension[idx].copy()
        readings[rng.random(m) < 0.003] = math.nan
        tracked = np.where(rng.random(m) < 0.9, np.array(floors)[idx] + 20.0, -math.inf)
        paying = rng.random(m) < 0.3
        driven = rng.random(m) < 0.93
        gap = np.where(rng.random(m) < 0.5, math.nan, rng.uniform(0.0005, 0.01, m))
        fall_rate = np.where(rng.random(m) < 0.5, 0.0, rng.uniform(0.0, 3e4, m))
        expected = []
        for k, i in enumerate(idx.tolist()):
            v = alone[i].update(float(t[i]), float(readings[k]), float(tracked[k]),
                                bool(paying[k]), bool(driven[k]),
                                None if math.isnan(gap[k]) else float(gap[k]),
                                float(fall_rate[k]))
            if v:
                expected.append((k, v))
        got = many.update(idx, t[idx].copy(), readings, tracked, paying, driven, gap,
                          fall_rate)
        assert got == expected, step
        assert [many.verdict(i) for i in range(n)] == [w.verdict for w in alone], step
        verdicts += len(expected)
        if step % 29 == 0:  # a fault reset, or a cable to take up anew
            i = int(rng.integers(n))
            if rng.random() < 0.5:
                alone[i].clear()
                many.watch(i).clear()
            else:
                alone[i].rearm()
                many.watch(i).rearm()
        if step % 50 == 49:  # each watch's whole memory (its next sample then alone)
            for i in range(n):
                assert _memory(many.watch(i)) == _memory(alone[i]), (step, i)
    assert many.together > 10000, "most samples were taken together"
    assert verdicts > 0, "and cables were judged broken"


LOAD_CELL = LoadCellRules()
FRICTION = 10.0  # N: the paper rig's drives' Coulomb friction at the cable


@pytest.mark.parametrize("off", [0.95, 1.05])
def test_a_load_cell_off_the_current_beyond_the_friction_is_judged_wrong(off: float) -> None:
    """A reading a steady ``off`` times the bound (the friction plus ``disagree``) from the
    current's tension: inside, never; outside, once its average has been past the bound
    for ``disagree_time``."""
    watch = LoadCellWatch(LOAD_CELL, FRICTION)
    gap = off * (FRICTION + LOAD_CELL.disagree)
    found = None
    for k in range(2000):
        t = (k + 1) * MS
        if watch.update(t, 100.0 + gap + (k % 7) * 0.1, 100.0 + gap, 100.0, True) and \
                found is None:
            found = t
    assert (found is not None) is (off > 1.0), found
    if found is not None:  # the average's rise to the bound, then the time past it
        rise = -LOAD_CELL.average_time * math.log(1.0 - 1.0 / off)
        assert found == pytest.approx(rise + LOAD_CELL.disagree_time, abs=3 * MS)
        assert watch.verdict.startswith("sensor: load cell reads")


@pytest.mark.parametrize("moved", [0.9, 1.1])
def test_a_load_cell_that_repeats_its_reading_while_the_current_moves_is_stuck(
        moved: float) -> None:
    """The very same reading for ``stuck_time`` while the current's tension moved by
    ``moved`` times the bound: stuck past it; not before the stuck time; not while the
    cable is not driven."""
    bound = FRICTION + LOAD_CELL.disagree
    watch = LoadCellWatch(LOAD_CELL, FRICTION)
    steps = round(LOAD_CELL.stuck_time / MS) + 5
    for k in range(steps):  # the current's tension ramps by moved x bound, the cell stuck
        watch.update((k + 1) * MS, 100.0, 100.0, 100.0 + moved * bound * k / (steps - 1),
                     True)
    assert watch.verdict.startswith("sensor: load cell stuck") is (moved > 1.0), watch.verdict
    early = LoadCellWatch(LOAD_CELL, FRICTION)
    for k in range(round(LOAD_CELL.stuck_time / MS) - 2):
        early.update((k + 1) * MS, 100.0, 100.0, 100.0 + 2 * bound, True)
    assert early.verdict == ""
    braked = LoadCellWatch(LOAD_CELL, FRICTION)
    for k in range(500):
        braked.update((k + 1) * MS, 100.0, 100.0, 300.0, False)
    assert braked.verdict == ""
