"""The bring-up tools through the plugin API alone: a lab's own backend (here the bench's
simulated winch behind a class of the lab's, registered at run time) is checked by
``hw check`` as a CAN drive is: armed through ``arm`` and ``health``, its frames, its drum's
way and its load cell's zero; one whose drive refuses to arm fails with its own words."""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any

import pytest

from agents.backends import HARDWARE, abilities, backends_with
from agents.hardware import Health
from co3mandr.bench.harness import BenchHardware
from co3mandr.bringup.hw import check
from schemas.backends import Abilities
from schemas.rig import ModuleSpec, Rig


class LabWinch(BenchHardware):
    """A lab's winch: its drive arms on ``arm``."""

    name = "lab-winch"
    ABILITIES = Abilities(drive="")

    def __init__(self, rig: Rig, spec: ModuleSpec, bridge: Any,
                 options: Mapping[str, Any]) -> None:
        super().__init__(rig, spec.id, "slack")


class RefusingWinch(LabWinch):
    """A lab's winch whose drive will not arm: its safety chain is open."""

    def health(self) -> Health:
        return Health(False, "safety chain open (the e-stop loop)", self.name)


@pytest.fixture
def lab_backends() -> Iterator[None]:
    HARDWARE.register("lab-winch", LabWinch)
    HARDWARE.register("refusing-winch", RefusingWinch, about=Abilities())
    yield
    HARDWARE.unregister("lab-winch")
    HARDWARE.unregister("refusing-winch")


def test_a_backends_abilities_are_on_its_entry(lab_backends: None) -> None:
    assert abilities("sim").sim_clock and abilities("sim").shared_bus
    emulated = abilities("mit-can-emulated")
    assert emulated.sim_clock and emulated.emulated and emulated.drive == "mit"
    assert emulated.interface == "co3mandr-udp" and abilities("mit-can").interface == "socketcan"
    assert not abilities("odrive-can").sim_clock
    assert abilities("lab-winch") == LabWinch.ABILITIES  # from its class
    assert "lab-winch" not in backends_with(sim_clock=True)
    assert set(backends_with(sim_clock=True)) >= {"sim", "mit-can-emulated",
                                                  "odrive-can-emulated"}
    with pytest.raises(ValueError, match="unknown hardware backend"):
        abilities("no-such-winch")


def test_hw_check_brings_up_a_labs_own_backend(lab_backends: None, paper_rig: Rig) -> None:
    rows = {r.name: r for r in check(paper_rig, "left-up", {}, "slack", hardware="lab-winch")}
    assert rows["drive arms"].ok and rows["drive arms"].seen == "lab-winch"
    assert rows["sensor frames"].ok, rows["sensor frames"]
    assert rows["drum turns the rig file's way"].ok, rows["drum turns the rig file's way"]
    assert rows["load cell at zero (cable slack)"].ok
    assert "drive stops within 50 ms without commands" not in rows  # an MIT drive's check


def test_hw_check_says_why_a_labs_drive_did_not_arm(lab_backends: None,
                                                     paper_rig: Rig) -> None:
    rows = check(paper_rig, "left-up", {}, "slack", hardware="refusing-winch")
    assert [(r.name, r.ok) for r in rows] == [("drive arms", False)]
    assert rows[0].seen == "safety chain open (the e-stop loop)"


def test_hw_check_refuses_the_sims_winch(paper_rig: Rig) -> None:
    with pytest.raises(ValueError, match="the sim's winch"):
        check(paper_rig, "left-up", {}, "slack", hardware="sim")
