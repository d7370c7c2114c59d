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
import signal
import time

import numpy as np
import pytest

from schemas.messages import ModuleMode, ModuleState, SetpointMode, TensionSetpoint
from tests.conftest import (
    PAPER_RIG,
    RunningRig,
    cli,
    tension_range,
    until,
)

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


def held_when_answered(rig: RunningRig, module_id: str, setpoint: TensionSetpoint) -> float:
    """The tension the module measured in the state a setpoint answers (its ``state_seq``;
    the newest such state: a restarted agent counts its states from 1 again)."""
    for seen in reversed(list(rig.observer.states.get(module_id, ()))):  # a copy: it grows
        if seen.message.seq == setpoint.state_seq:  # type: ignore[attr-defined]
            return float(seen.message.tension)  # type: ignore[attr-defined]
    raise AssertionError(f"{module_id}: no state {setpoint.state_seq} seen")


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


async def test_lifts_and_holds_the_paper_payload(holding_rig: RunningRig) -> None:
    ok = await until(lambda: holding_rig.settled(ALL), timeout=40.0)
    assert ok, f"not settled: {holding_rig.position()}, members {holding_rig.members()}\n" + \
        holding_rig.where()
    start = time.monotonic()
    await asyncio.sleep(2.0)  # a window to watch, not a synchronisation
    excursion = holding_rig.worst_excursion(start, holding_rig.target)
    if excursion >= 0.01:
        holding_rig.unless_behind(start, f"held within {excursion * 1000:.1f} mm, not 10")
    assert excursion < 0.01


async def test_state_and_status_go_out_at_their_rates(holding_rig: RunningRig) -> None:
    """The wire contract: ModuleState >= 500 Hz, CoordinatorStatus 10-50 Hz, counted by the
    publishers' own stamps over two seconds (arrival at this observer may bunch after a stall)."""
    assert await until(lambda: holding_rig.settled(ALL, 0.02), timeout=30.0), \
        holding_rig.where()
    start = time.monotonic()
    await asyncio.sleep(2.5)
    for module_id in ALL:
        states: list[ModuleState] = [s.message for s in holding_rig.observer.since(  # type: ignore[misc]
            holding_rig.observer.states, start, module_id)]
        stamps = [s.stamp for s in states]
        span = max(stamps) - min(stamps)
        assert span > 1.5, f"{module_id}: states over {span:.2f} s only"
        # seq counts loop steps: a state goes out every other step (500 Hz of a 1 kHz loop).
        # The loop runs at the pace of the hardware's frames, which a sim behind real time on
        # a loaded machine slows: so the rule is held per step, and the rate beside it
        steps = max(s.seq for s in states) - min(s.seq for s in states)
        per_step = (len(states) - 1) / steps
        rate = (len(stamps) - 1) / span
        assert per_step >= 0.5 * 0.97, \
            f"{module_id}: a state every {1 / per_step:.1f} steps ({rate:.0f} Hz)"
        loop_hz = steps / span
        assert rate >= 0.5 * loop_hz * 0.97, f"{module_id}: states at {rate:.0f} Hz"
        # it steps on every frame of its hardware, whatever the machine's speed
        sim_hz = holding_rig.sim_hz(start)
        assert loop_hz >= 0.95 * sim_hz, f"{module_id}: {loop_hz:.0f} Hz, frames {sim_hz:.0f}"
        if loop_hz <= 800.0:
            holding_rig.unless_behind(start, f"{module_id}'s loop at {loop_hz:.0f} Hz")
        assert loop_hz > 800.0, f"{module_id}: its tension loop ran at {loop_hz:.0f} Hz"
    walls = [s.wall for s in holding_rig.observer.since(holding_rig.observer.status, start)]
    assert len(walls) > 10, f"{len(walls)} status messages in 2.5 s"
    rate = (len(walls) - 1) / (max(walls) - min(walls))
    assert 10.0 <= rate <= 50.0, f"status at {rate:.1f} Hz"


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
    states = holding_rig.observer.since(holding_rig.observer.states,
                                        seen[last_join].mono - 0.05, "left-low")
    assert states, "no state from the restarted module"
    held = states[0].message.tension  # type: ignore[attr-defined]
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


async def test_forged_and_replayed_setpoints_change_nothing(holding_rig: RunningRig) -> None:
    """An outside client on the rig's port puts well-formed setpoints of a forged epoch far
    above the coordinator's (2**62) and replays old ones: the module refuses and counts them,
    keeps following the real coordinator, and the payload stays within 1 cm."""
    from runtime.bridge import open_bridge
    from schemas import keys


    assert await until(lambda: holding_rig.settled(ALL, 0.02), timeout=30.0), \
        holding_rig.where()
    origin = holding_rig.position()
    real = holding_rig.setpoints("left-up", time.monotonic() - 0.5)
    assert real, "no setpoints from the coordinator"
    before = holding_rig.observer.latest_state("left-up")
    assert before is not None
    t0 = time.monotonic()
    outsider = open_bridge([], [holding_rig.procs.hub], mode="client")
    try:
        pub = outsider.publisher(keys.module_setpoint(holding_rig.rig.name, "left-up"))
        for k in range(400):  # 0.8 s at the QP rate: forged and replayed in turn
            forged = TensionSetpoint(id="left-up", seq=10**9 + k, epoch=2**62,
                                     tension=350.0, ttl_ms=6.0)
            pub.put(forged if k % 2 else real[0])
            await asyncio.sleep(QP_PERIOD)
    finally:
        outsider.close()
    await asyncio.sleep(0.5)
    states: list[ModuleState] = [s.message for s in holding_rig.observer.since(  # type: ignore[misc]
        holding_rig.observer.states, t0, "left-up")]
    assert states and states[-1].rejected > before.rejected + 100, \
        (before.rejected, states[-1].rejected if states else None)
    assert "is not the commanding coordinator's" in states[-1].reject_reason
    # it followed the real coordinator throughout: what it applied is the coordinator's seq
    assert all(s.setpoint_seq < 10**9 for s in states)
    assert all(s.mode in (ModuleMode.ACTIVE, ModuleMode.HOLD) for s in states)
    assert holding_rig.worst_excursion(t0, origin) < 0.01
    assert holding_rig.settled(ALL, 0.02)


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
