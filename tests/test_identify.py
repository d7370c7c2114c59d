"""Identification of a module's winch and calibration of its load cell (issue 16): the fits on
data made to their models, the procedures on every module of the paper's and the spatial rig
on the bench (each true winch up to +-30 % off its rig file's, seeded), the rig file written
with its comments kept, and the step response of a mis-set rig before and after."""

from __future__ import annotations

import dataclasses
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from agents.identify import (
    Estimate,
    fit_lag,
    fit_slack,
    fit_tied,
    identify_slack,
    identify_tied,
    load_cell_scale,
    load_cell_zero,
    merged,
    settings,
)
from co3mandr.bench.harness import BenchHardware
from co3mandr.bringup.rigedit import set_module_settings, write_module_settings
from co3mandr.experiments.step import run_step
from schemas.errors import RigError
from schemas.rig import GRAVITY, Drive, Rig
from schemas.rigfile import load_rig
from sim.world import true_drives
from tests.support.commands import cli_here
from tests.support.rigs import PAPER_RIG, SPATIAL_RIG

SPREAD = 0.3


def spread(rig: Rig, seed: int = 1, breakaway: float = 1.3) -> Rig:
    """The rig with each true winch up to +-30 % off its rig file's (seeded), its data
    sheet's breakaway ``breakaway`` times its Coulomb friction (a stiction band to find)."""
    def sheet(d: Drive) -> Drive:
        return dataclasses.replace(d, friction_breakaway=breakaway * d.friction_coulomb)

    modules = tuple(dataclasses.replace(m, drive=sheet(m.drive), datasheet=sheet(m.drive))
                    for m in rig.modules)
    return dataclasses.replace(rig, modules=modules, sim=dataclasses.replace(
        rig.sim, winch_spread=SPREAD, winch_seed=seed))


# ---------------------------------------------------------------- fits


def test_fit_slack_recovers_coulomb_and_viscous_friction() -> None:
    v = np.array([0.05, -0.05, 0.1, -0.1, 0.2, -0.2, 0.3, -0.3])
    f = 8.0 * np.sign(v) + 2.5 * v
    coulomb, viscous, rms = fit_slack(v, f + np.array([0.01, -0.01] * 4))
    assert coulomb.value == pytest.approx(8.0, abs=0.02)
    assert viscous.value == pytest.approx(2.5, rel=0.05)
    assert rms < 0.02
    with pytest.raises(ValueError, match="both directions"):
        fit_slack(np.abs(v), f)


def test_fit_lag_tells_the_lag_from_the_dead_time() -> None:
    h, lag, dead = 1e-3, 0.8e-3, 2
    commanded = np.where((np.arange(400) // 20) % 2, 2.0, 1.0)
    measured = np.zeros(400)
    for k in range(399):
        drive = commanded[k - dead] if k >= dead else 0.0
        measured[k + 1] = measured[k] + (1.0 - math.exp(-h / lag)) * (drive - measured[k])
    found, d, _ = fit_lag(np.arange(400) * h, commanded, measured)
    assert d == dead
    assert found.value == pytest.approx(lag, rel=0.01)
    with pytest.raises(ValueError, match="does not follow"):
        fit_lag(np.arange(400) * h, commanded, np.zeros(400))


def test_fit_tied_slope_friction_and_breakaway() -> None:
    rng = np.random.default_rng(0)
    n = 2000
    current = 2.0 + 4.0 * np.abs(np.sin(np.arange(n) / 200.0))
    speed = np.where(np.arange(n) % 400 < 50, 0.0, np.where((np.arange(n) // 200) % 2, 0.01, -0.01))
    tension = 20.0 * current + 9.0 * np.sign(speed) + rng.normal(0.0, 0.2, n)
    # where stuck, the drum held 12 N before it broke away
    starts = np.flatnonzero((speed[:-1] == 0.0) & (speed[1:] != 0.0))
    tension[starts] = 20.0 * current[starts] + 12.0
    npa, coulomb, breakaway, _ = fit_tied(current, tension, speed, 0.005)
    assert npa.value == pytest.approx(20.0, rel=0.01)
    assert coulomb.value == pytest.approx(9.0, abs=0.1)
    assert breakaway.value == pytest.approx(12.0, abs=0.3)
    with pytest.raises(ValueError, match="hardly moved"):
        fit_tied(current, tension, np.zeros(n), 0.005)
    with pytest.raises(ValueError, match="falls as the motor pulls"):
        fit_tied(current, -tension, speed, 0.005)


def test_settings_are_the_rig_files_words(paper_rig: Rig) -> None:
    spec = paper_rig.module("left-up")
    values = settings(spec, {
        "newtons per amp": Estimate("newtons per amp", 21.0, 0.1, "N/A"),
        "Coulomb friction": Estimate("Coulomb friction", 9.5, 0.1, "N", "friction_coulomb"),
        "breakaway force": Estimate("breakaway force", 9.0, 0.3, "N", "friction_breakaway"),
        "current lag": Estimate("current lag", 0.00052, 1e-5, "s", "current_lag")})
    assert values["torque_constant"] == "0.35 N*m/A"  # 21 N/A * 0.05 m / 3
    assert values["current_lag"] == "0.52 ms"
    assert values["friction_breakaway"] == values["friction_coulomb"] == "9.5 N"
    low = Estimate("Coulomb friction", 9.0, 0.01, "N", "friction_coulomb")
    high = Estimate("Coulomb friction", 9.9, 0.5, "N", "friction_coulomb")
    from agents.identify import Identified
    a, b = Identified("tied"), Identified("slack")
    a.add(high)
    b.add(low)
    assert merged(a, b)["Coulomb friction"] is low  # the surer one


# ---------------------------------------------------------------- on the bench


def _within(found: float, true: float, rel: float) -> bool:
    return abs(found - true) <= rel * abs(true)


def _identify(rig: Rig, module_id: str) -> tuple[dict[str, Estimate], Drive, list[str]]:
    spec = rig.module(module_id)
    tied = identify_tied(BenchHardware(rig, module_id, "tied"), spec)
    npa = tied.estimates["newtons per amp"].value
    slack = identify_slack(BenchHardware(rig, module_id, "slack"), spec, npa)
    return merged(tied, slack), true_drives(rig)[rig.module_ids.index(module_id)], slack.notes


CASES = [(PAPER_RIG, m) for m in ("left-up", "left-low", "right-up", "right-low")] + \
    [(SPATIAL_RIG, m) for m in ("ne-high", "ne-low", "nw-high", "nw-low", "sw-high", "sw-low",
                                "se-high", "se-low")]


@pytest.mark.parametrize(("path", "module_id"), CASES,
                         ids=[f"{p.stem}-{m}" for p, m in CASES])
def test_identify_recovers_every_true_winch(path: Path, module_id: str) -> None:
    rig = spread(load_rig(path))
    found, true, notes = _identify(rig, module_id)
    spec = rig.module(module_id)
    assert _within(found["newtons per amp"].value, true.newtons_per_amp(), 0.1), found
    assert abs(found["Coulomb friction"].value - true.friction_coulomb) < 1.0, found
    assert _within(found["viscous friction"].value, true.friction_viscous, 0.1), found
    assert _within(found["breakaway force"].value, true.friction_breakaway, 0.1), found
    assert _within(found["current lag"].value, true.current_lag, 0.1), found
    if true.friction_breakaway > 1.1 * true.friction_coulomb:
        assert _within(found["stiction band"].value, true.stiction_band, 0.1), (found, true)
    else:  # a drum that takes no more to start than to slide has no band to find
        assert "stiction band" not in found and any("stiction band" in n for n in notes)
    assert true.newtons_per_amp() != pytest.approx(spec.drive.newtons_per_amp(), rel=0.01)


def test_the_band_is_not_made_up_when_the_drum_has_none(paper_rig: Rig) -> None:
    # the shipped rig's winch takes no more to start than to slide: nothing to find
    spec = paper_rig.module("left-up")
    slack = identify_slack(BenchHardware(paper_rig, "left-up", "slack"), spec)
    assert "stiction band" not in slack.estimates
    assert any("not written" in n for n in slack.notes)


def test_identify_refuses_a_cable_that_is_not_as_said(paper_rig: Rig) -> None:
    spec = paper_rig.module("left-up")
    with pytest.raises(ValueError, match="not tied"):
        identify_tied(BenchHardware(paper_rig, "left-up", "slack"), spec)
    hanging = BenchHardware(paper_rig, "left-up", "hanging", mass=10.0)
    with pytest.raises(ValueError, match="not slack"):
        identify_slack(hanging, spec)


def test_load_cell_calibration_finds_the_bias_and_scale(paper_rig: Rig) -> None:
    rig = dataclasses.replace(paper_rig, sim=dataclasses.replace(
        paper_rig.sim, load_cell_bias=3.0, load_cell_scale=1.04))
    spec = rig.module("right-up")
    zero = load_cell_zero(BenchHardware(rig, "right-up", "slack"), spec)
    fit = load_cell_scale(BenchHardware(rig, "right-up", "hanging", mass=12.0), spec, 12.0,
                          zero.value)
    assert abs(zero.value - 3.0) < 0.5
    assert abs(fit.scale.value - 1.04) < 0.005 * 1.04
    assert fit.agrees, fit
    # a mass typed twice as heavy as it is: the current says otherwise, and it is refused
    wrong = load_cell_scale(BenchHardware(rig, "right-up", "hanging", mass=12.0), spec, 24.0,
                            zero.value)
    assert not wrong.agrees
    with pytest.raises(ValueError, match="is the mass on the cable"):
        load_cell_scale(BenchHardware(rig, "right-up", "slack"), spec, 12.0, zero.value)


def test_a_hung_mass_starts_still_and_one_out_of_reach_is_refused(paper_rig: Rig) -> None:
    hw = BenchHardware(paper_rig, "right-up", "hanging", mass=12.0)
    weight = 12.0 * GRAVITY
    assert abs(hw.world.tensions[hw.i] - weight) < 0.001 * weight
    spec = paper_rig.module("right-up")
    with pytest.raises(ValueError, match="out of the winch's reach"):
        load_cell_scale(hw, spec, 60.0, 0.0)  # 589 N where the motor lifts 420 N
    with pytest.raises(ValueError, match="out of the winch's reach"):
        load_cell_scale(hw, spec, 1.0, 0.0)  # lighter than twice the friction: not lowered
    assert hw.world.t == 0.0  # refused before anything moved


# ---------------------------------------------------------------- the rig file


def test_settings_go_into_the_modules_table_with_comments_kept(tmp_path: Path) -> None:
    path = tmp_path / "rig.toml"
    shutil.copy(PAPER_RIG, path)
    before = path.read_text()
    diff = write_module_settings(path, "right-up", {"friction_coulomb": "9.1 N",
                                                    "load_cell_scale": 1.02})
    after = path.read_text()
    assert "+friction_coulomb = \"9.1 N\"" in diff and "+load_cell_scale = 1.02" in diff
    assert [line for line in before.splitlines() if "#" in line] == \
        [line for line in after.splitlines() if "#" in line]
    rig = load_rig(path)
    assert rig.module("right-up").drive.friction_coulomb == 9.1
    assert rig.module("right-up").load_cell_scale == 1.02
    assert rig.module("left-up").drive.friction_coulomb == 10.0
    # the sim's true winch is the data sheet's: identifying a module does not change it
    assert true_drives(rig) == true_drives(load_rig(PAPER_RIG))
    with pytest.raises(ValueError, match="no \\[\\[modules\\]\\] table with id = 'nope'"):
        set_module_settings(path, "nope", {"friction_coulomb": "1 N"})
    with pytest.raises(RigError, match="friction_breakaway"):
        write_module_settings(path, "right-up", {"friction_breakaway": "2 N"})
    assert path.read_text() == after  # nothing half written


# ---------------------------------------------------------------- end to end


def _hw(*args: str) -> subprocess.CompletedProcess[str]:
    return cli_here("hw", *args)


def test_identified_rig_steps_without_overshoot(tmp_path: Path) -> None:
    """A rig file whose winches are up to 30 % off, their friction 30 % above it: E1 misses
    the paper's shape; after ``hw
    identify --sim --write`` (tied, then slack) on every module it meets it."""
    path = tmp_path / "rig.toml"
    # each module's table believes a breakaway its winch does not have ([module_defaults]
    # is the data sheet the sim's true winches are drawn around)
    text = PAPER_RIG.read_text().replace(
        '[[modules]]\n', '[[modules]]\nfriction_breakaway = "13 N"\n')
    path.write_text(text.replace(
        "[sim]", "[sim]\nwinch_spread = 0.3\nwinch_seed = 1\nfriction_scale = 1.3", 1))
    mis_set = load_rig(path)
    before = run_step(mis_set).ours["steps"]
    assert any(s["overshoot_pct"] > 5.0 or s["settle_s"] > 0.1 for s in before), before
    for module_id in mis_set.module_ids:
        for cable in ("tied", "slack"):
            result = _hw("identify", "--rig", str(path), "--module", module_id, "--cable",
                         cable, "--sim", "--write")
            assert result.returncode == 0, result.stderr
            assert "written:" in result.stdout and "@@" in result.stdout, result.stdout
    identified = load_rig(path)
    assert true_drives(identified) == true_drives(mis_set)
    after = run_step(identified).ours["steps"]
    print("E1 mis-set:", [(s["rise_s"], s["overshoot_pct"], s["settle_s"]) for s in before])
    print("E1 identified:", [(s["rise_s"], s["overshoot_pct"], s["settle_s"]) for s in after])
    for s in after:  # the paper's shape (issue 16)
        assert s["rise_s"] < 0.075 and s["overshoot_pct"] <= 5.0 and s["settle_s"] < 0.1, after


def test_calibrate_load_cell_cli(tmp_path: Path) -> None:
    path = tmp_path / "rig.toml"
    path.write_text(PAPER_RIG.read_text().replace(
        "[sim]", "[sim]\nload_cell_bias = \"-2 N\"\nload_cell_scale = 0.97", 1))
    result = _hw("calibrate-load-cell", "--rig", str(path), "--module", "left-low",
                  "--mass", "30", "--sim", "--write", "--yes")  # 30 kg said, the sim's 30 kg
    assert result.returncode == 0, result.stderr
    rig = load_rig(path)
    assert abs(rig.module("left-low").load_cell_offset - (-2.0)) < 0.5
    assert abs(rig.module("left-low").load_cell_scale - 0.97) < 0.005 * 0.97
    bad = _hw("calibrate-load-cell", "--rig", str(path), "--module", "nope", "--mass", "30",
              "--sim")
    assert bad.returncode == 2 and "no module 'nope'" in bad.stderr
