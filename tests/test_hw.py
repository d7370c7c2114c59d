"""The bring-up tools (``co3mandr hw``) against an emulated stack: the spatial rig's eight
modules as emulated drives and sensor nodes on one ``co3mandr-udp`` bus, each with one fault
planted (``co3mandr sim --plant``) or none; ``hw scan`` names every node and fault, ``hw check``
passes the healthy modules and fails each planted fault with the rig-file line to change, and
``hw monitor`` decodes the traffic of a launched rig's bus with its load."""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Iterator

import can
import pytest

from co3mandr.bringup.hw import Check, check, describe, monitor, scan
from co3mandr.rig.launch import child_env
from schemas.can.budget import frame_bits
from schemas.rigfile import load_rig
from tests.support.rigs import RIGS
from tests.support.running import emulated_bench

pytestmark = pytest.mark.integration

SPATIAL = RIGS / "spatial-box8.toml"
STACK = {  # module -> (protocol, plants)
    "ne-high": ("mit", ["slack-cable"]),
    "ne-low": ("mit", ["slack-cable", "reversed-motor"]),
    "nw-high": ("odrive", ["watchdog-off"]),
    "nw-low": ("mit", ["load-cell-sign"]),
    "sw-high": ("mit", ["slack-cable", "watchdog-off"]),
    "sw-low": ("odrive", ["drive-error"]),
    "se-high": ("mit", ["drive-error"]),
    "se-low": ("mit", []),
}
HARDWARE = {"mit": "mit-can-emulated", "odrive": "odrive-can-emulated"}


@pytest.fixture(scope="module")
def bench(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """The emulated stack's bus (its channel), its sim stopped after the tests."""
    log = tmp_path_factory.mktemp("bench") / "sim.log"
    with emulated_bench(SPATIAL, STACK, log) as channel:
        yield channel


def _check(channel: str, module: str, cable: str = "slack") -> dict[str, Check]:
    rows = check(load_rig(SPATIAL), module, {"channel": channel}, cable,
                 hardware=HARDWARE[STACK[module][0]])
    return {r.name: r for r in rows}


def test_scan_names_every_node_and_fault(bench: str) -> None:
    bus = can.Bus(interface="co3mandr-udp", channel=bench)
    try:
        nodes = {(n.protocol, n.node_id): n for n in scan(bus)}
    finally:
        bus.shutdown()
    ids = list(STACK)
    for place, (module, (protocol, _)) in enumerate(STACK.items()):
        assert (protocol, place + 1) in nodes, (module, sorted(nodes))
        assert ("sensor node", 32 + place) in nodes, sorted(nodes)
    assert nodes[("odrive", ids.index("nw-high") + 1)].watchdog == "off"
    assert nodes[("odrive", ids.index("sw-low") + 1)].errors == ["DRV_FAULT"]
    assert nodes[("odrive", ids.index("sw-low") + 1)].firmware == "0.6.10"
    assert nodes[("mit", ids.index("se-high") + 1)].errors == ["over current"]
    healthy = nodes[("mit", ids.index("ne-high") + 1)]
    assert healthy.errors == [] and "AK" in healthy.firmware


def test_scan_from_the_command_line(bench: str) -> None:
    out = subprocess.run([sys.executable, "-m", "co3mandr", "hw", "scan", "--interface",
                          "co3mandr-udp", "--channel", bench], capture_output=True, text=True,
                         timeout=60, env=child_env())
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0].split() == ["node", "protocol", "firmware", "state", "errors", "watchdog"]
    assert sum("sensor node" in line for line in lines) == 8
    assert any(line.startswith("3 ") and "odrive" in line and line.endswith("off")
               for line in lines), out.stdout


def test_check_passes_a_healthy_module(bench: str) -> None:
    rows = _check(bench, "ne-high")
    assert all(r.ok for r in rows.values()), rows
    assert set(rows) >= {"drive arms", "sensor frames", "drum turns the rig file's way",
                         "load cell at zero (cable slack)",
                         "drive stops within 50 ms without commands"}
    tied = _check(bench, "se-low", "tied")
    assert tied["load cell reads the pull"].ok, tied


def test_check_finds_a_reversed_motor_and_says_what_to_change(bench: str) -> None:
    row = _check(bench, "ne-low")["drum turns the rig file's way"]
    line = next(i for i, text in enumerate(SPATIAL.read_text().splitlines(), 1)
                if 'id = "ne-low"' in text)
    assert row.ok is False and f"line {line} (module ne-low)" in row.fix
    assert "motor_direction = -1" in row.fix


def test_check_finds_a_load_cell_of_the_wrong_sign(bench: str) -> None:
    row = _check(bench, "nw-low", "tied")["load cell reads the pull"]
    assert row.ok is False and "tension_scale = -1" in row.fix, row


def test_check_finds_a_watchdog_that_is_off(bench: str) -> None:
    odrive = _check(bench, "nw-high")["drive arms"]
    assert odrive.ok is False and "watchdog is off" in odrive.seen
    assert "enable_watchdog" in odrive.fix
    mit = _check(bench, "sw-high")["drive stops within 50 ms without commands"]
    assert mit.ok is False and "timeout" in mit.fix, mit


def test_check_finds_a_drive_in_error(bench: str) -> None:
    odrive = _check(bench, "sw-low")["drive arms"]
    assert odrive.ok is False and "DRV_FAULT" in odrive.seen
    mit = _check(bench, "se-high")["sensor frames"]
    assert mit.ok is False and "over current" in mit.seen, mit


def test_check_from_the_command_line_exits_1_on_a_fail(bench: str) -> None:
    out = subprocess.run([sys.executable, "-m", "co3mandr", "hw", "check", "--rig",
                          str(SPATIAL), "--module", "ne-low", "--hardware", "mit-can-emulated",
                          "--hardware-option", f"channel={bench}"], capture_output=True,
                         text=True, timeout=60, env=child_env())
    assert out.returncode == 1, out.stdout + out.stderr
    fails = [line for line in out.stdout.splitlines() if line.startswith("FAIL")]
    assert len(fails) == 1 and "motor_direction = -1" in fails[0], out.stdout


def test_monitor_decodes_the_stack_with_its_load(bench: str) -> None:
    bus = can.Bus(interface="co3mandr-udp", channel=bench)
    shown: list[str] = []
    try:
        traffic = monitor(bus, 1.5, 1_000_000, lambda t: shown.append(str(t.load(1_000_000))),
                          describe_frame=lambda m: describe(m, "mit"))
    finally:
        bus.shutdown()
    samples = [i for i, text in traffic.last.items() if "Sample" in text]
    assert len(samples) == 8, traffic.last  # every sensor node's Sample, decoded
    # each world step, every node's Drum and Sample; every tenth its Imu, every hundredth its
    # Status (no drive is commanded: the drives are silent but for heartbeats): the bits it
    # counted, per step, are the budget's (the world's pace is this machine's)
    steps = traffic.counts[samples[0]]
    per_step = traffic.bits / steps
    assert per_step == pytest.approx(8 * frame_bits(8) * (2 + 0.1 + 0.01), rel=0.05)
    assert traffic.load(1_000_000) == pytest.approx(
        traffic.bits / (time.monotonic() - traffic.start) / 1e6, rel=0.05)
    assert len(shown) >= 1
