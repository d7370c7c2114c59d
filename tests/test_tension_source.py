"""Tension without a load cell, and the rig file's hardware tables."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from agents.controller import TensionFromCurrent, tension_from_current
from co3mandr.bench.harness import Harness
from schemas.errors import RigError
from schemas.rig import Rig
from schemas.rigfile import rig_from_dict
from tests.support.rigs import rig_data


def test_tension_from_current_is_the_drums_balance(paper_rig: Rig) -> None:
    drive = paper_rig.modules[0].drive
    pull = 5.0 * drive.newtons_per_amp()
    assert tension_from_current(drive, 5.0, 0.0) == pytest.approx(pull)  # at rest: the pull
    # paying out at 0.1 m/s: the friction holds back too, so the cable pulls harder
    assert tension_from_current(drive, 5.0, 0.1) == pytest.approx(
        pull + drive.friction_coulomb + drive.friction_viscous * 0.1)
    assert tension_from_current(drive, 5.0, -0.1) == pytest.approx(
        pull - drive.friction_coulomb - drive.friction_viscous * 0.1)


def test_a_rig_without_load_cells_lifts_and_holds(paper_rig: Rig) -> None:
    rig = dataclasses.replace(paper_rig, modules=tuple(
        dataclasses.replace(m, tension_source="current") for m in paper_rig.modules))
    h = Harness(rig, latency_steps=2)
    h.run(8.0)
    assert np.linalg.norm(h.world.position - rig.control.hold_position) < 0.02
    errors = []
    for _ in range(200):
        h.run(0.01)
        errors += [h.agents[m].state(0.0).tension - h.world.tensions[i]
                   for i, m in enumerate(rig.module_ids)]
    coulomb = rig.modules[0].drive.friction_coulomb
    # held still, the drums sit in their stiction band: off by at most the Coulomb friction
    assert float(np.sqrt(np.mean(np.square(errors)))) < coulomb
    assert h.agents["left-up"].state(0.0).mode == "ACTIVE"


def test_tension_from_current_sees_the_drum_accelerate(paper_rig: Rig) -> None:
    drive = paper_rig.modules[0].drive
    estimate = TensionFromCurrent(drive)
    at_rest = estimate.update(5.0, 0.0, 0.001)
    # 0.1 m/s more within a millisecond: 100 m/s^2 through the drum's reflected mass
    speeding = estimate.update(5.0, 0.1, 0.001)
    assert speeding - at_rest == pytest.approx(
        drive.friction_coulomb + drive.friction_viscous * 0.1 + drive.reflected_mass() * 100.0)


def test_tension_from_current_follows_a_goto(paper_rig: Rig) -> None:
    """Every module estimating, during a 0.5 m goto at 0.25 m/s: within the issue's 8 N RMS
    (what the drum's inertia and stiction leave: 1.5 N here, 11 N without the inertia term
    under the winch-aware loop)."""
    rig = dataclasses.replace(paper_rig, modules=tuple(
        dataclasses.replace(m, tension_source="current") for m in paper_rig.modules))
    h = Harness(rig, latency_steps=2)
    h.run(8.0)
    reply = h.command("goto", position=[0.5, 0.0, 1.0], speed=0.25)
    assert reply.ok, reply
    errors = []
    for _ in range(1250):  # its 2.5 s
        h.run(0.002)
        errors += [h.agents[m].state(0.0).tension - h.world.tensions[i]
                   for i, m in enumerate(rig.module_ids)]
    assert float(np.sqrt(np.mean(np.square(errors)))) < 6.0
    h.run(2.0)
    assert np.linalg.norm(h.world.position - [0.5, 0.0, 1.0]) < 0.005


def test_hardware_as_a_table_and_the_tension_source() -> None:
    data = rig_data()
    data["modules"][0]["hardware"] = {"backend": "mit-can", "interface": "socketcan",
                                      "channel": "can0", "node_id": 3, "model": "ak80-9"}
    data["modules"][0]["tension_source"] = "current"
    data["modules"][0]["computer"] = "left-stack"
    rig = rig_from_dict(data)
    spec = rig.modules[0]
    assert spec.hardware == "mit-can" and spec.tension_source == "current"
    assert dict(spec.hardware_options) == {"interface": "socketcan", "channel": "can0",
                                           "node_id": 3, "model": "ak80-9"}
    assert spec.computer == "left-stack" and rig.modules[1].computer == ""
    data["modules"][0]["tension_source"] = "strain-gauge"
    with pytest.raises(RigError, match="tension_source"):
        rig_from_dict(data)
    data["modules"][0]["tension_source"] = "load-cell"
    data["modules"][0]["hardware"] = {"interface": "socketcan"}
    with pytest.raises(RigError, match=r"hardware.*backend.*missing"):
        rig_from_dict(data)
