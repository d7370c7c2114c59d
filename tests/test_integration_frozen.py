"""Frozen processes (SIGSTOP, then SIGCONT) on the multi-process rig: the coordinator for 30 ms
(the modules hold) and 3 s (they go SAFE, then resume from what they hold when its setpoints
flow again); one agent for the same times (the coordinator drops it, re-solves with the rest,
and ramps it back in). Displacements on the sim's true pose. The 300 ms freezes of both are
the fault report's (tests/test_faults_report.py: detected, held within 5 cm, recovered)."""

from __future__ import annotations

import asyncio
import itertools
import signal
import time

import pytest

from schemas.messages import ModuleMode
from tests.support.commands import until
from tests.support.running import RunningRig

pytestmark = pytest.mark.integration

ALL = ("left-up", "left-low", "right-up", "right-low")
FREEZES = (0.03, 3.0)


@pytest.fixture
def rig(plain_rig: RunningRig) -> RunningRig:
    """The session's plain rig, reset to its hold before each test."""
    return plain_rig


async def largest_tension_step(rig: RunningRig, module_id: str, since: float) -> float:
    """The largest change of a module's measured tension between two of its states one
    state period apart (by their seq: the observer, on a loaded machine, can miss states,
    and a change across such a gap is no step), over at least the first second from
    ``since``."""
    await asyncio.sleep(max(since + 1.0 - time.monotonic(), 0.0))
    states = [s.message for s in rig.observer.since(rig.observer.states, since, module_id)]
    period = round(rig.rig.rates.tension / rig.rig.rates.state)  # loop steps per state
    steps = [abs(b.tension - a.tension) for a, b in itertools.pairwise(states)  # type: ignore[attr-defined]
             if 0 < b.seq - a.seq <= period]  # type: ignore[attr-defined]
    assert len(steps) >= 100, f"{module_id}: {len(steps)} states one period apart heard"
    return max(steps)


async def freeze(rig: RunningRig, name: str, seconds: float) -> tuple[float, float]:
    """SIGSTOP ``name`` for ``seconds``, SIGCONT; the monotonic times of both."""
    process = rig.procs.children[name].process
    process.send_signal(signal.SIGSTOP)
    stopped = time.monotonic()
    try:
        await asyncio.sleep(seconds)
    finally:
        process.send_signal(signal.SIGCONT)
    return stopped, time.monotonic()


@pytest.mark.parametrize("seconds", FREEZES)
async def test_a_frozen_coordinator(rig: RunningRig, seconds: float) -> None:
    assert await until(lambda: rig.settled(ALL, 0.02), timeout=40.0), rig.where()
    origin = rig.position()
    stopped, resumed = await freeze(rig, "coordinator", seconds)
    safe = any(s.message.mode is ModuleMode.SAFE for m in ALL  # type: ignore[attr-defined]
               for s in rig.observer.since(rig.observer.states, stopped, m))
    if seconds < rig.rig.safety.safe_after:
        assert not safe, "a 30 ms freeze is inside HOLD: no module may go SAFE"
    else:
        assert safe, "a freeze beyond safe_after must put the modules in SAFE"
    assert await until(lambda: rig.settled(ALL, 0.02), timeout=20.0), rig.where()
    excursion = rig.worst_excursion(stopped, origin)
    assert excursion < 0.02, f"{excursion:.3f} m\n" + rig.where()
    for module_id in ALL:  # resumed from what each held: rate-limited, no jump
        assert await largest_tension_step(rig, module_id, resumed) < 20.0, module_id


@pytest.mark.parametrize("seconds", FREEZES)
async def test_a_frozen_agent(rig: RunningRig, seconds: float) -> None:
    assert await until(lambda: rig.settled(ALL, 0.02), timeout=40.0), rig.where()
    origin = rig.position()
    stopped, resumed = await freeze(rig, "agent-right-low", seconds)
    if seconds > rig.rig.safety.lost_after * 2:
        dropped = any("right-low" not in s.message.members  # type: ignore[attr-defined]
                      for s in rig.observer.since(rig.observer.status, stopped))
        assert dropped, "the coordinator must drop a module frozen beyond lost_after"
    assert await until(lambda: rig.settled(ALL, 0.02), timeout=30.0), rig.where()
    # its locked cable fights the others' re-solve for a moment: 1.5-3 cm measured (the
    # fault report), more on a loaded machine; a bound that the physics keeps
    excursion = rig.worst_excursion(stopped, origin)
    assert excursion < 0.05, f"{excursion:.3f} m\n" + rig.where()
    assert await largest_tension_step(rig, "right-low", resumed + 0.5) < 20.0
