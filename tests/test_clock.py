"""The sim as the rig's clock: who a lockstep step waits for, the real-time factor, the
waking inbox the waits block on, and what the rig says when it is behind."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest

from co3mandr.rig.launch import free_port
from co3mandr.rig.status import behind
from runtime.bridge import Bridge, open_bridge
from runtime.session import endpoint
from schemas.link import CoordinatorCycle
from schemas.messages import CoordinatorMode, CoordinatorStatus
from sim.clock import Lockstep, RealtimeFactor


def test_a_step_waits_for_every_module_and_coordinator_that_follows_the_clock() -> None:
    lock = Lockstep()
    assert lock.missing(5, 0.004) == []  # nobody follows yet: nobody is waited for
    lock.on_command("a", 4)
    lock.on_command("b", 5)
    lock.on_cycle(7, 0.002)
    assert lock.missing(5, 0.004) == ["a", "coordinator 7"]
    lock.on_command("a", 5)
    lock.on_cycle(7, 0.004)
    assert lock.missing(5, 0.004) == []
    lock.on_command("a", 3)  # an old, late datagram changes nothing
    assert lock.answered["a"] == 5
    assert lock.missing(6, None) == ["a", "b"]  # before the first tick: modules only


def test_a_silent_process_is_stepped_without_until_it_answers_again() -> None:
    lock = Lockstep()
    lock.on_command("a", 1)
    lock.on_cycle(7, 0.002)
    lock.drop(lock.missing(2, 0.004))
    assert lock.missing(3, 0.006) == [] and lock.dropped == 2
    lock.on_command("a", 3)
    lock.on_cycle(7, 0.006)
    assert lock.missing(4, 0.008) == ["a", "coordinator 7"]  # waited for again


def test_the_realtime_factor_is_simulated_over_wall_seconds() -> None:
    rtf = RealtimeFactor(window=1.0)
    assert rtf.update(100.0, 0.0) == 0.0
    assert rtf.update(100.5, 0.3) == 0.0  # within the first window: not known yet
    assert rtf.update(101.0, 0.5) == pytest.approx(0.5)
    assert rtf.update(102.0, 1.5) == pytest.approx(1.0)


@pytest.fixture
def bridge() -> Iterator[Bridge]:
    b = open_bridge([endpoint(free_port())], [])
    yield b
    b.close()


def test_a_waking_inbox_wakes_its_owner_and_keeps_every_message(bridge: Bridge) -> None:
    key = "co3mandr/x/coordinator/cycle"
    inbox = bridge.waking_inbox(key, CoordinatorCycle, 16)
    pub = bridge.publisher(key)
    time.sleep(0.2)
    t0 = time.monotonic()
    assert not inbox.wait(0.05) and time.monotonic() - t0 >= 0.04  # nothing: it times out
    for i in range(3):
        pub.put(CoordinatorCycle(epoch=1, t=i * 0.002))
    pub.put_bytes(b"\x00junk")
    assert inbox.wait(2.0)
    got: list[CoordinatorCycle] = []
    for _ in range(40):  # bounded: the four samples arrive within a few ms
        got += inbox.drain()
        if len(got) == 3 and bridge.invalid == 1:
            break
        inbox.wait(0.05)
    assert [c.t for c in got] == [0.0, 0.002, 0.004] and bridge.invalid == 1
    assert inbox.drain() == [] and not inbox.wait(0.0)


def _status(**kw: object) -> CoordinatorStatus:
    base: dict[str, object] = dict(
        epoch=1, mode=CoordinatorMode.ACTIVE, members=("a", "b"), tensions=(50.0, 50.0),
        wrench_des=(0.0,) * 6, wrench=(0.0,) * 6, residual=(0.0,) * 6, feasible=True,
        solve_us=50.0, qp_hz=500.0, loop_hz=(1000.0, 999.0), qp_target=500.0,
        loop_target=1000.0, clock="wall", realtime_factor=1.0)
    base.update(kw)
    return CoordinatorStatus(**base)  # type: ignore[arg-type]


def test_the_rig_says_in_words_when_it_is_behind() -> None:
    assert behind(_status()) == ""
    assert behind(_status(qp_target=0.0)) == ""  # an older coordinator says nothing of it
    slow = behind(_status(qp_hz=246.0, loop_hz=(668.0, 700.0), realtime_factor=0.67))
    assert slow == ("this machine runs the rig at 0.67 of real time: loops 668 Hz of 1000, "
                    "QP 246 Hz of 500; try --clock sim")
    assert "try --clock sim" in behind(_status(qp_hz=400.0, realtime_factor=0.0))
    on_sim = behind(_status(clock="sim", realtime_factor=0.45))
    assert on_sim.startswith("this machine runs the rig at 0.45 of real time on the sim clock")
    assert "does not follow the sim's time" in behind(_status(clock="sim", qp_hz=300.0))
    assert behind(_status(clock="sim", realtime_factor=0.95)) == ""


def test_the_lockstep_sim_waits_for_its_module_and_then_steps_without_it(
        bridge: Bridge) -> None:
    import socket
    import threading

    from schemas.link import LOCKSTEP_WAIT, ActuatorCommand, SensorFrame
    from schemas.rigfile import load_rig
    from sim.service import SimProcess
    from tests.support.rigs import PAPER_RIG

    rig = load_rig(PAPER_RIG)
    sim = SimProcess(rig, bridge, clock="sim")
    sim.start()
    agent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    agent.bind(("127.0.0.1", 0))
    agent.settimeout(2.0)
    host, port = sim.link.endpoint.removeprefix("udp/").rsplit(":", 1)
    link = (host, int(port))

    def answer(seq: int) -> None:
        agent.sendto(ActuatorCommand(id="left-up", seq=seq, current=0.0, brake=True,
                                     frame_seq=seq).encode(), link)

    try:
        agent.sendto(ActuatorCommand(id="left-up", seq=0, current=0.0).encode(), link)
        time.sleep(0.05)
        sim.step()
        t0 = time.monotonic()
        sim.wait_for_answers()  # nobody follows the clock yet: no wait
        assert time.monotonic() - t0 < 0.1
        frame = SensorFrame.decode(agent.recv(4096))
        assert frame.id == "left-up" and frame.seq == 1
        answer(1)
        sim.step()  # frame 2: from now on the sim waits for the module's answer
        assert SensorFrame.decode(agent.recv(4096)).seq == 2
        later = threading.Timer(0.05, answer, (2,))
        later.start()
        t0 = time.monotonic()
        sim.wait_for_answers()
        waited = time.monotonic() - t0
        later.join()
        assert 0.04 <= waited < LOCKSTEP_WAIT, f"waited {waited:.3f} s for the answer"
        assert sim.waits.dropped == 0
        sim.step()  # frame 3, which the module never answers
        t0 = time.monotonic()
        sim.wait_for_answers()
        assert time.monotonic() - t0 >= LOCKSTEP_WAIT * 0.95
        assert sim.waits.dropped == 1 and sim.waits.missing(4, None) == []
    finally:
        agent.close()
        sim.link.close()


@pytest.mark.integration
def test_bench_hogs_are_started_and_reaped() -> None:
    import multiprocessing

    from co3mandr.bench.loop import hogs

    with hogs(2):
        running = multiprocessing.active_children()
        assert len(running) == 2 and all(p.is_alive() for p in running)
    assert multiprocessing.active_children() == []
