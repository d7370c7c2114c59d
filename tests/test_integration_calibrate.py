"""Set down anywhere, on the multi-process rig: ``co3mandr calibrate`` finds where a
tape-measured emulated CAN rig's modules stand, the running rig moves on where they were
found, and its anchor watch then catches a module whose base slides, holds the payload and
resumes once the base is re-estimated; by hand, the sim's hand carries the payload of a rig
with no coordinator (the sim, an agent per module and the coordinator as processes over zenoh,
on 127.0.0.1)."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest
import tomlkit

from schemas import keys
from schemas.link import FaultKind, SimFault
from schemas.messages import CoordinatorStatus
from schemas.rigfile import load_rig
from sim.world import true_base_poses
from tests.support.commands import cli, until
from tests.support.rigs import PAPER_RIG
from tests.support.running import start_rig

pytestmark = pytest.mark.integration

ALL = ("left-up", "left-low", "right-up", "right-low")
POSES = 4  # the fewest a solve takes (MIN_POSES); the rig is placed after each
BASE_MOST = 0.010  # m: the worst base error
DETECT = 1.5
"""s of the rig's time from the fault's sending: the watch's 0.2 s bound is the harness's
(tests/test_anchor_watch.py); over zenoh the fault's arrival and the status's rate (20 Hz)
come on top."""
REESTIMATE = 10.0  # s of the rig's time: the bound


def tape_measured(tmp_path: Path) -> Path:
    """The paper rig whose modules stand off their rig file's places by a tape measure's
    error (bases 0.2 m, headings 10 deg, tilts 5 deg, drum zeros 0.1 m; placement 3)."""
    doc = tomlkit.parse(PAPER_RIG.read_text())
    sim = doc["sim"]
    sim["base_error"], sim["heading_error"] = "0.2 m", "10 deg"  # type: ignore[index]
    sim["tilt_error"], sim["length_zero_error"] = "5 deg", "0.1 m"  # type: ignore[index]
    sim["placement_seed"] = 3  # type: ignore[index]
    path = tmp_path / "tape.toml"
    path.write_text(tomlkit.dumps(doc))
    return path


def status(rig: object) -> CoordinatorStatus | None:
    return rig.fresh_status()  # type: ignore[attr-defined, no-any-return]


async def test_calibrate_then_the_anchor_watch_catches_a_sliding_base(tmp_path: Path) -> None:
    """On the emulated CAN rig (every module's drive and sensor node over its bus, the code a
    real module runs), on the sim's clock: ``co3mandr calibrate`` lifted, then the anchor
    watch. (The simulated rig's calibration over zenoh is the test by hand's; lifted, the
    harness's, tests/test_calibration.py.)"""
    rig_file = tape_measured(tmp_path)
    truth = true_base_poses(load_rig(rig_file))
    rig = start_rig(tmp_path / "logs", ALL, rig_file=rig_file, hardware="mit-can-emulated",
                    clock="sim")
    try:
        # lifted on the base poses aligned at rest: it holds where its file would have it
        assert await until(lambda: rig.settled(ALL, 0.03), timeout=60.0), rig.where()
        out = tmp_path / "calibrated.toml"
        done = await asyncio.to_thread(cli, "calibrate", "--rig", str(rig_file), "--connect",
                                       rig.procs.hub, "--out", str(out), "--poses", str(POSES),
                                       timeout=900.0)
        assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
        calibrated = load_rig(out)
        assert calibrated.safety.anchor_watch
        for spec, true in zip(calibrated.modules, truth, strict=True):
            off = np.linalg.norm(np.subtract(spec.base_position, true.base))
            assert off < BASE_MOST, f"{spec.id}: base {1000 * off:.1f} mm off\n{done.stdout}"
        # the running rig moved on where the modules were found and watches them now
        s = status(rig)
        assert s is not None and s.mode == "ACTIVE" and not s.anchor_watch, s
        rig.bus.publisher(keys.sim_fault(rig.rig.name)).put(SimFault(
            module="left-up", fault=FaultKind.ANCHOR_SHIFT, offset=(0.0, 0.03, 0.0), over=0.1))
        caught = await rig.until(lambda: "left-up" in getattr(status(rig), "anchor_watch", ""),
                                 DETECT)
        assert caught, rig.where()
        held = status(rig)
        assert held is not None and held.source == "stop", held
        resumed = await rig.until(lambda: (s := status(rig)) is not None and not s.anchor_watch
                                  and s.mode == "ACTIVE" and set(s.members) == set(ALL),
                                  REESTIMATE)
        assert resumed, rig.where()
    finally:
        rig.stop()


async def test_by_hand_the_sims_hand_carries_a_tape_measured_rig_to_millimetres(
        tmp_path: Path) -> None:
    """A rig too uncertain to lift: no coordinator, every module at its floor; ``co3mandr
    calibrate --by-hand --sim-hand`` reads the modules' states over zenoh while the sim's
    scripted hand carries the payload (through the sim's disturbance, on the sim's clock, on
    which the hand's script runs) and finds every base within the issue's 10 mm."""
    from schemas.messages import ModuleMode
    from tests.support.running import RunningRig

    rig_file = tape_measured(tmp_path)
    believed = load_rig(rig_file)
    truth = true_base_poses(believed)
    rig = RunningRig(rig_file, tmp_path / "logs", modules=ALL, clock="sim")
    rig.start(coordinator=False)
    try:
        def at_floor(m: str) -> bool:
            s = rig.observer.latest_state(m)
            return s is not None and s.mode is ModuleMode.STANDBY and \
                s.tension > 0.5 * believed.module(m).t_min
        assert await rig.until(lambda: all(at_floor(m) for m in ALL), 30.0), rig.where()
        await rig.elapse(2.0)  # every cable taken up: the payload at rest
        out = tmp_path / "by-hand.toml"
        done = await asyncio.to_thread(cli, "calibrate", "--rig", str(rig_file), "--connect",
                                       rig.procs.hub, "--out", str(out), "--by-hand",
                                       "--sim-hand", "--poses", "6", timeout=900.0)
        assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
        assert "pose 6/6" in done.stdout
        for spec, true in zip(load_rig(out).modules, truth, strict=True):
            off = np.linalg.norm(np.subtract(spec.base_position, true.base))
            assert off < BASE_MOST, f"{spec.id}: base {1000 * off:.1f} mm off\n{done.stdout}"
    finally:
        rig.stop()
