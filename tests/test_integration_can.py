"""The four-module rig with every agent driving its motor over CAN, to the drives the sim
emulates (``launch --hardware mit-can-emulated | odrive-can-emulated``): it lifts and holds,
and a SIGKILLed agent's drive times out and holds its drum: the payload moves less than 3 cm
and the other three hold it."""

from __future__ import annotations

import asyncio
import signal
import time
from collections.abc import Iterator

import numpy as np
import pytest

from schemas.messages import ModuleMode
from tests.conftest import RunningRig, start_rig, stop_rig, until

pytestmark = pytest.mark.integration

ALL = ("left-up", "left-low", "right-up", "right-low")


@pytest.fixture(params=["mit-can-emulated", "odrive-can-emulated"])
def can_rig(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
            ) -> Iterator[RunningRig]:
    rig = start_rig(tmp_path_factory.mktemp(request.param), ALL, hardware=request.param)
    yield rig
    stop_rig(rig)


async def test_a_can_driven_rig_holds_and_survives_a_killed_agent(can_rig: RunningRig) -> None:
    assert await until(lambda: can_rig.settled(ALL, 0.02), timeout=40.0), can_rig.where()
    for module_id in ALL:
        state = can_rig.observer.latest_state(module_id)
        assert state is not None and state.mode is ModuleMode.ACTIVE, can_rig.where()
    origin = can_rig.position()
    t_kill = time.monotonic()
    can_rig.procs.signal("agent-left-low", signal.SIGKILL)
    three = ("left-up", "right-up", "right-low")
    assert await until(lambda: set(can_rig.members()) == set(three), timeout=10.0), \
        can_rig.where()
    await asyncio.sleep(2.0)
    assert can_rig.worst_excursion(t_kill, origin) < 0.03, can_rig.where()
    assert await until(lambda: set(can_rig.members()) == set(three), timeout=10.0), \
        can_rig.where()  # the three hold it still
    log = (can_rig.logs / "sim.log").read_text()
    assert "module left-low: its drive's watchdog expired (no command for 50 ms)" in log
    assert np.linalg.norm(can_rig.position() - origin) < 0.03
