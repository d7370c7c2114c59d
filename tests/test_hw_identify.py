"""``hw identify`` and ``hw calibrate-load-cell`` end to end on emulated modules (issue 16):
the paper rig with each true winch up to 30 % off its rig file and a load cell with a bias and
a scale error, its modules as emulated MIT drives with their sensor nodes on a co3mandr-udp bus,
on the bench (``co3mandr sim --plant MODULE=tied-cable|slack-cable|hanging-mass``); the tools
run over the agent's own CAN backend and write the rig file, which then loads with what they
found."""

from __future__ import annotations

import subprocess
import sys
from contextlib import AbstractContextManager
from pathlib import Path

import pytest

from co3mandr.rig.launch import child_env
from schemas.rigfile import load_rig
from sim.world import true_drives
from tests.support.rigs import PAPER_RIG
from tests.support.running import emulated_bench

pytestmark = pytest.mark.integration

BIAS, SCALE = 2.5, 1.03  # the sim's load cells: what they read is SCALE * tension + BIAS


def _rig_file(folder: Path) -> Path:
    """The paper rig, its winches 30 % off and its modules MIT drives on one bus."""
    text = PAPER_RIG.read_text().replace(
        'friction_coulomb = "10 N"', 'friction_coulomb = "10 N"\nfriction_breakaway = "13 N"')
    text = text.replace("[sim]", f"[sim]\nwinch_spread = 0.3\nwinch_seed = 4\n"
                                 f"load_cell_bias = \"{BIAS} N\"\nload_cell_scale = {SCALE}", 1)
    path = folder / "rig.toml"
    path.write_text(text)
    return path


def _bench(rig: Path, log: Path, plants: dict[str, str]) -> AbstractContextManager[str]:
    """A sim of ``rig`` with ``plants`` (module: bench state), each an emulated MIT drive on
    one bus; the bus's channel."""
    return emulated_bench(rig, {m: ("mit", [p]) for m, p in plants.items()}, log, 240.0)


def _hw(channel: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "co3mandr", "hw", *args, "--hardware",
                           "mit-can-emulated", "--hardware-option", f"channel={channel}"],
                          capture_output=True, text=True, timeout=120, env=child_env())


def test_identify_and_calibrate_on_emulated_modules(tmp_path: Path) -> None:
    """The order of docs/hardware.md: identify tied (the newtons per amp, through the load
    cell as it reads), calibrate the load cell (its check needs those), then slack."""
    path = _rig_file(tmp_path)
    believed = load_rig(path)
    truth = dict(zip(believed.module_ids, true_drives(believed), strict=True))
    rig_args = ["--rig", str(path)]
    with _bench(path, tmp_path / "sim-tied.log",
                {"left-up": "tied-cable", "right-up": "tied-cable"}) as channel:
        for module in ("left-up", "right-up"):
            tied = _hw(channel, "identify", *rig_args, "--module", module, "--cable", "tied",
                       "--write")
            assert tied.returncode == 0, tied.stdout + tied.stderr
            assert "@@" in tied.stdout and "written:" in tied.stdout, tied.stdout
    with _bench(path, tmp_path / "sim-slack.log",
                {"left-up": "slack-cable", "right-up": "slack-cable"}) as channel:
        slack = _hw(channel, "identify", *rig_args, "--module", "left-up", "--cable", "slack",
                    "--write")
        assert slack.returncode == 0, slack.stdout + slack.stderr
        zero = _hw(channel, "calibrate-load-cell", *rig_args, "--module", "right-up",
                   "--step", "zero", "--write", "--yes")
        assert zero.returncode == 0, zero.stdout + zero.stderr
    mass = believed.payload.mass  # the sim hangs the rig's payload
    with _bench(path, tmp_path / "sim-hanging.log", {"right-up": "hanging-mass"}) as channel:
        wrong = _hw(channel, "calibrate-load-cell", *rig_args, "--module", "right-up",
                    "--step", "scale", "--mass", f"{0.7 * mass}", "--write", "--yes")
        assert wrong.returncode == 1 and "refused" in wrong.stderr, wrong.stdout + wrong.stderr
        scale = _hw(channel, "calibrate-load-cell", *rig_args, "--module", "right-up",
                    "--step", "scale", "--mass", f"{mass}", "--write", "--yes")
        assert scale.returncode == 0, scale.stdout + scale.stderr
    rig = load_rig(path)  # what the agent runs with
    assert true_drives(rig) == list(truth.values())  # the modules are what they were
    up, right = rig.module("left-up"), rig.module("right-up")
    t = truth["left-up"]
    # identified through the load cell as it read (SCALE times the tension)
    assert abs(up.drive.newtons_per_amp() / SCALE - t.newtons_per_amp()) < \
        0.05 * t.newtons_per_amp()
    assert abs(up.drive.friction_coulomb - t.friction_coulomb) < 1.0
    assert abs(up.drive.friction_viscous - t.friction_viscous) < 0.1 * t.friction_viscous
    assert abs(up.drive.friction_breakaway - t.friction_breakaway) < 0.1 * t.friction_breakaway
    # the lag is a fraction of one 1 ms frame, read over a bus whose frames arrive on this
    # machine's wall clock: within 10 %, or a tenth of a frame (0.47 ms found 0.54 once)
    assert abs(up.drive.current_lag - t.current_lag) < max(0.1 * t.current_lag, 1e-4)
    assert abs(right.load_cell_offset - BIAS) < 0.5
    assert abs(right.load_cell_scale - SCALE) < 0.005 * SCALE, scale.stdout + wrong.stderr
