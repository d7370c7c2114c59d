"""One module's core, directly: modes and staleness, setpoint checks, the tension loop."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from agents.controller import (
    ARRIVAL_ACCEL,
    SetpointGuard,
    TensionController,
    TensionGains,
    Winch,
)
from agents.core import LOADED_MARGIN, AgentCore, Frame, unit_vector
from schemas.messages import ModuleMode, SetpointMode, TensionSetpoint
from schemas.rig import Rig
from schemas.rigfile import load_rig
from tests.support.rigs import PAPER_RIG, held_current

DT = 1e-3
EPOCH = 1_765_670_400_000  # a coordinator's epoch: its start in ms
SEQ = itertools.count(1000)  # the setpoints' seq, strictly increasing as a coordinator's


PAPER = load_rig(PAPER_RIG)


def frame(t: float, tension: float = 30.0) -> Frame:
    """A still drum's frame, its current the one that holds ``tension``."""
    return Frame(load_cell=tension, yaw=math.pi, pitch=-0.6, drum_angle=40.0, drum_speed=0.0,
                 current=held_current(PAPER, tension), t=t)


def setpoint(tension: float, seq: int = 1, epoch: int = EPOCH,
             mode: SetpointMode = SetpointMode.ACTIVE) -> TensionSetpoint:
    return TensionSetpoint(id="left-up", seq=seq, epoch=epoch, tension=tension,
                           mode=mode)


@pytest.fixture
def core(paper_rig: Rig) -> AgentCore:
    c = AgentCore(paper_rig, paper_rig.module("left-up"))
    c.on_coordinator(EPOCH, True)
    return c


def run(core: AgentCore, start: float, seconds: float, tension: float | None = 30.0,
        every: int = 0, value: float = 100.0) -> float:
    """Step for ``seconds`` (a setpoint of ``value`` every ``every`` steps if given); the load
    cell reads ``tension``, or with None what the module tracks (an ideal drive)."""
    t = start
    for k in range(round(seconds / DT)):
        if every and k % every == 0:
            core.on_setpoint(setpoint(value, seq=next(SEQ)), t)
        core.step(frame(t, core.guard.tracked if tension is None else tension), t)
        t += DT
    return t


def test_standby_holds_pretension_then_tracks(core: AgentCore, paper_rig: Rig) -> None:
    spec = paper_rig.module("left-up")
    command, state = core.step(frame(0.0, 0.0), 0.0)
    assert state.mode is ModuleMode.STANDBY and not command.brake
    assert state.tension_cmd == pytest.approx(spec.t_min)
    t = run(core, DT, 0.1, every=2)
    assert core.mode is ModuleMode.ACTIVE
    # rate limited toward the 100 N asked, from Tmin: there after (100 - 30) / rate
    assert core.guard.tracked == pytest.approx(100.0)
    _, state = core.step(frame(t), t)
    assert state.tension_cmd == pytest.approx(100.0)


def test_standby_keeps_a_loaded_cable_locked(core: AgentCore, paper_rig: Rig) -> None:
    """A restarted module whose cable already carries the payload drops nothing: STANDBY
    locks it instead of easing it to the pretension."""
    loaded = paper_rig.module("left-up").t_min + LOADED_MARGIN + 50.0
    for k in range(50):
        command, state = core.step(frame(k * DT, loaded), k * DT)
        assert state.mode is ModuleMode.STANDBY and command.brake
    fresh = AgentCore(paper_rig, paper_rig.module("left-up"))
    command, _ = fresh.step(frame(0.0, paper_rig.module("left-up").t_min), 0.0)
    assert not command.brake  # an unloaded cable is held at Tmin by the motor


@pytest.mark.parametrize("margin", [0.9, 1.1])
def test_hold_and_safe_start_at_their_thresholds(core: AgentCore, paper_rig: Rig,
                                                 margin: float) -> None:
    """ACTIVE just before ``hold_after``, HOLD just after; HOLD just before ``safe_after``,
    SAFE just after (the rig's own settings)."""
    hold_after, safe_after = paper_rig.safety.hold_after, paper_rig.safety.safe_after
    t = run(core, 0.0, 0.1, every=1)  # a setpoint at every step, the last one at t - DT
    last = t - DT
    core.step(frame(last + hold_after * margin), last + hold_after * margin)
    assert core.mode is (ModuleMode.ACTIVE if margin < 1 else ModuleMode.HOLD)
    core.step(frame(last + safe_after * margin), last + safe_after * margin)
    assert core.mode is (ModuleMode.HOLD if margin < 1 else ModuleMode.SAFE)


def test_hold_keeps_the_last_setpoint_and_never_extrapolates(core: AgentCore,
                                                             paper_rig: Rig) -> None:
    t = 0.0
    for k in range(200):  # a rising series: 60, 60.5, 61 ... N, one every 2 ms
        if k % 2 == 0:
            core.on_setpoint(setpoint(60.0 + 0.25 * k, seq=next(SEQ)), t)
        core.step(frame(t, 60.0 + 0.25 * k), t)
        t += DT
    last = 60.0 + 0.25 * 198
    t = run(core, t, paper_rig.safety.hold_after * 3, tension=last)
    assert core.mode is ModuleMode.HOLD
    # tracks the last value received, not where the series was heading
    assert core.guard.tracked == pytest.approx(last)
    run(core, t, paper_rig.safety.safe_after * 0.5, tension=last)
    assert core.guard.tracked == pytest.approx(last)


def test_safe_after_a_timeout_resumes_bumplessly(core: AgentCore, paper_rig: Rig) -> None:
    t = run(core, 0.0, 0.2, every=2)
    t = run(core, t, paper_rig.safety.safe_after * 1.2)
    assert core.mode is ModuleMode.SAFE
    command, _ = core.step(frame(t), t)
    assert command.brake  # SAFE locks the cable length
    # leaves SAFE when setpoints flow again: from the tension it holds at rest, then its
    # rate gathered within the rate's limit of change and held within the rate limit
    core.on_setpoint(setpoint(300.0, seq=next(SEQ)), t)
    _, state = core.step(frame(t + DT, 80.0), t + DT)
    assert state.mode is ModuleMode.ACTIVE
    rate = paper_rig.module("left-up").tension_rate_max
    assert 80.0 < state.tension_cmd <= 80.0 + rate * DT + 1e-9  # from what it held
    commanded = [state.tension_cmd]
    for k in range(2, 60):
        core.on_setpoint(setpoint(300.0, seq=next(SEQ)), t + k * DT)
        commanded.append(core.step(frame(t + k * DT, 80.0), t + k * DT)[1].tension_cmd)
    steps = np.diff(commanded)
    assert steps.max() == pytest.approx(rate * DT)  # at its limit once gathered
    assert paper_rig.control.winch_feedforward  # the S-curve: the rate gathered, not stepped
    assert np.diff(steps).max() <= paper_rig.control.tension_accel_max * DT * DT + 1e-9


def test_coordinator_token_gone_means_safe(core: AgentCore) -> None:
    t = run(core, 0.0, 0.1, every=2)
    core.on_coordinator(EPOCH, False)
    core.step(frame(t), t)
    assert core.mode is ModuleMode.SAFE
    assert not core.on_setpoint(setpoint(100.0, seq=10_000), t)  # no live coordinator


def test_estop_needs_an_explicit_release(core: AgentCore) -> None:
    t = run(core, 0.0, 0.1, every=2)
    core.on_estop(True)
    t = run(core, t, 0.05, every=2)
    assert core.mode is ModuleMode.SAFE  # setpoints keep flowing, the e-stop holds
    core.on_estop(False)
    t = run(core, t, 0.05, every=2)
    assert core.mode is ModuleMode.ACTIVE


def test_only_the_commanding_coordinators_epoch_is_followed(core: AgentCore) -> None:
    assert core.on_setpoint(setpoint(100.0, epoch=EPOCH), 0.0)
    # a forged epoch far above the coordinator's (a millisecond timestamp: 2**62 will do)
    assert not core.on_setpoint(setpoint(300.0, epoch=2**62), 0.0)
    assert "is not the commanding coordinator's" in core.reject_reason
    # ... changes nothing: the real coordinator's next setpoint is still followed
    assert core.on_setpoint(setpoint(110.0, epoch=EPOCH, seq=2), 0.001)
    assert core.wanted == 110.0
    assert not core.on_setpoint(setpoint(100.0, epoch=EPOCH - 1), 0.0)  # a replayed old one
    other = TensionSetpoint(id="right-up", seq=1, epoch=EPOCH, tension=50.0)
    assert not core.on_setpoint(other, 0.0)
    assert core.rejected == 3


def test_a_new_coordinator_takes_over_with_its_own_epoch(core: AgentCore) -> None:
    t = run(core, 0.0, 0.1, every=2)
    core.on_coordinator(EPOCH, False)  # the first coordinator is gone
    assert not core.on_setpoint(setpoint(100.0, epoch=EPOCH), t)
    new = EPOCH + 5000
    core.on_coordinator(new, True)
    assert core.commanding_epoch == new
    assert not core.on_setpoint(setpoint(100.0, epoch=EPOCH), t)  # the old one's, replayed
    assert core.on_setpoint(setpoint(100.0, epoch=new), t)


def test_setpoints_are_clamped_and_rate_limited(core: AgentCore, paper_rig: Rig) -> None:
    spec = paper_rig.module("left-up")
    t = run(core, 0.0, 0.01, every=1, value=5000.0, tension=None)
    assert core.guard.tracked <= spec.t_min + spec.tension_rate_max * 0.011 + 1e-9
    run(core, t, 1.0, every=1, value=5000.0, tension=None)
    assert core.mode is ModuleMode.ACTIVE
    assert core.guard.tracked == pytest.approx(spec.t_max)
    guard = SetpointGuard(30.0, 400.0, 1000.0)
    assert guard.track(-50.0, 1.0) == 30.0


def test_an_arrival_reports_a_bounded_change_of_rate() -> None:
    guard = SetpointGuard(30.0, 400.0, 4000.0, accel_max=1e5)
    for _ in range(20):  # moving up at speed
        guard.track(300.0, 0.001)
    assert guard.rate > 1000.0
    guard.track(guard.tracked + 0.5, 0.001)  # the setpoint wobbles to just ahead: it arrives
    assert guard.rate == 0.0
    assert abs(guard.accel) <= ARRIVAL_ACCEL * 1e5  # not the rate over a millisecond
    unshaped = SetpointGuard(30.0, 400.0, 4000.0)
    unshaped.track(300.0, 0.001)
    assert unshaped.rate == 4000.0 and unshaped.accel == 0.0  # steps, nothing to feed forward


def test_only_a_move_is_shaped_the_qps_stream_passes_within_the_rate_limit() -> None:
    """The QP's setpoints change a few newtons a cycle: each passes at once (an S-curve on
    each would lag the pose loop); a jump of more than ``move`` is shaped until it arrives."""
    guard = SetpointGuard(30.0, 400.0, 4000.0, accel_max=1e5, move=20.0)
    guard.start_from(100.0)
    for k in range(1, 20):  # a stream of 3 N changes every 2 ms (a tension step of 1 ms)
        guard.track(100.0 + 3.0 * k, 0.001)
        assert guard.track(100.0 + 3.0 * k, 0.001) == pytest.approx(100.0 + 3.0 * k)
        assert not guard.moving and guard.accel == 0.0
    start = guard.tracked
    guard.track(start + 50.0, 0.001)  # a jump: a move, its rate's change bounded
    assert guard.moving and guard.tracked - start <= 1e5 * 0.001**2 + 1e-9
    for _ in range(200):
        guard.track(start + 50.0, 0.001)
    assert guard.tracked == pytest.approx(start + 50.0) and not guard.moving


def test_the_friction_does_not_follow_the_qps_wobble() -> None:
    """A reference that wobbles +-5 N every 2 ms gets next to no friction feed-forward; a
    move of 50 N gets the whole Coulomb force until it arrives."""
    winch = Winch(coulomb=10.0, viscous=2.0, mass=0.56)
    c = TensionController(TensionGains(0.3, 20.0, 0.0, 150.0), 21.0, 20.0, winch, 500.0)
    pushed = [c.feed_forward(0.0, 2500.0 * (-1) ** k, 0.0, 0.0, 0.002) for k in range(200)]
    assert max(abs(f) for f in pushed[-50:]) < 0.2 * winch.coulomb
    c.reset()
    assert c.feed_forward(40.0, 2000.0, 0.0, 0.0, 0.002, to_go=45.0) == winch.coulomb
    # arrived: no move any more, the rate's low-pass (50 ms) decays; the static friction holds
    rest = [c.feed_forward(0.2, 0.0, 0.0, 0.0, 0.002) for _ in range(150)]
    assert 0.0 < rest[0] < winch.coulomb and rest[-1] < 0.05 * winch.coulomb


def test_non_finite_reading_is_a_fault(core: AgentCore) -> None:
    bad = Frame(float("nan"), 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    command, state = core.step(bad, 0.0)
    assert state.mode is ModuleMode.FAULT and command.brake
    assert state.faults


def test_unit_vector_points_from_the_payload_to_the_exit_point() -> None:
    # the encoders see the cable leave the exit point straight down: u points straight up
    u = unit_vector(0.0, -math.pi / 2)
    assert u == pytest.approx((0.0, 0.0, 1.0), abs=1e-12)


def test_tension_controller_feed_forward_and_limits() -> None:
    c = TensionController(TensionGains(0.3, 20.0, 0.0, 150.0), newtons_per_amp=21.0,
                          current_limit=20.0)
    assert c.step(105.0, 105.0, DT) == pytest.approx(105.0 / 21.0)  # no error: feed-forward
    assert c.step(105.0, 95.0, DT) > 105.0 / 21.0  # under tension: more current
    assert c.step(1e6, 0.0, DT) == 20.0  # clamped to the current limit
    with pytest.raises(ValueError, match="newtons_per_amp"):
        TensionController(TensionGains(1, 1, 0, 1), 0.0, 1.0)


def test_no_frame_for_the_frame_timeout_is_a_fault_that_is_published(
        core: AgentCore, paper_rig: Rig) -> None:
    t = run(core, 0.0, 0.05, every=2)
    timeout = paper_rig.safety.frame_timeout
    assert core.no_frame(t + timeout * 0.9) is None and core.mode is not ModuleMode.FAULT
    state = core.no_frame(t + timeout * 1.1, stamp=12.0)
    assert state is not None and state.mode is ModuleMode.FAULT
    assert state.faults == ("sensor: no frame",) and state.stamp == 12.0
    assert core.reset(t + timeout * 1.1) == "reset refused: no hardware frame"
    # frames come back: still FAULT, an e-stop's release clears no fault; a reset does
    t = run(core, t + timeout * 1.2, 0.05, every=2)
    assert core.mode is ModuleMode.FAULT
    core.on_estop(True)
    core.on_estop(False)
    t = run(core, t, 0.05, every=2)
    assert core.mode is ModuleMode.FAULT
    assert core.reset(t) == ""
    run(core, t, 0.05, every=2)
    assert core.mode is ModuleMode.ACTIVE and not core.faults


def test_a_tension_that_does_not_follow_is_an_actuator_fault(core: AgentCore,
                                                             paper_rig: Rig) -> None:
    s = paper_rig.safety
    t = run(core, 0.0, 0.1, every=2, value=200.0, tension=None)
    assert core.mode is ModuleMode.ACTIVE
    # the drum jams: the load cell stays at 100 N while the module tracks 200 N
    off = 200.0 - 100.0
    assert off > s.follow_error_max
    t = run(core, t, s.follow_error_time * 0.8, every=2, value=200.0, tension=100.0)
    assert core.mode is ModuleMode.ACTIVE  # not yet
    run(core, t, s.follow_error_time * 0.4, every=2, value=200.0, tension=100.0)
    assert core.mode is ModuleMode.FAULT
    assert core.faults == ["actuator: tension does not follow its command"]
    command, _ = core.step(frame(t + 1.0, 100.0), t + 1.0)
    assert command.brake  # FAULT locks the cable


def test_step_times_keep_the_newest_oldest_first() -> None:
    from agents.service import StepTimes

    times = StepTimes(5)
    assert times.snapshot().size == 0
    for t in range(3):
        times.append(float(t))
    assert times.snapshot().tolist() == [0.0, 1.0, 2.0]
    for t in range(3, 12):
        times.append(float(t))
    assert times.snapshot().tolist() == [9.0, 10.0, 11.0]  # the ring's 5 less its 2 oldest


def test_flips_between_active_and_hold_are_logged_once_a_second_with_their_count() -> None:
    from agents.service import ModeLog

    log = ModeLog(every=1.0)
    A, H, S = ModuleMode.ACTIVE, ModuleMode.HOLD, ModuleMode.SAFE
    assert log.line(A, H, 10.0) == "ACTIVE -> HOLD"
    assert log.line(H, A, 10.004) is None and log.line(A, H, 10.5) is None
    assert log.line(H, A, 11.1) == ("HOLD -> ACTIVE (3 flips between ACTIVE and HOLD since the "
                                    "last said: setpoints late)")
    assert log.line(A, S, 11.2) == "ACTIVE -> SAFE"  # any other change is said at once
    assert log.line(S, A, 11.201) == "SAFE -> ACTIVE"
