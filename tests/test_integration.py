"""Multi-process integration tests: the sim, one agent per module and the coordinator as
separate OS processes over zenoh, on 127.0.0.1 only, a free port per rig, multicast scouting
off, every child cleaned up.

The session's plain rig (``plain_rig``) runs through the holding tests, reset to its hold
before each (lift and hold, its publish rates, a second coordinator, an e-stop, lose an agent,
restart it, lose the coordinator, a new coordinator): each stands on its own.
Every wait is bounded in time and count, and waits for the event itself. Bounds in time come
from the processes' own stamps, with the stall the machine imposed, seen in those stamps,
added: the VM stalls processes for up to ~120 ms now and then.
"""

from __future__ import annotations

import asyncio
import itertools
import math
import signal
import time

import numpy as np
import pytest

from agents.core import module_info
from schemas import keys
from schemas.codec import Message
from schemas.errors import SchemaError
from schemas.link import CoordinatorCycle, FaultKind, SimDisturbance, SimFault
from schemas.messages import (
    EStop,
    MocapPose,
    ModuleMode,
    ModuleState,
    OperatorCommand,
    OperatorReply,
    SetpointMode,
    TensionSetpoint,
)
from tests.support.commands import cli, until
from tests.support.rigs import PAPER_RIG, tension_range
from tests.support.running import RunningRig

pytestmark = pytest.mark.integration

ALL = ("left-up", "left-low", "right-up", "right-low")
PEER_GONE = 0.05
"""How soon a SIGKILLed peer must be acted on. zenoh's detection of a killed peer's closed
link took 6-33 ms here (median 16 ms over 10 kills on this loaded 2-core VM): 50 ms."""
QP_PERIOD = 0.002


@pytest.fixture
def holding_rig(plain_rig: RunningRig) -> RunningRig:
    """The session's plain rig, reset to its hold before each test."""
    return plain_rig


@pytest.fixture
def sim_holding_rig(sim_rig: RunningRig) -> RunningRig:
    """The session's plain rig on the sim's clock, reset to its hold before each test: for
    the tests of hostile traffic, which judge what the rig does with it, not its timing (on
    the wall clock a machine too slow for the 500 Hz QP fails them for that alone)."""
    return sim_rig


NEAR_STATE = 10
"""Loop steps: the state a setpoint answers, or one this near it (10 ms at 1 kHz: a held
tension's), when the observer missed that one (its states are best effort: a loaded
machine's zenoh dropped one in a clean-clone run)."""


def held_when_answered(rig: RunningRig, module_id: str, setpoint: TensionSetpoint) -> float:
    """The tension the module measured in the state a setpoint answers (its ``state_seq``),
    or in the newest within :data:`NEAR_STATE` steps of it (the newest: a restarted agent
    counts its states from 1 again)."""
    near = None
    for seen in reversed(list(rig.observer.states.get(module_id, ()))):  # a copy: it grows
        state = seen.message
        if state.seq == setpoint.state_seq:  # type: ignore[attr-defined]
            return float(state.tension)  # type: ignore[attr-defined]
        if near is None and abs(state.seq - setpoint.state_seq) <= NEAR_STATE:  # type: ignore[attr-defined]
            near = float(state.tension)  # type: ignore[attr-defined]
    if near is not None:
        return near
    raise AssertionError(f"{module_id}: no state {setpoint.state_seq} seen, nor one within "
                         f"{NEAR_STATE} steps of it")


def assert_bumpless(rig: RunningRig, module_id: str, first: TensionSetpoint) -> None:
    """A new coordinator's first setpoint seen starts from what the module held: its first
    cycle pins the module at the tension of the state it answers, and the bounds widen by the
    module's range over ramp_in from there (this observer may miss a new publisher's first
    few setpoints: their count is in ``seq``)."""
    held = held_when_answered(rig, module_id, first)
    elapsed = (first.seq - 1) * QP_PERIOD
    allowed = tension_range(rig.rig, module_id) * min(elapsed / rig.rig.safety.ramp_in, 1.0)
    assert abs(first.tension - held) <= allowed + rig.rig.safety.setpoint_step_max, \
        f"{module_id}: setpoint {first.seq} at {first.tension:.1f} N, it held {held:.1f} N"


def largest_gap(stamps: list[float]) -> float:
    """The longest time between two consecutive stamps (0 for fewer than two)."""
    return float(np.max(np.diff(np.sort(stamps)))) if len(stamps) > 1 else 0.0


# --------------------------------------------------------------------------- holding rig


async def test_lifts_and_holds_the_paper_payload(sim_rig: RunningRig) -> None:
    """On the sim's clock: the hold is the software's, whatever this machine's speed."""
    ok = await until(lambda: sim_rig.settled(ALL), timeout=60.0)
    assert ok, f"not settled: {sim_rig.position()}, members {sim_rig.members()}\n" + \
        sim_rig.where()
    start = time.monotonic()
    await asyncio.sleep(2.0)  # a window to watch, not a synchronisation
    assert sim_rig.worst_excursion(start, sim_rig.target) < 0.01


async def test_state_and_status_go_out_at_their_rates(sim_rig: RunningRig) -> None:
    """The wire contract on the rig's own clock (the sim's: counted against its steps and
    its simulated time): every loop steps on every frame, at 1 kHz; ModuleState every other
    step, 500 Hz; CoordinatorStatus 10-50 Hz; and the status says the clock it follows."""
    assert await sim_rig.until(lambda: sim_rig.settled(ALL, 0.02), 60.0), sim_rig.where()
    start = time.monotonic()
    await sim_rig.elapse(2.5)  # of the rig's time
    poses = sim_rig.observer.since(sim_rig.observer.poses, start)
    assert len(poses) > 10, "too few true poses"
    sim_steps = poses[-1].message.seq - poses[0].message.seq
    sim_span = poses[-1].message.t - poses[0].message.t
    assert sim_steps / sim_span == pytest.approx(sim_rig.rig.rates.sim, rel=0.01)
    for module_id in ALL:
        states: list[ModuleState] = [s.message for s in sim_rig.observer.since(
            sim_rig.observer.states, start, module_id)]
        assert len(states) > 100, f"{module_id}: {len(states)} states"
        # seq counts loop steps: a state goes out every other step (500 Hz of a 1 kHz loop)
        steps = max(s.seq for s in states) - min(s.seq for s in states)
        per_step = (len(states) - 1) / steps
        assert per_step >= 0.5 * 0.97, f"{module_id}: a state every {1 / per_step:.1f} steps"
        # it steps on every frame of its hardware: 1 kHz of the rig's time
        assert steps >= 0.97 * sim_steps, f"{module_id}: {steps} steps, {sim_steps} frames"
    statuses = sim_rig.observer.since(sim_rig.observer.status, start)
    assert len(statuses) > 10, f"{len(statuses)} status messages in 2.5 s of the rig's time"
    rate = (len(statuses) - 1) / sim_span
    assert 10.0 <= rate <= 50.0, f"status at {rate:.1f} Hz of the rig's time"
    last = statuses[-1].message
    assert last.clock == "sim" and last.qp_hz == pytest.approx(500.0, rel=0.03)
    assert min(last.loop_hz) == pytest.approx(1000.0, rel=0.03)
    assert 0.0 < last.realtime_factor <= 1.1


async def test_status_command_shows_the_running_rig(holding_rig: RunningRig) -> None:
    out = cli("coordinator", "status", "--rig", str(PAPER_RIG), "--connect",
              holding_rig.procs.hub, "--timeout", "10", timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "ACTIVE" in out.stdout
    assert all(m in out.stdout for m in ALL)
    assert "QP" in out.stdout and "pose err" in out.stdout and "tension loops" in out.stdout


async def test_a_second_coordinator_stands_by(holding_rig: RunningRig) -> None:
    assert await until(lambda: holding_rig.settled(ALL, 0.02), timeout=30.0), \
        holding_rig.where()
    epochs_before = {s.epoch for s in holding_rig.setpoints("left-up", time.monotonic() - 0.5)}
    assert len(epochs_before) == 1
    t_start = time.monotonic()
    holding_rig.procs.start_coordinator("coordinator-2")
    log = holding_rig.logs / "coordinator-2.log"
    assert await until(lambda: log.exists() and "standing by" in log.read_text(), 30.0), \
        holding_rig.where()
    await asyncio.sleep(1.0)  # it has decided: watch a second of setpoints after that
    epochs = {s.epoch for s in holding_rig.setpoints("left-up", t_start)}
    assert epochs == epochs_before, "the second coordinator commanded the rig"
    assert holding_rig.procs.stop("coordinator-2") == 0
    assert holding_rig.settled(ALL, 0.02)


async def test_estop_locks_every_cable_until_released(holding_rig: RunningRig) -> None:
    assert await until(lambda: holding_rig.settled(ALL, 0.02), timeout=30.0), \
        holding_rig.where()
    origin = holding_rig.position()
    t0 = time.monotonic()
    out = cli("estop", "--rig", str(PAPER_RIG), "--connect", holding_rig.procs.hub,
              "--reason", "test", timeout=60)
    assert out.returncode == 0 and "ENGAGED" in out.stdout, out.stdout + out.stderr

    def all_safe() -> bool:
        return all((s := holding_rig.observer.latest_state(m)) is not None
                   and s.mode is ModuleMode.SAFE for m in ALL)

    assert await until(all_safe, timeout=5.0), holding_rig.where()
    assert await until(lambda: (s := holding_rig.fresh_status()) is not None
                       and s.mode == "SAFE", timeout=5.0), holding_rig.fresh_status()
    t_safe = time.monotonic()
    await asyncio.sleep(1.0)  # setpoints keep flowing meanwhile: the e-stop must hold
    for module_id in ALL:
        seen = holding_rig.observer.since(holding_rig.observer.states, t_safe, module_id)
        assert seen and all(s.message.mode is ModuleMode.SAFE for s in seen), module_id  # type: ignore[attr-defined]
    assert holding_rig.worst_excursion(t0, origin) < 0.02
    out = cli("estop", "--rig", str(PAPER_RIG), "--connect", holding_rig.procs.hub,
              "--release", timeout=60)
    assert out.returncode == 0 and "released" in out.stdout
    assert await until(lambda: holding_rig.settled(ALL, 0.02), timeout=20.0), \
        holding_rig.where()


async def test_a_fault_needs_its_own_reset_and_refuses_while_its_cause_persists(
        holding_rig: RunningRig) -> None:
    """A load cell that reads NaN faults its module; an e-stop's release leaves the FAULT;
    ``co3mandr reset`` is refused while the sensor still reads NaN (exit 1, the reason
    printed), and once it reads again the module resets and is ramped back in: the payload
    held within 2 cm throughout."""
    rig = holding_rig
    assert await until(lambda: rig.settled(ALL, 0.02), timeout=30.0), rig.where()
    origin, t0 = rig.position(), time.monotonic()
    faults = rig.bus.publisher(keys.sim_fault(rig.rig.name))
    faults.put(SimFault(module="right-low", fault=FaultKind.DROP_SENSOR))
    three = tuple(m for m in ALL if m != "right-low")
    assert await until(lambda: set(rig.members()) == set(three), timeout=5.0), rig.where()
    for release in (False, True):
        out = cli("estop", "--rig", str(PAPER_RIG), "--connect", rig.procs.hub,
                  *(["--release"] if release else []), timeout=60)
        assert out.returncode == 0, out.stderr
    assert await until(lambda: (s := rig.fresh_status()) is not None and s.mode == "ACTIVE",
                       timeout=20.0), rig.where()
    state = rig.observer.latest_state("right-low")
    assert state is not None and state.mode is ModuleMode.FAULT, state
    reset = ("reset", "--rig", str(PAPER_RIG), "--connect", rig.procs.hub, "--module",
             "right-low")
    out = cli(*reset, timeout=60)
    assert out.returncode == 1 and "REFUSED right-low: reset refused: a sensor still reads " \
        "non-finite" in out.stdout, out.stdout + out.stderr
    faults.put(SimFault(module="right-low", fault=FaultKind.DROP_SENSOR, on=False))
    await asyncio.sleep(0.3)
    out = cli(*reset, timeout=60)
    assert out.returncode == 0 and "right-low: reset" in out.stdout, out.stdout + out.stderr
    assert await until(lambda: rig.settled(ALL, 0.02), timeout=20.0), rig.where()
    assert rig.worst_excursion(t0, origin) < 0.02


async def test_killed_agent_is_dropped_and_three_hold(holding_rig: RunningRig) -> None:
    assert await until(lambda: holding_rig.settled(ALL), timeout=30.0), holding_rig.where()
    origin = holding_rig.position()
    wall_kill = time.time()
    t_kill = time.monotonic()
    holding_rig.procs.signal("agent-left-low", signal.SIGKILL)
    three = ("left-up", "right-up", "right-low")
    assert await until(lambda: set(holding_rig.members()) == set(three), timeout=10.0), \
        holding_rig.where()
    await asyncio.sleep(1.0)  # a window for the excursion
    before = holding_rig.setpoints("left-low", t_kill - 0.5)
    assert before, "no setpoints to left-low before the kill: nothing to check"
    # the coordinator's own clock: its last setpoint to the killed module. A stall of the
    # coordinator, seen as a gap in its setpoints to a module that lives, delays as much
    sent = [s for s in before if s.stamp >= wall_kill]
    dropped_after = max((s.stamp for s in sent), default=wall_kill) - wall_kill
    others = [s.stamp for s in holding_rig.setpoints("left-up", t_kill - 0.05)
              if s.stamp <= wall_kill + 0.2]
    assert len(others) > 10, "too few setpoints to a live module around the kill"
    stall = max(largest_gap(others) - QP_PERIOD, 0.0)
    assert dropped_after <= PEER_GONE + stall, \
        f"setpoints to the killed module for {dropped_after:.3f} s (stall {stall:.3f} s)"
    assert len(sent) <= (PEER_GONE + stall) / QP_PERIOD + 2
    assert holding_rig.worst_excursion(t_kill, origin) < 0.03
    status = holding_rig.fresh_status()
    assert status is not None and status.mode == "ACTIVE", holding_rig.where()
    assert np.linalg.norm(holding_rig.position() - holding_rig.target) < 0.03


async def test_restarted_agent_is_ramped_in(holding_rig: RunningRig) -> None:
    holding_rig.procs.signal("agent-left-low", signal.SIGKILL)
    assert await until(lambda: "left-low" not in holding_rig.members(), timeout=10.0), \
        holding_rig.where()
    t_start = time.monotonic()
    holding_rig.procs.start_agent("left-low")
    assert await until(lambda: "left-low" in holding_rig.members(), timeout=20.0), \
        holding_rig.where()
    ramp = holding_rig.rig.safety.ramp_in
    wanted = 2 * ramp / QP_PERIOD  # two ramp-in times of setpoints
    assert await until(lambda: len(holding_rig.setpoints("left-low", t_start)) > wanted,
                       timeout=20.0), holding_rig.where()
    seen = holding_rig.observer.since(holding_rig.observer.setpoints, t_start, "left-low")
    sent: list[TensionSetpoint] = [s.message for s in seen]  # type: ignore[misc]
    # a stall that makes the module's state stale drops it and it joins again, pinned anew:
    # the ramp to check starts at its last join (the last gap in the coordinator's stamps)
    stamps = [s.stamp for s in sent]
    gaps = [i for i in range(1, len(stamps)) if stamps[i] - stamps[i - 1] > 0.05]
    last_join = gaps[-1] if gaps else 0
    stamps, sent = stamps[last_join:], sent[last_join:]
    assert stamps[-1] - stamps[0] > ramp, "the module's last join was too recent to check"
    tensions = np.array([s.tension for s in sent])
    # what it held: the tension of the state the coordinator pinned it at, the one its first
    # setpoint answers (``state_seq``), or its pretension Tmin while it still takes its cable
    # up (STANDBY tracks Tmin; a setpoint is never below it). Not the first state the test
    # saw near the join: the cable's tension runs while it is taken up, and on a loaded
    # machine the coordinator joins on a later state than the one the observer saw first
    restarted: list[ModuleState] = [  # type: ignore[misc]
        s.message for s in holding_rig.observer.since(holding_rig.observer.states, t_start,
                                                      "left-low")]
    answered = [s for s in restarted if s.seq == sent[0].state_seq]
    assert answered, f"no state {sent[0].state_seq} from the restarted module"
    held = max(answered[-1].tension, holding_rig.rig.module("left-low").t_min)
    step_max = holding_rig.rig.safety.setpoint_step_max
    assert abs(tensions[0] - held) <= step_max, \
        f"first setpoint {tensions[0]:.1f} N, the module held {held:.1f} N"
    # the envelope: from what it held, its bounds widen by the whole range over ramp_in
    elapsed = np.asarray(stamps) - stamps[0]
    allowed = tension_range(holding_rig.rig, "left-low") * np.minimum(elapsed, ramp) / ramp
    excess = np.abs(tensions - tensions[0]) - allowed - step_max
    worst = int(np.argmax(excess))
    assert np.all(excess <= 0.0), (
        f"ramped in faster than {ramp} s: {tensions[worst]:.1f} N at {elapsed[worst]:.3f} s "
        f"from {tensions[0]:.1f} N (allowed {allowed[worst]:.1f}); first setpoints "
        f"{np.round(tensions[:12], 1).tolist()}; gaps {len(gaps)}")
    assert await until(lambda: holding_rig.settled(ALL, 0.02), timeout=20.0), \
        holding_rig.where()


async def test_killed_coordinator_locks_every_cable(holding_rig: RunningRig) -> None:
    assert await until(lambda: holding_rig.settled(ALL, 0.02), timeout=30.0), \
        holding_rig.where()
    first_epoch = holding_rig.setpoints("left-up", time.monotonic() - 5.0)[-1].epoch
    origin = holding_rig.position()
    wall_kill = time.time()
    t_kill = time.monotonic()
    holding_rig.procs.signal("coordinator", signal.SIGKILL)

    def safe_states() -> dict[str, list[ModuleState]]:
        out = {}
        for module_id in ALL:
            seen = holding_rig.observer.since(holding_rig.observer.states, t_kill - 0.2,
                                              module_id)
            out[module_id] = [s.message for s in seen]  # type: ignore[misc]
        return out

    assert await until(lambda: all(any(s.mode is ModuleMode.SAFE for s in states)
                                   for states in safe_states().values()), timeout=5.0), \
        holding_rig.where()
    for module_id, states in safe_states().items():
        # the agent's own stamps: its first SAFE state, and the stall its own states show
        # around the kill (a stalled agent notices late by as much)
        first = next(s for s in states if s.mode is ModuleMode.SAFE)
        around = [s.stamp for s in states if wall_kill - 0.1 <= s.stamp <= first.stamp]
        stall = max(largest_gap(around) - QP_PERIOD, 0.0)
        assert first.stamp - wall_kill <= PEER_GONE + stall, \
            f"{module_id} went SAFE {first.stamp - wall_kill:.3f} s after the kill " \
            f"(stall {stall:.3f} s)"
    await asyncio.sleep(1.0)
    assert holding_rig.worst_excursion(t_kill, origin) < 0.02

    t_new = time.monotonic()
    holding_rig.procs.start_coordinator()
    assert await until(lambda: holding_rig.observer.since(holding_rig.observer.status, t_new)
                       != [] and set(holding_rig.members()) == set(ALL), timeout=20.0), \
        holding_rig.where()
    step_max = holding_rig.rig.safety.setpoint_step_max
    assert await until(lambda: all(len(holding_rig.setpoints(m, t_new)) > 200 for m in ALL),
                       timeout=20.0), holding_rig.where()
    for module_id in ALL:
        sent = [s for s in holding_rig.setpoints(module_id, t_new)
                if s.mode is SetpointMode.ACTIVE and s.epoch > first_epoch]
        assert sent, f"no setpoint from the new coordinator to {module_id}"
        assert_bumpless(holding_rig, module_id, sent[0])
        assert np.abs(np.diff([s.tension for s in sent])).max(initial=0.0) <= step_max + 1e-9
    assert holding_rig.worst_excursion(t_kill, origin) < 0.02
    assert await until(lambda: holding_rig.settled(ALL, 0.02), timeout=20.0)


def _states(rig: RunningRig, since: float, module_id: str) -> list[ModuleState]:
    """A module's states seen since monotonic ``since``."""
    return [s.message for s in rig.observer.since(  # type: ignore[misc]
        rig.observer.states, since, module_id)]


def _applied_in_order(states: list[ModuleState]) -> bool:
    """The setpoint each state says was applied never goes back (a restarted coordinator's
    first seq excepted: it is another epoch, not seen in these tests)."""
    seqs = [s.setpoint_seq for s in states]
    return all(b >= a for a, b in itertools.pairwise(seqs))


async def test_forged_and_replayed_setpoints_change_nothing(sim_holding_rig: RunningRig
                                                            ) -> None:
    """An outside client on the rig's port replays 1 s of the real coordinator's setpoints to
    every module for 2 s (the same epoch: a same-epoch replay), with well-formed setpoints of
    a forged epoch (2**62) among them: every module refuses and counts them, the setpoint it
    applies never goes back, it keeps following the real coordinator, and the payload stays
    within 1 cm."""
    from runtime.bridge import open_bridge

    rig = sim_holding_rig
    assert await rig.until(lambda: rig.settled(ALL, 0.02), 30.0), rig.where()
    origin, start = rig.position(), time.monotonic()
    await rig.elapse(1.0)
    recorded = {m: rig.setpoints(m, start) for m in ALL}
    assert all(len(v) > 100 for v in recorded.values()), {m: len(v) for m, v in recorded.items()}
    before = {m: rig.observer.latest_state(m) for m in ALL}
    t0 = time.monotonic()
    outsider = open_bridge([], [rig.procs.hub], mode="client")
    try:
        pubs = {m: outsider.publisher(keys.module_setpoint(rig.rig.name, m)) for m in ALL}
        for k in range(round(2.0 / QP_PERIOD)):  # 2 s of the recording, twice over
            for m in ALL:
                sp = recorded[m][k % len(recorded[m])]
                pubs[m].put(sp if k % 10 else TensionSetpoint(
                    id=m, seq=10**9 + k, epoch=2**62, tension=350.0))
            await asyncio.sleep(QP_PERIOD)
    finally:
        outsider.close()
    await rig.elapse(0.5)
    for m in ALL:
        states, first = _states(rig, t0, m), before[m]
        assert states and first is not None
        assert states[-1].rejected > first.rejected + 400, (m, states[-1].rejected)
        assert _applied_in_order(states), m
        assert states[-1].setpoint_seq > max(sp.seq for sp in recorded[m])  # still followed
        assert all(s.setpoint_seq < 10**9 for s in states)
        # no forged setpoint faults a module; SAFE is its own rule for the real coordinator's
        # setpoints coming late, which a loaded machine makes (a clean-clone run whose
        # machine ran 30 % slow: left-up HOLD -> SAFE after 30 flips "setpoints late")
        assert all(s.mode is not ModuleMode.FAULT for s in states), (m, rig.where())
    assert rig.worst_excursion(t0, origin) < 0.01
    assert await rig.until(lambda: rig.settled(ALL, 0.02), 10.0), rig.where()


async def test_a_forged_coordinator_token_takes_no_command(sim_holding_rig: RunningRig
                                                          ) -> None:
    """An outside client declares coordinator tokens for 3 s: one of epoch 2**62 (refused: far
    ahead of the modules' clocks) and one of the wall clock now (plausible, but a live
    coordinator is not taken over): every module keeps following the real coordinator (its
    applied seq keeps rising, never SAFE) and the payload stays within 1 cm."""
    from runtime.bridge import open_bridge

    rig = sim_holding_rig
    assert await rig.until(lambda: rig.settled(ALL, 0.02), 30.0), rig.where()
    origin, t0 = rig.position(), time.monotonic()
    before = {m: rig.observer.latest_state(m) for m in ALL}
    outsider = open_bridge([], [rig.procs.hub], mode="client")
    try:
        tokens = [outsider.token(keys.alive_coordinator(rig.rig.name, epoch))
                  for epoch in (2**62, time.time_ns() // 1_000_000)]
        await rig.elapse(3.0)
        for token in tokens:
            token.undeclare()
    finally:
        outsider.close()
    await rig.elapse(0.5)
    for m in ALL:
        states, first = _states(rig, t0, m), before[m]
        assert states and first is not None
        assert all(s.mode in (ModuleMode.ACTIVE, ModuleMode.HOLD) for s in states), m
        assert _applied_in_order(states) and states[-1].setpoint_seq > first.setpoint_seq + 1000
        assert states[-1].rejected > first.rejected, m  # the far-future token, counted
    assert rig.worst_excursion(t0, origin) < 0.01


async def test_a_standby_coordinator_takes_over_from_the_held_tensions(
        holding_rig: RunningRig) -> None:
    assert await until(lambda: holding_rig.settled(ALL, 0.02), timeout=30.0), \
        holding_rig.where()
    holding_rig.procs.start_coordinator("coordinator-standby")
    log = holding_rig.logs / "coordinator-standby.log"
    assert await until(lambda: log.exists() and "standing by" in log.read_text(), 30.0), \
        holding_rig.where()
    first_epoch = holding_rig.setpoints("left-up", time.monotonic() - 5.0)[-1].epoch
    origin = holding_rig.position()
    t_kill = time.monotonic()
    holding_rig.procs.signal("coordinator", signal.SIGKILL)

    def new_setpoints(module_id: str) -> list[TensionSetpoint]:
        return [s for s in holding_rig.setpoints(module_id, t_kill)
                if s.epoch != first_epoch and s.mode is SetpointMode.ACTIVE]

    # it sees the token go and takes the rig with an epoch of its own
    assert await until(lambda: all(len(new_setpoints(m)) > 200 for m in ALL), 20.0), \
        holding_rig.where()
    assert "taking the rig" in log.read_text()
    step_max = holding_rig.rig.safety.setpoint_step_max
    for module_id in ALL:
        sent = new_setpoints(module_id)
        assert sent[0].epoch > first_epoch
        assert_bumpless(holding_rig, module_id, sent[0])
        assert np.abs(np.diff([s.tension for s in sent])).max(initial=0.0) <= step_max + 1e-9
    assert holding_rig.worst_excursion(t_kill, origin) < 0.02
    assert await until(lambda: holding_rig.settled(ALL, 0.02), timeout=20.0)


def hostile_payloads(template: Message) -> list[bytes]:
    """Invalid variants of a valid message: bytes that are not msgpack, a map that is not
    one, and the message's map with each field made NaN, out of range or of a wrong type.
    Only variants the message's own decoder refuses are returned (none is a valid message)."""
    import msgpack

    out = [b"\xc1\xc1 not msgpack", msgpack.packb([1, 2, 3]), msgpack.packb({"v": 1})]
    base = template.to_dict()
    for name, value in base.items():
        if name == "v":
            continue
        for bad in (math.nan, 1e300, -1e300, "text", [math.nan] * 3, {"a": 1}):
            if type(bad) is type(value):
                continue
            out.append(msgpack.packb({**base, name: bad}))
    refused = []
    for payload in out:
        try:
            type(template).decode(payload)
        except SchemaError:
            refused.append(payload)
    return refused


async def test_hostile_traffic_on_every_key_changes_nothing(sim_holding_rig: RunningRig
                                                            ) -> None:
    """2 s of invalid messages (not msgpack, wrong types, NaN, out of range) on every key a
    rig process listens to (setpoints, e-stops, states, motion capture, the sim's keys, the
    coordinator's commands): every loop keeps stepping, the invalid messages are counted,
    the commands are answered with a refusal, and the payload stays within 1 cm."""
    from runtime.bridge import open_bridge

    rig = sim_holding_rig
    name = rig.rig.name
    assert await rig.until(lambda: rig.settled(ALL, 0.02), 30.0), rig.where()
    state = rig.observer.latest_state("left-up")
    assert state is not None
    templates: dict[str, Message] = {
        keys.module_setpoint(name, "left-up"): TensionSetpoint(
            id="left-up", seq=1, epoch=1, tension=100.0),
        keys.module_state(name, "left-up"): state,
        keys.module_info(name, "left-up"): module_info(rig.rig, "left-up"),
        keys.estop(name): EStop(engage=False, source="hostile", reason="", stamp=1.0),
        keys.mocap_pose(name): MocapPose(seq=1, position=(0.0, 0.0, 1.0),
                                         quaternion=(1.0, 0.0, 0.0, 0.0),
                                         velocity=(0.0, 0.0, 0.0),
                                         angular_velocity=(0.0, 0.0, 0.0)),
        keys.sim_disturbance(name): SimDisturbance(wrench=(0.0,) * 6),
        keys.sim_fault(name): SimFault(module="left-up", fault=FaultKind.DROP_SENSOR, on=False),
        keys.coordinator_cycle(name): CoordinatorCycle(epoch=1, t=0.0),
    }
    payloads = {k: hostile_payloads(t) for k, t in templates.items()}
    assert all(len(p) >= 5 for p in payloads.values()), {k: len(p) for k, p in payloads.items()}

    def stats() -> dict[str, dict[str, float]]:
        out = {}
        for who, key in [("coordinator", keys.coordinator_cmd(name, "stats")),
                         *((m, keys.module_stats(name, m)) for m in ALL)]:
            replies = rig.bus.query(key, b"", timeout=2.0)
            assert replies, f"{who} does not answer its stats"
            out[who] = dict(OperatorReply.decode(replies[0]).data)
        return out

    before = stats()
    origin, t0, rig_t0 = rig.position(), time.monotonic(), rig.rig_now()
    outsider = open_bridge([], [rig.procs.hub], mode="client")
    sent = 0
    try:
        pubs = {k: outsider.publisher(k) for k in payloads}
        for _ in range(round(2.0 / 0.01)):  # 2 s: every variant on every key, every 10 ms
            for key, variants in payloads.items():
                pubs[key].put_bytes(variants[sent % len(variants)])
            sent += 1
            await asyncio.sleep(0.01)
        for payload in (b"\xc1", OperatorCommand("goto", {"position": [math.nan, 0.0, 1.0]},
                                                 1.0).encode()):
            replies = outsider.query(keys.coordinator_cmd(name, "goto"), payload, timeout=2.0)
            assert replies and not OperatorReply.decode(replies[0]).ok
    finally:
        outsider.close()
    after = stats()
    elapsed = rig.rig_now() - rig_t0  # of the rig's time, from before the first stats to after
    assert rig.worst_excursion(t0, origin) < 0.01
    assert after["coordinator"]["invalid"] > before["coordinator"]["invalid"] + 100
    assert after["left-up"]["invalid"] > before["left-up"]["invalid"] + 100  # its setpoints
    for m in ALL:  # every loop kept stepping: at least half its rate meanwhile
        assert after[m]["steps"] - before[m]["steps"] > 0.5 * rig.rig.rates.tension * elapsed, m
    assert after["coordinator"]["cycles_total"] - before["coordinator"]["cycles_total"] > \
        0.5 * rig.rig.rates.qp * elapsed
    assert await rig.until(lambda: rig.settled(ALL, 0.02), 10.0), rig.where()
