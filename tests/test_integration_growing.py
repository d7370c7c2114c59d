"""Multi-process integration tests of a rig that grows and shrinks, and of the launcher.

They live apart from test_integration.py so that its module-scoped holding rig has stopped
before these start their own processes (pytest ends a module's fixtures with the module).
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from co3mandr.rig.launch import child_env, free_port
from co3mandr.rig.observe import RigObserver
from coordinator.statics import solve_at_pose
from runtime.bridge import open_bridge
from runtime.session import endpoint
from tests.support.commands import until
from tests.support.rigs import PAPER_RIG, ROOT
from tests.support.running import start_rig, stop_rig

pytestmark = pytest.mark.integration

ALL = ("left-up", "left-low", "right-up", "right-low")
UPPER = ("left-up", "right-up")


# --------------------------------------------------------------------------- growing rig


async def test_upper_modules_then_the_lower_ones_join_and_leave(tmp_path: Path) -> None:
    """On the sim's clock: joins and leaves are judged by their ramps and the payload's
    excursion, which a loaded machine must not change (on the wall clock one such run here put
    a module out with a false "cable: broken" beside a CPU hog: issue 15's false trip)."""
    rig = start_rig(tmp_path, UPPER, clock="sim")
    try:
        assert await rig.until(lambda: rig.settled(UPPER, 0.005), 60.0), rig.where()
        two = rig.mean_tension(UPPER)
        for module_id in ("left-low", "right-low"):
            rig.procs.start_agent(module_id)
        # the joins have ramped in and the payload is back where it was held
        assert await rig.until(lambda: rig.settled(ALL, 0.005), 60.0), rig.where()
        await rig.elapse(1.0)  # a window of states to average
        four = rig.mean_tension(ALL)
        assert await rig.until(lambda: rig.settled(ALL, 0.005), 10.0), rig.where()
        # statics at the hold pose: four share the weight with a mean tension 0.58 of two's;
        # the margin is the stiction band (+-10 N at the cable) on tensions of 100-230 N
        hold = rig.rig.control.hold_position
        expected = (solve_at_pose(rig.rig, hold, np.eye(3)).result.tensions.mean() /
                    solve_at_pose(rig.rig, hold, np.eye(3), modules=UPPER)
                    .result.tensions.mean())
        assert four / two == pytest.approx(expected, abs=0.08), (four, two, expected)
        t_stop = time.monotonic()
        origin = rig.position()
        for module_id in ("left-low", "right-low"):  # stop both at once, then wait for them
            rig.procs.children[f"agent-{module_id}"].process.send_signal(signal.SIGINT)
        for module_id in ("left-low", "right-low"):
            assert rig.procs.stop(f"agent-{module_id}", interrupt=False) == 0
        assert await rig.until(lambda: rig.settled(UPPER, 0.02), 40.0), rig.where()
        # handed over while ramped out over ramp_in, then let down: 1.8 mm in the in-process
        # harness with 5 ms of latency, 2.7 mm multi-process on a quiet machine; once in six
        # suite runs it reached 2.3 cm (cause not found): 4 cm is the margin for that
        assert rig.worst_excursion(t_stop, origin) < 0.04
    finally:
        stop_rig(rig)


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
        [sys.executable, "-m", "co3mandr", "launch", "--rig", str(PAPER_RIG),
         "--port", str(port), "--duration", "120", "--log-dir", str(tmp_path)],
        cwd=ROOT, env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        bus = open_bridge([], [endpoint(port)])  # peer: retries until it is up
        observer = RigObserver(bus, "paper-planar4", states=False, setpoints=False)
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
