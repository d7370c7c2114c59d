"""The whole rig's cores in one process (no zenoh): lift, hold, lose a module, rejoin,
coordinator loss. The multi-process tests repeat these over zenoh."""

from __future__ import annotations

import numpy as np
import pytest

from co3mandr.harness import Harness
from schemas.messages import CoordinatorMode, ModuleMode
from schemas.rig import Rig

TARGET = np.array([0.0, 0.0, 1.0])
LATENCY = 5  # ms from a frame to the command that answers it, as over a loaded bus


@pytest.fixture(scope="module")
def lifted(paper_rig: Rig) -> Harness:
    h = Harness(paper_rig, latency_steps=LATENCY)
    h.run(6.0)
    return h


def test_lifts_and_holds_the_paper_payload(lifted: Harness) -> None:
    assert np.linalg.norm(lifted.world.position - TARGET) < 0.01
    assert all(a.mode is ModuleMode.ACTIVE for a in lifted.agents.values())
    assert lifted.coordinator.mode is CoordinatorMode.ACTIVE
    # the cables carry the weight: vertical force of the tensions = m g
    units = lifted.world._geometry()[0]
    assert float(units[:, 2] @ lifted.world.tensions) == pytest.approx(27.2 * 9.81, rel=0.03)
    assert np.all(lifted.world.tensions >= 30.0 - 5.0)


def test_losing_a_module_and_rejoining(paper_rig: Rig) -> None:
    h = Harness(paper_rig, latency_steps=LATENCY)
    h.run(6.0)
    before = h.world.position.copy()
    h.remove("left-low")
    h.run(0.01)
    assert "left-low" not in h.coordinator.active
    worst = 0.0
    for _ in range(2000):
        h.step()
        worst = max(worst, float(np.linalg.norm(h.world.position - before)))
    assert worst < 0.03
    assert h.coordinator.mode is CoordinatorMode.ACTIVE
    h.add("left-low")
    steps, last = [], None
    for _ in range(1500):
        h.step()
        sp = next((s for s in (h.last.setpoints if h.last else []) if s.id == "left-low"), None)
        if sp is not None and (last is None or sp.seq != last.seq):
            if last is not None:
                steps.append(abs(sp.tension - last.tension))
            last = sp
    assert "left-low" in h.coordinator.active
    assert max(steps) <= 20.0
    assert np.linalg.norm(h.world.position - TARGET) < 0.02


def test_coordinator_loss_locks_every_cable(paper_rig: Rig) -> None:
    h = Harness(paper_rig, latency_steps=LATENCY)
    h.run(6.0)
    before = h.world.position.copy()
    h.coordinator_alive = False
    for agent in h.agents.values():
        agent.on_coordinator(False)
    h.run(0.005)
    assert all(a.mode is ModuleMode.SAFE for a in h.agents.values())
    h.run(1.0)
    assert np.linalg.norm(h.world.position - before) < 0.02


def test_too_few_modules_command_safe(paper_rig: Rig) -> None:
    h = Harness(paper_rig, latency_steps=LATENCY)
    h.run(6.0)
    for module_id in ("left-up", "left-low", "right-low"):
        h.remove(module_id)
    h.run(0.05)
    assert h.coordinator.mode is CoordinatorMode.SAFE
    assert h.agents["right-up"].mode is ModuleMode.SAFE
