"""The motion, workspace and experiment commands as a user types them: outputs, files and
clear errors (no rig running: these need none, or fail saying so)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from co3mandr.rig.client import read_waypoints
from co3mandr.rig.launch import free_port
from tests.support.commands import cli_here as cli
from tests.support.rigs import PAPER_RIG, SPATIAL_RIG


def test_workspace_prints_fractions_and_writes_a_png(tmp_path: Path) -> None:
    out = tmp_path / "ws.png"
    result = cli("workspace", "--rig", str(PAPER_RIG), "--resolution", "0.2", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert "with every module" in result.stdout and "any one lost" in result.stdout
    assert out.read_bytes()[:4] == b"\x89PNG"
    heavy = cli("workspace", "--rig", str(PAPER_RIG), "--resolution", "0.2", "--payload", "90")
    full = [float(line.split()[-2]) for r in (result, heavy) for line in r.stdout.splitlines()
            if "every module" in line]
    assert full[1] < full[0]


def test_workspace_of_the_spatial_rig_is_a_slice() -> None:
    result = cli("workspace", "--rig", str(SPATIAL_RIG), "--resolution", "0.5", "--level", "1.5")
    assert result.returncode == 0, result.stderr
    assert "the xy plane at z = 1.5 m" in result.stdout


def test_experiment_step_writes_its_report(e1: tuple[Any, Path], tmp_path: Path) -> None:
    result, out = e1
    assert result.returncode == 0, result.stderr
    figures = json.loads((out / "step" / "figures.json").read_text())
    assert figures["experiment"] == "step" and len(figures["ours"]["steps"]) == 4
    assert "50 N step: rise" in result.stdout
    refused = cli("experiment", "step", "--live", "--rig", str(PAPER_RIG), "--out",
                  str(tmp_path))
    assert refused.returncode != 0 and "--live runs scaling and amplify" in refused.stderr


def test_a_motion_command_without_a_rig_says_so() -> None:
    port = free_port()
    result = cli("coordinator", "goto", "0", "0", "1", "--rig", str(PAPER_RIG), "--connect",
                 f"tcp/127.0.0.1:{port}")
    assert result.returncode != 0
    assert "cannot open a zenoh session" in result.stderr or "no coordinator" in result.stderr


def test_waypoint_files(tmp_path: Path) -> None:
    good = tmp_path / "good.csv"
    good.write_text("x,y,z,roll,pitch,yaw\n# a comment\n0,0,1,0,0,0\n\n0.5,0,1.2,0,0,0.1\n")
    assert read_waypoints(str(good)) == [[0, 0, 1, 0, 0, 0], [0.5, 0, 1.2, 0, 0, 0.1]]
    short = tmp_path / "short.csv"
    short.write_text("0,0,1\n0,1\n")
    with pytest.raises(ValueError, match=r"short.csv:2: expected 3"):
        read_waypoints(str(short))
    words = tmp_path / "words.csv"
    words.write_text("0,0,1\nup,up,away\n")
    with pytest.raises(ValueError, match=r"words.csv:2: not numbers"):
        read_waypoints(str(words))
    with pytest.raises(ValueError, match="cannot be read"):
        read_waypoints(str(tmp_path / "missing.csv"))
    result = cli("coordinator", "path", "--file", str(short), "--rig", str(PAPER_RIG))
    assert result.returncode != 0 and "short.csv:2" in result.stderr
