"""Key expressions: every builder parses back to what built it; bad ids are refused."""

from __future__ import annotations

import pytest

from schemas import keys


@pytest.mark.parametrize(("key", "topic", "module", "command"), [
    (keys.module_info("rig1", "left-up"), "module/info", "left-up", None),
    (keys.module_state("rig1", "m_2"), "module/state", "m_2", None),
    (keys.module_setpoint("rig1", "a"), "module/setpoint", "a", None),
    (keys.alive_module("rig1", "a"), "alive/module", "a", None),
    (keys.alive_coordinator("rig1", 1765670400123), "alive/coordinator", None, None),
    (keys.payload_state("rig1"), "payload/state", None, None),
    (keys.coordinator_status("rig1"), "coordinator/status", None, None),
    (keys.coordinator_cmd("rig1", "move"), "coordinator/cmd", None, "move"),
    (keys.estop("rig1"), "estop", None, None),
    (keys.sim_sensors("rig1", "a"), "sim/module/sensors", "a", None),
    (keys.sim_command("rig1", "a"), "sim/module/command", "a", None),
    (keys.sim_pose("rig1"), "sim/payload/pose", None, None),
    (keys.sim_disturbance("rig1"), "sim/disturbance", None, None),
    (keys.computer_states("rig1", "pc1"), "computer/states", None, None),
    (keys.computer_setpoints("rig1", "pc1"), "computer/setpoints", None, None),
])
def test_builders_parse_back(key: str, topic: str, module: str | None,
                             command: str | None) -> None:
    assert key.startswith("co3mandr/rig1/")
    parsed = keys.parse(key)
    assert (parsed.rig, parsed.topic, parsed.module, parsed.command) == ("rig1", topic, module,
                                                                         command)


def test_a_computer_key_carries_its_computer() -> None:
    assert keys.parse(keys.computer_states("r", "w1")).computer == "w1"
    assert keys.computer_setpoints("r", "w1") == "co3mandr/r/computer/w1/setpoints"
    assert keys.computer_states("r") == "co3mandr/r/computer/*/states"
    with pytest.raises(ValueError, match="must match"):
        keys.parse("co3mandr/r/computer/W 1/states")


def test_design_md_spelling() -> None:
    assert keys.module_info("r", "id") == "co3mandr/r/module/id/info"
    assert keys.module_state("r", "id") == "co3mandr/r/module/id/state"
    assert keys.module_setpoint("r", "id") == "co3mandr/r/module/id/setpoint"
    assert keys.alive_module("r", "id") == "co3mandr/r/alive/module/id"
    assert keys.alive_coordinator("r", 42) == "co3mandr/r/alive/coordinator/42"
    assert keys.alive_coordinator("r") == "co3mandr/r/alive/coordinator/*"
    assert keys.parse(keys.alive_coordinator("r", 42)).epoch == 42
    assert keys.payload_state("r") == "co3mandr/r/payload/state"
    assert keys.coordinator_status("r") == "co3mandr/r/coordinator/status"
    assert keys.coordinator_cmd("r") == "co3mandr/r/coordinator/cmd/**"
    assert keys.estop("r") == "co3mandr/r/estop"
    assert keys.rig_all("r") == "co3mandr/r/**"
    assert keys.module_state("r") == "co3mandr/r/module/*/state"


@pytest.mark.parametrize("bad", ["Left", "a/b", "", "a b", "*x"])
def test_builders_refuse_bad_ids(bad: str) -> None:
    with pytest.raises(ValueError, match="must match"):
        keys.module_setpoint("rig", bad)
    with pytest.raises(ValueError, match="must match"):
        keys.estop(bad)


@pytest.mark.parametrize("bad", [
    "co3mandr", "other/rig/estop", "co3mandr/rig/module/a/velocity", "co3mandr/rig/nothing",
    "co3mandr/rig/module/A/state", "co3mandr/Rig/estop", "co3mandr/rig/estop/extra",
])
def test_parse_refuses_foreign_keys(bad: str) -> None:
    with pytest.raises(ValueError, match="key"):
        keys.parse(bad)
