"""The ``co3mandr`` command, run as a user runs it: a subprocess of the installed script."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import PAPER_RIG

SCRIPT = Path(sys.executable).parent / "co3mandr"


def run(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    command = [str(SCRIPT)] if SCRIPT.exists() else [sys.executable, "-m", "co3mandr.cli"]
    return subprocess.run([*command, *args], capture_output=True, text=True, timeout=timeout,
                          check=False)


def test_help_lists_every_subcommand() -> None:
    out = run("--help")
    assert out.returncode == 0
    for name in ("solve", "bench"):
        assert name in out.stdout


def test_solve_table() -> None:
    out = run("solve", "--rig", str(PAPER_RIG), "--position", "0", "0", "1")
    assert out.returncode == 0, out.stderr
    assert "left-up" in out.stdout and "feasible" in out.stdout


def test_solve_json() -> None:
    out = run("solve", "--rig", str(PAPER_RIG), "--position", "0.2", "0", "1.1", "--json",
              "--modules", "left-up,right-up")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert set(data["tensions"]) == {"left-up", "right-up"}
    assert data["feasible"] is True
    assert data["wrench"]["z"] == pytest.approx(27.2 * 9.81, rel=0.01)


def test_solve_infeasible_exits_3() -> None:
    out = run("solve", "--rig", str(PAPER_RIG), "--position", "0", "0", "1",
              "--wrench", "0", "0", "5000", "0", "0", "0")
    assert out.returncode == 3
    assert "NOT feasible" in out.stdout


@pytest.mark.parametrize(("args", "code", "message"), [
    (["--position", "0", "0", "nan"], 2, "not finite"),
    (["--position", "0", "0"], 2, "--position"),
    (["--position", "0", "0", "1", "--modules", "left-up,nobody"], 1, "nobody"),
])
def test_solve_bad_input(args: list[str], code: int, message: str) -> None:
    out = run("solve", "--rig", str(PAPER_RIG), *args)
    assert out.returncode == code
    assert message in out.stderr


def test_solve_coincident_pose_is_a_clear_error() -> None:
    out = run("solve", "--rig", str(PAPER_RIG), "--position", "-1.85", "0", "2.35")
    assert out.returncode == 1
    assert "coincides" in out.stderr


def test_bad_rig_file(tmp_path: Path) -> None:
    rig = tmp_path / "broken.toml"
    rig.write_text(PAPER_RIG.read_text().replace('mass = "27.2 kg"', 'mass = "27.2 furlongs"'))
    out = run("solve", "--rig", str(rig), "--position", "0", "0", "1")
    assert out.returncode == 2
    assert "broken.toml: payload.mass" in out.stderr
    assert "Traceback" not in out.stderr


def test_bench_qp_prints_a_table() -> None:
    out = run("bench", "qp", "--sizes", "2,4", "--steps", "30", "--reference-steps", "10")
    assert out.returncode == 0, out.stderr
    lines = [line for line in out.stdout.splitlines() if line.startswith("| ")]
    assert len(lines) == 1 + 2 * 2 * 3  # header, 2 dofs x 2 sizes x 3 backends


def test_launch_on_a_port_in_use_is_a_clear_error() -> None:
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        out = run("launch", "--rig", str(PAPER_RIG), "--port", str(port), "--duration", "1")
    assert out.returncode == 2
    assert "already in use" in out.stderr and "Traceback" not in out.stderr
