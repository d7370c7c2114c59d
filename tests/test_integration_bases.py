"""Mobile bases on the multi-process rig, on the sim's clock (issue 31): a relocation over the
wire by ``co3mandr coordinator relocate --wait`` (the coordinator's order to the module's
agent, its ``sim`` vehicle, the sim's base and its odometry back), one by the sim's crew by
hand (the ``crew`` vehicle: the order read by the sim's crew, the base's motion told by its
module's IMU), a carry's plan by ``co3mandr carry --plan-only`` and a carry made by
``--wait``, and a glide of one module back while it carries (a crew's base refused). Every
wait is bounded; positions are the sim's true pose and bases."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from schemas import keys
from schemas.messages import OperatorCommand, OperatorReply
from tests.support.commands import cli
from tests.support.rigs import PAPER_RIG
from tests.support.running import RunningRig, start_rig, stop_rig

pytestmark = pytest.mark.integration

ALL = ("left-up", "left-low", "right-up", "right-low")
SITE = (-3.0, 0.0, 0.0)
PAPER_BASE = (-2.0, 0.0, 0.0)  # where the paper rig's left modules stand
MOBILE = """[modules.mobile]
speed = "0.3 m/s"
acceleration = "0.2 m/s^2"
sites = [[-3.0, 0.0, 0.0]]
"""
CREW = MOBILE + 'vehicle = "crew"\n'



@pytest.fixture
def rig(tmp_path: Path) -> Iterator[RunningRig]:
    """The paper rig, its left-up module on a mobile base, its left-low on a base its crew
    carries, on the sim's clock."""
    text = PAPER_RIG.read_text(encoding="utf-8")
    head, found, tail = text.partition('attachment = [-0.15, 0.0, 0.15]       # payload frame, m\n')
    assert found, "the paper rig's left-up entry moved"
    low, entry, rest = tail.partition('id = "left-low"')
    before, line, after = rest.partition('attachment = [-0.15, 0.0, 0.15]\n')
    assert entry and line, "the paper rig's left-low entry moved"
    rig_file = tmp_path / "mobile.toml"
    rig_file.write_text(head + found + MOBILE + low + entry + before + line + CREW + after,
                        encoding="utf-8")
    running = start_rig(tmp_path, ALL, rig_file=rig_file, clock="sim")
    try:
        yield running
    finally:
        stop_rig(running)


def _command(rig: RunningRig, name: str, **args: object) -> OperatorReply:
    replies = rig.bus.query(keys.coordinator_cmd(rig.rig.name, name),
                            OperatorCommand(name, dict(args)).encode(), timeout=3.0)
    assert replies, f"no reply to {name}"
    return OperatorReply.decode(replies[0])


def _bases(rig: RunningRig) -> OperatorReply:
    return _command(rig, "bases")


async def test_a_relocation_over_the_wire_holds_the_payload(rig: RunningRig) -> None:
    assert await rig.until(lambda: rig.settled(ALL, 0.02), 90.0), rig.where()
    held = rig.position()
    args = ["--rig", rig.procs.rig_file, "--connect", rig.procs.hub]
    out = cli("coordinator", "relocate", "right-up", "--to", "3", "0", *args, timeout=60)
    assert out.returncode == 2 and "no mobile base" in out.stderr, out.stdout + out.stderr
    out = cli("coordinator", "relocate", "left-up", "--to", "-3", "0", "--wait", *args,
              timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr
    for phase in ("ramp-out", "drive", "settle", "ramp-in", "over"):
        assert f"left-up: {phase}" in out.stdout, out.stdout
    assert "relocated" in out.stdout
    reply = _bases(rig)
    base = reply.data["bases"][reply.data["modules"].split(",").index("left-up")]
    assert math.dist(base, SITE) <= 0.010, base  # its new base found within 10 mm
    assert float(np.linalg.norm(rig.position() - held)) <= 0.005, rig.where()
    out = cli("carry", "--to", "0.5", "0", "1.0", "--plan-only", *args, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "move the payload to (0.50, 0.00, 1.00) m" in out.stdout
    out = cli("carry", "--to", f"{held[0] + 0.1:.3f}", "0", f"{held[2]:.3f}", "--wait", *args,
              timeout=300)  # its steps over the wire, made by the coordinator, followed
    assert out.returncode == 0 and "done: 1 steps" in out.stdout, out.stdout + out.stderr
    held = rig.position()
    out = cli("coordinator", "relocate", "left-low", "--to", "-3", "0", "--wait", *args,
              timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "crew carries its base" in out.stdout and "left-low: settle" in out.stdout
    reply = _bases(rig)
    base = reply.data["bases"][reply.data["modules"].split(",").index("left-low")]
    truth = rig.sim_stats()["bases"][1]
    assert math.dist(truth, SITE) > 0.0 and math.dist(base, truth) <= 0.010, (base, truth)
    assert float(np.linalg.norm(rig.position() - held)) <= 0.005, rig.where()
    home = list(PAPER_BASE)
    crew = _command(rig, "glide", modules=["left-low"], sites=[home], to=list(held))
    assert not crew.ok and "by hand" in crew.message
    glide = _command(rig, "glide", modules=["left-up"], sites=[home], to=list(held))
    assert glide.ok, glide.message
    assert glide.data["glide"] == 1

    def placed() -> bool:
        s = rig.fresh_status()
        return s is not None and s.relocating == "" and \
            math.dist(rig.sim_stats()["bases"][0], home) <= 0.001

    assert await rig.until(placed, 120.0), rig.where()
    reply = _bases(rig)
    assert math.dist(reply.data["bases"][0], home) <= 0.020, reply.data["bases"][0]
    assert float(np.linalg.norm(rig.position() - held)) <= 0.020, rig.where()
