"""One module's core, directly: modes and staleness, setpoint checks, the tension loop."""

from __future__ import annotations

import math

import pytest

from agents.controller import SetpointGuard, TensionController, TensionGains
from agents.core import AgentCore, Frame, unit_vector
from schemas.messages import ModuleMode, SetpointMode, TensionSetpoint
from schemas.rig import Rig

DT = 1e-3


def frame(t: float, tension: float = 30.0) -> Frame:
    return Frame(load_cell=tension, yaw=math.pi, pitch=-0.6, drum_angle=40.0, drum_speed=0.0,
                 current=1.0, t=t)


def setpoint(tension: float, seq: int = 1, epoch: int = 5,
             mode: SetpointMode = SetpointMode.ACTIVE) -> TensionSetpoint:
    return TensionSetpoint(id="left-up", seq=seq, epoch=epoch, tension=tension, ttl_ms=6.0,
                           mode=mode)


@pytest.fixture
def core(paper_rig: Rig) -> AgentCore:
    c = AgentCore(paper_rig, paper_rig.module("left-up"))
    c.on_coordinator(True)
    return c


def run(core: AgentCore, start: float, seconds: float, tension: float = 30.0,
        every: int = 0, value: float = 100.0) -> float:
    """Step for ``seconds`` (a setpoint of ``value`` every ``every`` steps if given)."""
    t = start
    for k in range(round(seconds / DT)):
        if every and k % every == 0:
            core.on_setpoint(setpoint(value, seq=k + 1), t)
        core.step(frame(t, tension), t)
        t += DT
    return t


def test_standby_holds_pretension_then_tracks(core: AgentCore) -> None:
    command, state = core.step(frame(0.0, 0.0), 0.0)
    assert state.mode is ModuleMode.STANDBY and not command.brake
    assert state.tension_cmd == pytest.approx(30.0)
    t = run(core, DT, 0.1, every=2)
    assert core.mode is ModuleMode.ACTIVE
    _, state = core.step(frame(t), t)
    assert state.tension_cmd > 30.0  # rate limited toward 100 N


def test_hold_after_three_periods_then_safe(core: AgentCore, paper_rig: Rig) -> None:
    t = run(core, 0.0, 0.2, every=2)
    assert core.mode is ModuleMode.ACTIVE
    hold_after, safe_after = paper_rig.safety.hold_after, paper_rig.safety.safe_after
    t = run(core, t, hold_after + 0.002)
    assert core.mode is ModuleMode.HOLD
    tracked = core.guard.tracked
    t = run(core, t, 0.01)
    assert core.guard.tracked == pytest.approx(tracked, abs=1.0)  # keeps, never extrapolates
    t = run(core, t, safe_after)
    assert core.mode is ModuleMode.SAFE
    command, _ = core.step(frame(t), t)
    assert command.brake  # SAFE locks the cable length
    # leaves SAFE bumplessly when setpoints flow again: from the tension it holds
    core.on_setpoint(setpoint(300.0, seq=999), t)
    _, state = core.step(frame(t + DT, 80.0), t + DT)
    assert state.mode is ModuleMode.ACTIVE
    assert state.tension_cmd == pytest.approx(80.0, abs=10.0)


def test_coordinator_token_gone_means_safe(core: AgentCore) -> None:
    t = run(core, 0.0, 0.1, every=2)
    core.on_coordinator(False)
    core.step(frame(t), t)
    assert core.mode is ModuleMode.SAFE
    assert not core.on_setpoint(setpoint(100.0, seq=10_000), t)  # no live coordinator


def test_estop_needs_an_explicit_release(core: AgentCore) -> None:
    t = run(core, 0.0, 0.1, every=2)
    core.on_estop(True)
    t = run(core, t, 0.05, every=2)
    assert core.mode is ModuleMode.SAFE  # setpoints keep flowing, the e-stop holds
    core.release()
    t = run(core, t, 0.05, every=2)
    assert core.mode is ModuleMode.ACTIVE


def test_lower_epoch_and_foreign_setpoints_are_refused(core: AgentCore) -> None:
    assert core.on_setpoint(setpoint(100.0, epoch=7), 0.0)
    assert not core.on_setpoint(setpoint(100.0, epoch=6), 0.0)
    other = TensionSetpoint(id="right-up", seq=1, epoch=9, tension=50.0, ttl_ms=6.0)
    assert not core.on_setpoint(other, 0.0)
    assert core.rejected == 2


def test_setpoints_are_clamped_and_rate_limited(core: AgentCore, paper_rig: Rig) -> None:
    spec = paper_rig.module("left-up")
    t = run(core, 0.0, 0.01, every=1, value=5000.0)
    assert core.guard.tracked <= spec.t_min + spec.tension_rate_max * 0.011 + 1e-9
    run(core, t, 1.0, every=1, value=5000.0)
    assert core.guard.tracked == pytest.approx(spec.t_max)
    guard = SetpointGuard(30.0, 400.0, 1000.0)
    assert guard.track(-50.0, 1.0) == 30.0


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
    # frames come back: still FAULT until an explicit release
    run(core, t + timeout * 1.2, 0.05, every=2)
    assert core.mode is ModuleMode.FAULT
    core.release()
    run(core, t + timeout * 1.3, 0.05, every=2)
    assert core.mode is ModuleMode.ACTIVE
