"""Numerous: the 32-module bridge rig as processes on this machine (the sim, four module
computers of eight modules each, one process apiece, and the coordinator), on the sim's clock
(six processes on two cores: judged in the rig's own time). It lifts its 400 kg segment,
holds it within 5 mm, follows a 1 m square within 5 cm with every tension loop at 1 kHz and
the QP at 500 Hz of the rig's time; and when a module computer is killed while it holds, the
other 24 modules hold the payload within 3 cm, ACTIVE."""

from __future__ import annotations

import signal
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from co3mandr.bench.loop import square_errors
from co3mandr.rig.client import RigClient
from schemas.rigfile import load_rig
from tests.support.running import RunningRig, start_rig, stop_rig

pytestmark = pytest.mark.integration

BRIDGE = Path(__file__).resolve().parent.parent / "deploy" / "rigs" / "bridge32.toml"
HOLD_TOLERANCE = 0.005  # m: the hold
PATH_TOLERANCE = 0.05  # m: the square
LOST_TOLERANCE = 0.03  # m: the lost computer
SQUARE = 1.0  # m: its side, in the rig's x-z plane (along the gap, y, it cannot move)


@pytest.fixture(scope="module")
def bridge(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunningRig]:
    rig = start_rig(tmp_path_factory.mktemp("bridge32"), load_rig(BRIDGE).module_ids, BRIDGE,
                    group_by="stack", clock="sim")
    yield rig
    stop_rig(rig)


async def test_32_modules_lift_hold_and_follow_a_square(bridge: RunningRig) -> None:
    ids = bridge.rig.module_ids
    agents = [n for n in bridge.procs.children if n.startswith("agent-")]
    assert len(agents) == 4 and all(len(n.split("+")) == 8 for n in agents)  # 4 computers
    assert await bridge.until(lambda: bridge.settled(ids, HOLD_TOLERANCE), 60.0), \
        bridge.where()
    before = bridge.sim_stats()
    since = time.monotonic()
    await bridge.elapse(2.0)
    hold = bridge.worst_excursion(since, bridge.target)
    print(f"hold: worst {hold * 1000:.1f} mm over 2 s of the rig's time")
    assert hold < HOLD_TOLERANCE, bridge.where()

    with RigClient(bridge.rig.name, [bridge.procs.hub]) as client:
        reply = client.send("path", {"square": SQUARE, "plane": "xz"})
        started = time.monotonic()
        outcome = client.follow_reply(reply)
        assert outcome.ok, outcome.message + bridge.where()
    after = bridge.sim_stats()
    poses = bridge.observer.since(bridge.observer.poses, started)
    points = np.array([p.message.position for p in poses])
    off = square_errors(points, bridge.target, SQUARE, PATH_TOLERANCE)
    print(f"square: {len(off)} true poses on it, worst {off.max() * 1000:.1f} mm off, p50 "
          f"{np.median(off) * 1000:.1f} mm")
    assert off.max() < PATH_TOLERANCE, bridge.where()
    on = points[-len(off):]
    reach = on.max(axis=0) - on.min(axis=0)
    assert reach[0] > SQUARE - PATH_TOLERANCE and reach[2] > SQUARE - PATH_TOLERANCE  # all of it

    # every module answered every frame (1 kHz loops), the coordinator every tick (500 Hz)
    assert after["stepped_without"] == before["stepped_without"], after
    status = bridge.fresh_status()
    assert status is not None and status.clock == "sim", bridge.where()
    assert status.qp_hz == pytest.approx(bridge.rig.rates.qp, rel=0.02), status
    assert min(status.loop_hz) == pytest.approx(bridge.rig.rates.tension, rel=0.1), status


async def test_a_lost_module_computer_leaves_24_holding(bridge: RunningRig) -> None:
    ids = bridge.rig.module_ids

    def arrived() -> bool:  # lifted here, or where the test before's square ended
        status = bridge.fresh_status()
        return status is not None and status.mode == "ACTIVE" and status.arrived and \
            set(status.members) == set(ids)

    assert await bridge.until(arrived, 60.0), bridge.where()
    with RigClient(bridge.rig.name, [bridge.procs.hub]) as client:
        assert client.goto(bridge.target.tolist()).ok, bridge.where()
    assert await bridge.until(lambda: bridge.settled(ids, HOLD_TOLERANCE), 30.0), \
        bridge.where()
    victim = next(n for n in bridge.procs.children if n.startswith("agent-w01-"))
    lost = tuple(victim.removeprefix("agent-").split("+"))
    others = tuple(m for m in ids if m not in lost)
    origin = bridge.position()
    killed = time.monotonic()
    bridge.procs.signal(victim, signal.SIGKILL)
    assert await bridge.until(lambda: set(bridge.members()) == set(others), 5.0), \
        bridge.where()
    await bridge.elapse(3.0)
    worst = bridge.worst_excursion(killed, origin)
    print(f"computer {victim} killed: worst {worst * 1000:.1f} mm in 3 s of the rig's time")
    assert worst < LOST_TOLERANCE, bridge.where()
    status = bridge.fresh_status()
    assert status is not None and status.mode == "ACTIVE", bridge.where()
    assert set(status.members) == set(others) and set(status.modes) == {"ACTIVE"}, status
