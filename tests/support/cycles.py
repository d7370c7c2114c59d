"""Recorded coordinator inputs and outputs, to pin the coordinator's arithmetic (issue 33).

:func:`record` runs a rig in the harness (its lift from rest and the first of its hold) and
keeps every call into the coordinator's core, in order, with what each cycle gave: its
setpoints, its QP's tensions and its pose estimate. :func:`replay` feeds the same calls to
a fresh core, the states either one by one (as they arrived) or as one batch of arrays per
cycle, and returns what it gives. The files in ``tests/data/cycles`` were recorded by the
core as it was before its states became arrays (``819a42b``, which took them one
``on_state`` at a time), so a replay checks the array path open loop against it; bridge32's
again by issue 34's (its detector's false trip in the lift gone).

Regenerate (only where a change of the coordinator's arithmetic is meant):
``python -m tests.support.cycles``.
"""

from __future__ import annotations

import dataclasses
import gzip
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from co3mandr.shipped import shipped_rigs
from schemas.messages import ModuleInfo, ModuleState, SetpointMode
from schemas.odometry import Odometry
from schemas.rig import Rig
from schemas.rigfile import load_rig
from schemas.rows import StateRows

DATA = Path(__file__).resolve().parent.parent / "data" / "cycles"
SECONDS = {"bridge64": 0.5, "bridge32": 0.6, "bridge16": 0.8}  # the rest: 1.2 s (rest, lift, hold)


@dataclass
class Cycle:
    """What one cycle gave."""

    now: float
    ids: list[str]
    setpoints: np.ndarray  # each member's setpoint tension (N)
    safe: bool
    tensions: np.ndarray  # the QP's (empty when it did not run)
    position: np.ndarray
    quaternion: np.ndarray


def _cycle_row(now: float, out: Any) -> list[Any]:
    payload = out.payload
    return [now, [s.id for s in out.setpoints], [s.tension for s in out.setpoints],
            any(s.mode is SetpointMode.SAFE for s in out.setpoints),
            [] if out.result is None else [float(t) for t in out.result.tensions],
            [] if payload is None else list(payload.position),
            [] if payload is None else list(payload.quaternion)]


def recorded_rig(rig_name: str) -> Rig:
    """The shipped rig ``rig_name`` as recorded: without the headroom its setpoints keep
    under ``Tmax`` since issue 34 (the recordings are older)."""
    rig = load_rig(shipped_rigs()[rig_name])
    return dataclasses.replace(rig, safety=dataclasses.replace(rig.safety,
                                                               tension_headroom=0.0))


def record(rig_name: str, seconds: float | None = None) -> list[list[Any]]:
    """Run ``rig_name`` in the harness for ``seconds`` and return its core's calls."""
    from co3mandr.bench.harness import Harness
    from coordinator import core as core_module

    rig = recorded_rig(rig_name)
    events: list[list[Any]] = []
    real = core_module.CoordinatorCore.__init__

    def init(core: Any, *args: Any, **kwargs: Any) -> None:
        real(core, *args, **kwargs)
        on_info, on_alive, cycle = core.on_info, core.on_alive, core.cycle
        on_odometry, on_states = core.on_odometry, core.on_states
        every = round(rig.rates.sim / rig.rates.state)

        def info(i: ModuleInfo) -> str:
            events.append(["info", i.encode()])
            return on_info(i)

        def alive(m: str, a: bool) -> None:
            events.append(["alive", m, a])
            on_alive(m, a)

        def odometry(m: str, o: Odometry) -> None:
            events.append(["odometry", m, o.encode()])
            on_odometry(m, o)

        def cyc(now: float, stamp: float | None = None) -> Any:
            out = cycle(now, stamp)
            events.append(["cycle", *_cycle_row(now, out)])
            return out

        def states(rows: StateRows, now: float) -> None:
            if round(now * rig.rates.sim) % every:
                return  # the rig file's state rate, not the harness's every step
            events.extend(["state", now, rows.state(k).encode()] for k in range(len(rows)))
            on_states(rows, now)

        core.on_info, core.on_alive, core.cycle = info, alive, cyc
        core.on_odometry, core.on_states = odometry, states

    core_module.CoordinatorCore.__init__ = init  # type: ignore[method-assign]
    try:
        h = Harness(rig, latency_steps=1, bus_latency_steps=1)
    finally:
        core_module.CoordinatorCore.__init__ = real  # type: ignore[method-assign]
    h.run(SECONDS.get(rig_name, 1.2) if seconds is None else seconds)
    return events


def take(core: Any, batch: list[ModuleState], now: float) -> None:
    """Give ``core`` one step's states, as one drain."""
    core.on_states(StateRows.of(batch), now)


def save(rig_name: str, events: list[list[Any]]) -> Path:
    """Write ``events`` as ``tests/data/cycles/<rig>.msgpack.gz``."""
    DATA.mkdir(parents=True, exist_ok=True)
    path = DATA / f"{rig_name}.msgpack.gz"
    path.write_bytes(gzip.compress(msgpack.packb(events, use_bin_type=True), 9, mtime=0))
    return path


def load(rig_name: str) -> list[list[Any]]:
    """The recorded events of ``rig_name``."""
    raw = gzip.decompress((DATA / f"{rig_name}.msgpack.gz").read_bytes())
    return msgpack.unpackb(raw, raw=False, strict_map_key=False)


def _cycle(row: list[Any]) -> Cycle:
    now, ids, setpoints, safe, tensions, position, quaternion = row
    return Cycle(now, ids, np.array(setpoints), safe, np.array(tensions), np.array(position),
                 np.array(quaternion))


def cycles_of(events: list[list[Any]]) -> list[Cycle]:
    """The recorded cycles' outputs."""
    return [_cycle(e[1:]) for e in events if e[0] == "cycle"]


def replay(rig_name: str, events: list[list[Any]], batched: bool) -> list[Cycle]:
    """Feed ``events`` to a fresh core of ``rig_name``: each step's states as one batch
    (``batched``) or one by one. Returns each cycle's outputs."""
    from coordinator.core import CoordinatorCore

    core = CoordinatorCore(recorded_rig(rig_name), epoch=1)
    out: list[Cycle] = []
    pending: list[ModuleState] = []
    pending_t = 0.0

    def flush() -> None:
        if pending:
            for batch in ([pending] if batched else [[s] for s in pending]):
                take(core, batch, pending_t)
            pending.clear()

    for e in events:
        kind = e[0]
        if kind == "state":
            if e[1] != pending_t:
                flush()
            pending.append(ModuleState.decode(e[2]))
            pending_t = e[1]
            continue
        flush()
        if kind == "info":
            core.on_info(ModuleInfo.decode(e[1]))
        elif kind == "alive":
            core.on_alive(e[1], e[2])
        elif kind == "odometry":
            core.on_odometry(e[1], Odometry.decode(e[2]))
        elif kind == "cycle":
            out.append(_cycle(_cycle_row(e[1], core.cycle(e[1]))))
    return out


if __name__ == "__main__":
    for name in sorted(shipped_rigs()):
        print(save(name, record(name)))
