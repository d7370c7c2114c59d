"""Multi-process integration tests of a rig that grows and shrinks, and of the launcher.

They live apart from test_integration.py so that its module-scoped holding rig has stopped
before these start their own processes (pytest ends a module's fixtures with the module).
"""

from __future__ import annotations

import asyncio
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from co3mandr.launch import child_env, free_port
from co3mandr.observe import RigObserver
from schemas.runtime.bridge import Bridge
from schemas.runtime.session import open_session
from schemas.session import endpoint
from tests.conftest import PAPER_RIG, ROOT
from tests.test_integration import (
    ALL,
    RIG,
    _start,
    _stop,
    mean_tension,
    position,
    settled,
    until,
    worst_excursion,
)

pytestmark = pytest.mark.integration


# --------------------------------------------------------------------------- growing rig


async def test_upper_modules_then_the_lower_ones_join_and_leave(
        tmp_path: Path) -> None:
    rig = _start(tmp_path, ("left-up", "right-up"))
    try:
        upper = ("left-up", "right-up")
        assert await until(lambda: settled(rig, upper), timeout=40.0), rig.where()
        two = mean_tension(rig, upper)
        for module_id in ("left-low", "right-low"):
            rig.procs.start_agent(module_id)
        assert await until(lambda: settled(rig, ALL, 0.02), timeout=30.0), rig.where()
        await asyncio.sleep(1.0)
        four = mean_tension(rig, ALL)
        assert four < 0.8 * two  # more modules share the weight
        t_stop = time.monotonic()
        origin = position(rig)
        for module_id in ("left-low", "right-low"):  # stop both at once, then wait for them
            rig.procs.children[f"agent-{module_id}"].process.send_signal(signal.SIGINT)
        for module_id in ("left-low", "right-low"):
            assert rig.procs.stop(f"agent-{module_id}", interrupt=False) == 0
        assert await until(lambda: settled(rig, upper, 0.02), timeout=20.0), rig.where()
        # handed over while ramped out: a few mm on an idle machine, more under load
        assert worst_excursion(rig, t_stop, origin) < 0.2
    finally:
        _stop(rig)


# --------------------------------------------------------------------------- the launcher


def _children_of(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(entry.name))
    return out


async def test_sigint_to_the_launcher_stops_every_process(tmp_path: Path) -> None:
    port = free_port()
    launcher = subprocess.Popen(
        [sys.executable, "-m", "co3mandr.cli", "launch", "--rig", str(PAPER_RIG),
         "--port", str(port), "--duration", "120", "--log-dir", str(tmp_path)],
        cwd=ROOT, env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        bus = Bridge(open_session([], [endpoint(port)]))
        observer = RigObserver(bus, RIG, states=False, setpoints=False)
        try:
            seen = await until(lambda: observer.latest_status() is not None, timeout=30.0)
        finally:
            bus.close()
        assert seen, "the launched rig published no status at its endpoint"
        children = _children_of(launcher.pid)
        assert len(children) == 6  # sim, 4 agents, coordinator
        launcher.send_signal(signal.SIGINT)
        out, _ = launcher.communicate(timeout=30)
        text = out.decode(errors="replace")
        assert launcher.returncode == 0, text
        assert "stopped after" in text and "last status" in text
        assert all(not Path(f"/proc/{pid}").exists() or
                   "Z" in Path(f"/proc/{pid}/stat").read_text().split()[2:3]
                   for pid in children), "a child outlived the launcher"
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait(timeout=10)
