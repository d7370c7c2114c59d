"""The package as a user installs it: the wheel built from this tree, installed with its
dependencies into a fresh venv, its command run from a folder outside the tree (so that
nothing of the clone is importable): ``--help``, ``solve`` on a shipped rig by name and by
path, ``launch --help``, and a missing rig file said with where it was looked for."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support.rigs import PAPER_RIG, ROOT

pytestmark = pytest.mark.integration


def _run(command: list[str], cwd: Path, timeout: float = 600.0
         ) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    return subprocess.run(command, cwd=cwd, capture_output=True, text=True, timeout=timeout,
                          stdin=subprocess.DEVNULL, env=env)


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The ``co3mandr`` command of a fresh venv with the wheel installed, and a folder
    outside the tree to run it in."""
    where = tmp_path_factory.mktemp("wheel")
    # built from a copy of the tree: a build/ folder left in it would slip stale files in
    source = where / "source"
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(
        ".git", ".venv", "build", "*.egg-info", "__pycache__", ".*_cache", ".hypothesis",
        "tests"))
    built = _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
                  str(where / "dist"), str(source)], where)
    assert built.returncode == 0, built.stderr
    wheels = sorted((where / "dist").glob("co3mandr-*.whl"))
    assert len(wheels) == 1, wheels
    venv = where / "venv"
    made = _run([sys.executable, "-m", "venv", str(venv)], where)
    assert made.returncode == 0, made.stderr
    pip = _run([str(venv / "bin" / "python"), "-m", "pip", "install", "-q", str(wheels[0])],
               where)
    assert pip.returncode == 0, pip.stderr
    away = where / "elsewhere"
    away.mkdir()
    return venv / "bin" / "co3mandr", away


def test_the_installed_command_runs_outside_the_tree(installed: tuple[Path, Path]) -> None:
    command, away = installed
    helped = _run([str(command), "--help"], away, 60.0)
    assert helped.returncode == 0, helped.stderr
    assert "launch" in helped.stdout and "experiment" in helped.stdout
    launch = _run([str(command), "launch", "--help"], away, 60.0)
    assert launch.returncode == 0 and "--rig" in launch.stdout, launch.stderr


@pytest.mark.parametrize("rig", ["paper-planar4", str(PAPER_RIG)])
def test_solve_on_a_shipped_rig(installed: tuple[Path, Path], rig: str) -> None:
    command, away = installed
    solved = _run([str(command), "solve", "--rig", rig, "--position", "0.1", "0", "1.0",
                   "--json"], away, 120.0)
    assert solved.returncode == 0, solved.stderr
    assert '"feasible": true' in solved.stdout


def test_a_missing_rig_says_where_it_looked(installed: tuple[Path, Path]) -> None:
    command, away = installed
    missing = _run([str(command), "solve", "--rig", "nowhere", "--position", "0", "0", "1"],
                   away, 60.0)
    assert missing.returncode == 2
    assert "no rig file 'nowhere'" in missing.stderr and "paper-planar4" in missing.stderr
    assert "share/co3mandr/rigs" in missing.stderr  # the wheel's data files, not the clone
