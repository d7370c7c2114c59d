"""One rig time: the coordinator's status carries it (the sim's on its clock, the wall
clock's otherwise) and the observer reads it, the one way every tool reads the rig's time."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import pytest

from co3mandr.rig.observe import RigObserver
from coordinator.core import CoordinatorCore
from schemas import keys
from schemas.messages import CoordinatorStatus
from schemas.rig import Rig


class _Bus:
    """What the observer asks of a bridge: its subscriptions, fed by the test."""

    def __init__(self) -> None:
        self.callbacks: dict[str, Callable[[bytes, str], None]] = {}

    def subscribe_raw(self, key: str, callback: Callable[[bytes, str], None]) -> None:
        self.callbacks[key] = callback

    def decode(self, cls: Any, payload: bytes, key: str) -> Any:
        return cls.decode(payload)


def _put(bus: _Bus, rig: Rig, status: CoordinatorStatus) -> None:
    key = keys.coordinator_status(rig.name)
    bus.callbacks[key](status.encode(), key)


def test_the_status_carries_the_rig_time_it_is_given(paper_rig: Rig) -> None:
    core = CoordinatorCore(paper_rig, epoch=1)
    status = core.status(3.0, clock="sim", rig_time=12.5)
    assert CoordinatorStatus.decode(status.encode()).rig_time == 12.5


@pytest.mark.parametrize("clock", ["sim", "wall"])
def test_the_observer_reads_the_rig_time(paper_rig: Rig, clock: str) -> None:
    """On the sim's clock the rig's time is the newest status's (a stalled sim stands
    still); on the wall clock it flows from the newest status by this machine's clock."""
    bus = _Bus()
    observer = RigObserver(bus, paper_rig.name, states=False, setpoints=False,  # type: ignore[arg-type]
                           poses=False)
    assert observer.rig_time() is None
    core = CoordinatorCore(paper_rig, epoch=1)
    _put(bus, paper_rig, core.status(0.0, clock=clock, rig_time=100.0))
    time.sleep(0.05)
    t = observer.rig_time()
    assert t is not None
    if clock == "sim":
        assert t == 100.0
    else:
        assert 100.05 <= t < 100.05 + 5.0  # this machine's time since it arrived, and no less
    _put(bus, paper_rig, core.status(0.0, clock=clock, rig_time=101.0))
    t = observer.rig_time()
    assert t is not None and 101.0 <= t < 101.0 + 5.0
