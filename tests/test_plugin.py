"""A lab's own hardware backend from its own package: installed from a temporary directory
(into a target folder on the agent's path, not into this environment), found through the
entry-point group ``co3mandr.hardware``, and run by an agent against the sim."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from co3mandr.rig.launch import RigProcesses, child_env, free_port
from tests.support.rigs import PAPER_RIG, ROOT

pytestmark = pytest.mark.integration

PACKAGE = {
    "pyproject.toml": """
        [build-system]
        requires = ["setuptools>=61"]
        build-backend = "setuptools.build_meta"

        [project]
        name = "mylab-winch"
        version = "0.1.0"

        [project.entry-points."co3mandr.hardware"]
        mylab = "mylab_winch:MyLabWinch"
    """,
    "mylab_winch.py": '''
        """A lab's winch backend: here the simulated world's, with a marker of its own."""
        from pathlib import Path

        from agents.sim_hardware import SimHardware


        class MyLabWinch(SimHardware):
            name = "mylab"

            def __init__(self, rig, spec, bridge, options):
                super().__init__(rig, spec, bridge, options)
                self.marker = Path(options["marker"])

            def read(self, timeout):
                frame = super().read(timeout)
                if frame is not None and not self.marker.exists():
                    self.marker.write_text(f"{frame.load_cell:.1f} N at t={frame.t:.3f}")
                return frame
    ''',
}


def test_a_plugin_backend_runs_an_agent(tmp_path: Path) -> None:
    source = tmp_path / "mylab-winch"
    source.mkdir()
    for name, text in PACKAGE.items():
        (source / name).write_text(textwrap.dedent(text).lstrip())
    target = tmp_path / "site"
    install = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
         "--target", str(target), str(source)], capture_output=True, text=True, timeout=300)
    assert install.returncode == 0, install.stdout + install.stderr
    marker = tmp_path / "marker.txt"
    env = child_env()
    env["PYTHONPATH"] = os.pathsep.join([str(target), env.get("PYTHONPATH", "")])
    procs = RigProcesses(PAPER_RIG, free_port(), tmp_path / "logs")
    try:
        procs.start_sim()
        agent = subprocess.run(
            [sys.executable, "-m", "co3mandr", "agent", "--rig", str(PAPER_RIG), "--module",
             "left-up", "--hardware", "mylab", "--hardware-option", f"link={procs.link}",
             "--hardware-option", f"marker={marker}", "--connect", procs.hub, "--listen",
             f"tcp/127.0.0.1:{free_port()}", "--duration", "3"],
            capture_output=True, text=True, timeout=120, cwd=ROOT, env=env)
    finally:
        procs.stop_all()
    assert agent.returncode == 0, agent.stdout + agent.stderr
    assert "(mylab hardware)" in agent.stderr + agent.stdout
    assert marker.exists() and " N at t=" in marker.read_text()  # frames came through it
