"""Rigs running as processes for the multi-process tests: :class:`RunningRig` (a launched rig
with the tests' views of its wire), :func:`start_rig` and :func:`stop_rig`, the session's
:class:`SharedRig`, and an emulated CAN bench (:func:`emulated_bench`)."""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from co3mandr.rig.launch import LiveRig, child_env
from runtime.bridge import Bridge
from schemas import keys
from schemas.messages import (
    CoordinatorStatus,
    EStop,
    OperatorCommand,
    OperatorReply,
    TensionSetpoint,
)
from schemas.rigfile import load_rig
from tests.support.commands import until
from tests.support.rigs import PAPER_RIG


@contextlib.contextmanager
def emulated_bench(rig: Path, plants: dict[str, tuple[str, list[str]]], log: Path,
                   seconds: float = 300.0) -> Iterator[str]:
    """A sim of ``rig`` whose ``plants`` (module: its drive's protocol, its plants) are
    emulated drives with their sensor nodes on one co3mandr-udp bus: the bus's channel, once
    its sensor nodes are heard; the sim stopped after."""
    import can

    from co3mandr.rig.launch import free_port

    channel = f"udp/127.0.0.1:{free_port()}"
    args = [sys.executable, "-m", "co3mandr", "sim", "--rig", str(rig), "--listen",
            f"tcp/127.0.0.1:{free_port()}", "--duration", f"{seconds:g}"]
    for module, (protocol, states) in plants.items():
        args += ["--drive", f"{module}={protocol}@{channel}"]
        args += [a for state in states for a in ("--plant", f"{module}={state}")]
    with log.open("wb") as out:
        sim = subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT, env=child_env())
    try:
        bus = can.Bus(interface="co3mandr-udp", channel=channel)
        try:  # until its sensor nodes are heard (the sim is up)
            for _ in range(200):
                if bus.recv(0.1) is not None:
                    break
                assert sim.poll() is None, log.read_text()
        finally:
            bus.shutdown()
        yield channel
    finally:
        sim.terminate()
        sim.wait(timeout=10.0)


STILL = 0.005
"""m/s: a payload slower than this is held still (a goto's cruise is 0.1-0.3 m/s; the paper
rig's hold, measured here over 6 s: p99 0.8 mm/s, and 1.5 mm/s beside two CPU hogs)."""


SLOWEST = 0.05
"""The slowest real-time factor a test on the sim's clock waits for (this machine has run the
paper rig at 0.15 of real time): its bound in wall seconds per second of the rig's time."""


class RunningRig(LiveRig):
    """A multi-process rig on 127.0.0.1 (:class:`co3mandr.rig.launch.LiveRig`), with the tests'
    views of its wire."""

    def rig_now(self) -> float:
        """The rig's time (:meth:`LiveRig.now`), 0 before it has any."""
        return self.now() or 0.0

    async def until(self, predicate: Callable[[], bool], seconds: float,
                    poll: float = 0.05) -> bool:
        """Poll ``predicate`` until it holds or ``seconds`` of the rig's time pass (on the
        sim's clock bounded by :data:`SLOWEST` too, in wall seconds)."""
        start = self.rig_now()
        wall = seconds / SLOWEST if self.clock == "sim" else seconds
        await until(lambda: predicate() or self.rig_now() - start > seconds, wall, poll)
        return predicate()

    async def elapse(self, seconds: float) -> None:
        """Wait ``seconds`` of the rig's time."""
        await self.until(lambda: False, seconds)

    def sim_stats(self) -> dict[str, Any]:
        """The sim's statistics (its steps, its time, the steps it took without a module)
        and its bases' true positions."""
        replies = self.bus.query(keys.sim_stats(self.rig.name),
                                 OperatorCommand("stats").encode(), timeout=5.0)
        assert replies, "the sim did not answer its stats query"
        return OperatorReply.decode(replies[0]).data

    @property
    def bus(self) -> Bridge:
        """The hub's session."""
        return self.bridge

    @property
    def logs(self) -> Path:
        """The folder of the processes' logs."""
        assert self.log_dir is not None
        return self.log_dir

    def reset(self, timeout: float = 40.0) -> bool:
        """Back to a known hold between tests: every module's agent and one coordinator named
        ``coordinator`` running (what a test killed is started again, what it added is
        stopped), the e-stop released, the payload at the hold pose and ACTIVE with every
        module. False when that cannot be had within ``timeout`` s (the sim gone, a module
        faulted for good): then a fresh rig is wanted."""
        self.procs.poll()
        if "sim" not in self.procs.children:
            return False
        wanted = {"sim", "coordinator", *(f"agent-{g}" for g in self.groups)}
        for name in [n for n in self.procs.children if n not in wanted]:
            self.procs.stop(name)
        for group in self.groups:
            if f"agent-{group}" not in self.procs.children:
                self.procs.start_agent(group)
        if "coordinator" not in self.procs.children:
            self.procs.start_coordinator()
        self.bus.publisher(keys.estop(self.rig.name)).put(
            EStop(engage=False, source="tests", reason="reset", stamp=time.time()))
        since = time.monotonic()  # a status from before now may be a stopped coordinator's
        end = since + timeout
        moved = False
        for _ in range(int(timeout / 0.1) + 1):
            if self.observer.since(self.observer.status, since) and \
                    self.settled(self.modules, 0.01):
                return True
            status = self.fresh_status()
            if (not moved and status is not None and status.mode == "ACTIVE"
                    and set(status.members) == set(self.modules)):
                # a coordinator just started may not answer yet: asked again next time
                replies = self.bus.query(
                    keys.coordinator_cmd(self.rig.name, "goto"),
                    OperatorCommand("goto", {"position": self.target.tolist()}).encode(),
                    timeout=1.0)
                moved = bool(replies) and OperatorReply.decode(replies[0]).ok
            if time.monotonic() > end:
                break
            time.sleep(0.1)
        return False

    @property
    def target(self) -> np.ndarray:
        """The hold position of the rig file."""
        return np.asarray(self.rig.control.hold_position)

    def where(self) -> str:
        """The rig's state and the tail of every process's log (after a stack dump of each
        live process)."""
        pose = self.observer.pose()
        status = self.observer.latest_status()
        seen = self.observer.status[-1] if self.observer.status else None
        age = f"{time.monotonic() - seen.mono:.2f} s old" if seen is not None else "none"
        head = (f"true pose {pose.position if pose else None}, velocity "
                f"{pose.velocity if pose else None}\nstatus ({age}, rig time now "
                f"{self.rig_now():.3f} s) {status}\n")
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
        """The coordinator's newest status, if it is younger than half a second (on the
        sim's clock, than a quarter second of the rig's time)."""
        seen = self.observer.status[-1] if self.observer.status else None
        if seen is None:
            return None
        status: CoordinatorStatus = seen.message
        young = 0.5  # s; on the sim's clock, a quarter second of the rig's time
        if status.clock == "sim" and status.realtime_factor > 0.0:
            young = max(young, 0.25 / status.realtime_factor)
        return status if time.monotonic() - seen.mono <= young else None

    def members(self) -> tuple[str, ...]:
        """The members of the newest fresh status."""
        status = self.fresh_status()
        return status.members if status is not None else ()

    def settled(self, modules: tuple[str, ...], tolerance: float = 0.01) -> bool:
        """ACTIVE with exactly ``modules``, the payload within ``tolerance`` of the target and
        still (slower than :data:`STILL`: a payload still arriving from a goto is not an origin
        to measure a test's excursions from)."""
        status = self.fresh_status()
        pose = self.observer.pose()
        return (status is not None and pose is not None and status.mode == "ACTIVE"
                and set(status.members) == set(modules)
                and float(np.linalg.norm(np.asarray(pose.position) - self.target)) < tolerance
                and float(np.linalg.norm(pose.velocity)) < STILL)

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
              transport: str = "quic", isolated: tuple[str, Any] | None = None,
              clock: str = "wall") -> RunningRig:
    """The sim, an agent per module (or per stack) and the coordinator as processes, with an
    observer (``hardware``, ``group_by``, ``tls``, ``clock``: as ``launch --hardware``,
    ``--group-by``, ``--tls``, ``--clock``; the observer's session is then the hub, as
    ``router``; ``isolated``: as :class:`LiveRig`'s). Tests that judge control run on the
    sim's clock (right on a slow or loaded machine); those that judge timing faults (freezes,
    kills, link cuts) on the wall clock."""
    rig = RunningRig(rig_file, logs, modules=modules, hardware=hardware, group_by=group_by,
                     tls=tls, transport=transport, isolated=isolated, clock=clock)
    rig.start()
    return rig


class SharedRig:
    """The paper rig with all four modules, plain, shared by the multi-process tests of a
    session (``plain_rig`` on the wall clock, ``sim_rig`` on the sim's): each test gets it
    reset to a known hold (:meth:`RunningRig.reset`), or a fresh one where it cannot be, where
    the test before said it spoiled it (a cable cut for good), or where it runs on the other
    clock."""

    def __init__(self, folders: pytest.TempPathFactory) -> None:
        self._folders = folders
        self.rig: RunningRig | None = None
        self.spoiled = False
        self.starts = 0
        self.problems: list[str] = []

    def get(self, clock: str = "wall") -> RunningRig:
        """The rig at its hold on ``clock``, every process running (a fresh one if need be)."""
        if self.rig is not None and not self.spoiled and self.rig.clock == clock and \
                self.rig.reset():
            return self.rig
        self.close()
        self.rig = start_rig(self._folders.mktemp("plain"), load_rig(PAPER_RIG).module_ids,
                             clock=clock)
        self.starts += 1
        self.spoiled = False
        self.rig.wait_lifted(timeout=60.0)  # a fresh rig too is at its hold for the test
        return self.rig

    def close(self) -> None:
        """Stop the rig; what went wrong in its stop is kept for the session's end."""
        if self.rig is not None:
            self.problems += self.rig.stop()
            self.rig = None


def stop_rig(rig: RunningRig) -> None:
    """Stop every child and the observer: each child reaped, each exit clean, no traceback in
    a log."""
    problems = rig.stop()
    assert not rig.procs.children  # every child was stopped and reaped
    assert problems == [], "\n".join(problems)
