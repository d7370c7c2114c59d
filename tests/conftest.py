"""Shared fixtures and factories: the shipped rigs (and patched copies), the values tests
expect read from the rig itself, the CLI as a subprocess, bounded waits, and a running
multi-process rig with its observer."""

from __future__ import annotations

import asyncio
import dataclasses
import signal
import subprocess
import sys
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from co3mandr.launch import RigProcesses, child_env, free_port, module_groups
from co3mandr.observe import RigObserver
from runtime.bridge import Bridge, open_bridge
from runtime.security import Security
from schemas.messages import CoordinatorStatus, TensionSetpoint
from schemas.rig import GRAVITY, Rig, load_rig

ROOT = Path(__file__).resolve().parent.parent
RIGS = ROOT / "deploy" / "rigs"
PAPER_RIG = RIGS / "paper-planar4.toml"
SPATIAL_RIG = RIGS / "spatial-box8.toml"
SCRIPT = Path(sys.executable).parent / "co3mandr"


@pytest.fixture(scope="session")
def paper_rig() -> Rig:
    return load_rig(PAPER_RIG)


@pytest.fixture(scope="session")
def spatial_rig() -> Rig:
    return load_rig(SPATIAL_RIG)


# --------------------------------------------------------------------------- rig values


def rig_data(path: Path = PAPER_RIG) -> dict[str, Any]:
    """A shipped rig file as the TOML data it holds, to change and validate anew with
    ``rig_from_dict`` (a fresh copy each call)."""
    return tomllib.loads(path.read_text())


def weight(rig: Rig) -> float:
    """The payload's weight, N."""
    return rig.payload.mass * GRAVITY


def tension_range(rig: Rig, module_id: str) -> float:
    """A module's ``Tmax - Tmin``, N."""
    spec = rig.module(module_id)
    return spec.t_max - spec.t_min


def patched(rig: Rig, section: str, **changes: Any) -> Rig:
    """A copy of ``rig`` with fields of one of its sections (``safety``, ``control``,
    ``payload``...) changed: ``patched(rig, "safety", ramp_in=1.0)``."""
    return dataclasses.replace(rig, **{section: dataclasses.replace(getattr(rig, section),
                                                                    **changes)})


# --------------------------------------------------------------------------- processes


def cli(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    """Run the installed ``co3mandr`` command as a user does, output captured."""
    command = [str(SCRIPT)] if SCRIPT.exists() else [sys.executable, "-m", "co3mandr"]
    return subprocess.run([*command, *args], capture_output=True, text=True, timeout=timeout,
                          check=False, cwd=ROOT, env=child_env())


async def until(predicate: Callable[[], bool], timeout: float, poll: float = 0.05) -> bool:
    """Poll ``predicate`` until it holds or ``timeout`` s pass (bounded in time and count)."""
    end = time.monotonic() + timeout
    for _ in range(int(timeout / poll) + 2):
        if predicate():
            return True
        if time.monotonic() > end:
            break
        await asyncio.sleep(poll)
    return predicate()


@dataclass
class RunningRig:
    """A multi-process rig on 127.0.0.1 and an observer of its wire."""

    procs: RigProcesses
    observer: RigObserver
    bus: Bridge
    logs: Path
    rig: Rig

    @property
    def target(self) -> np.ndarray:
        """The hold position of the rig file."""
        return np.asarray(self.rig.control.hold_position)

    def where(self) -> str:
        """The rig's state and the tail of every process's log (after a stack dump of each
        live process)."""
        pose = self.observer.pose()
        status = self.observer.latest_status()
        head = f"true pose {pose.position if pose else None}\nstatus {status}\n"
        for child in self.procs.children.values():
            if child.process.poll() is None:
                child.process.send_signal(signal.SIGUSR1)  # faulthandler: all threads' stacks
        time.sleep(0.5)
        tails = []
        for log in sorted(self.logs.glob("*.log")):
            lines = log.read_text(errors="replace").splitlines()[-40:]
            tails.append(f"--- {log.name}\n" + "\n".join(lines))
        return head + "\n".join(tails)

    def position(self) -> np.ndarray:
        """The payload's true position now."""
        pose = self.observer.pose()
        assert pose is not None, "no true pose from the sim\n" + self.where()
        return np.asarray(pose.position)

    def fresh_status(self) -> CoordinatorStatus | None:
        """The coordinator's newest status, if it is younger than half a second."""
        seen = self.observer.status[-1] if self.observer.status else None
        if seen is None or time.monotonic() - seen.mono > 0.5:
            return None
        return seen.message  # type: ignore[return-value]

    def members(self) -> tuple[str, ...]:
        """The members of the newest fresh status."""
        status = self.fresh_status()
        return status.members if status is not None else ()

    def settled(self, modules: tuple[str, ...], tolerance: float = 0.01) -> bool:
        """ACTIVE with exactly ``modules``, the payload within ``tolerance`` of the target."""
        status = self.fresh_status()
        pose = self.observer.pose()
        return (status is not None and pose is not None and status.mode == "ACTIVE"
                and set(status.members) == set(modules)
                and float(np.linalg.norm(np.asarray(pose.position) - self.target)) < tolerance)

    def worst_excursion(self, since: float, origin: np.ndarray) -> float:
        """The largest distance of the true pose from ``origin`` since monotonic ``since``."""
        poses = self.observer.since(self.observer.poses, since)
        assert poses, f"no true pose since {since}"
        return max(float(np.linalg.norm(np.asarray(p.message.position) - origin))  # type: ignore[attr-defined]
                   for p in poses)

    def mean_tension(self, modules: tuple[str, ...], window: float = 1.0) -> float:
        """The modules' mean measured tension over the last ``window`` seconds."""
        since = time.monotonic() - window
        values = [s.message.tension for m in modules  # type: ignore[attr-defined]
                  for s in self.observer.since(self.observer.states, since, m)]
        assert values, f"no states from {modules} in the last {window} s"
        return float(np.mean(values))

    def setpoints(self, module_id: str, since: float) -> list[TensionSetpoint]:
        """The setpoints to one module seen since monotonic ``since``."""
        return [s.message for s in self.observer.since(self.observer.setpoints, since,  # type: ignore[misc]
                                                        module_id)]


def start_rig(logs: Path, modules: tuple[str, ...], rig_file: Path = PAPER_RIG,
              hardware: str = "sim", group_by: str = "module", tls: Path | None = None,
              transport: str = "quic") -> RunningRig:
    """The sim, an agent per module (or per stack) and the coordinator as processes, with an
    observer (``hardware``, ``group_by``, ``tls``: as ``launch --hardware``, ``--group-by``,
    ``--tls``; the observer's session is then the hub, as ``router``)."""
    port = free_port()
    rig = load_rig(rig_file)
    groups = module_groups(rig, modules, group_by)
    procs = RigProcesses(rig_file, port, logs, hardware=hardware, modules=modules,
                         groups=groups, tls=tls, transport=transport)
    security = None if tls is None else Security(tls, "router", rig)
    bus = open_bridge([procs.hub], [], security=security)
    observer = RigObserver(bus, rig.name)
    procs.start_sim()
    for name in groups:
        procs.start_agent(name)
    procs.start_coordinator()
    return RunningRig(procs, observer, bus, logs, rig)


def stop_rig(rig: RunningRig) -> None:
    """Stop every child (and check that each was reaped) and the observer."""
    rig.procs.stop_all()
    rig.bus.close()
    assert not rig.procs.children  # every child was stopped and reaped
