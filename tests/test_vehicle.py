"""A module's mobile base as its agent drives it (issue 31): which of the coordinator's orders it
follows, its velocity from its odometry, and what its motion asks of the drum."""

from __future__ import annotations

import pytest

from agents.controller import TensionController, TensionGains, Winch
from agents.core import AgentCore
from agents.vehicle import Orders, create
from co3mandr.bench.harness import read_frame
from schemas.odometry import BaseDrive, BaseMotion, Odometry
from schemas.rig import Rig
from sim.world import World


def _order(seq: int, epoch: int = 7, go: bool = True) -> BaseDrive:
    return BaseDrive(id="m", epoch=epoch, seq=seq, site=(1.0, 0.0, 0.0), heading=0.0, go=go)


def test_a_base_follows_only_the_live_coordinators_newest_orders() -> None:
    orders = Orders()
    assert orders.take(_order(1), None) == ""  # no coordinator commands
    assert orders.take(_order(1, epoch=3), 7) == "" and "not the live" in orders.refused
    assert orders.take(_order(1, epoch=3, go=False), 7) == "stop"  # a stop is always heeded
    assert orders.take(_order(2), 7) == "drive" and orders.followed == 2
    assert orders.take(_order(2), 7) == ""  # repeated
    assert orders.take(_order(1), 7) == ""  # older
    assert orders.take(_order(3, go=False), 7) == "stop"


def test_an_estop_stops_the_base_and_no_order_drives_it_until_released() -> None:
    orders = Orders()
    assert orders.on_estop(True)
    assert orders.take(_order(1), 7) == "" and "e-stop" in orders.refused
    assert not orders.on_estop(False)
    assert orders.take(_order(2), 7) == "drive"


def test_a_bases_velocity_comes_from_its_odometry() -> None:
    motion = BaseMotion()
    first = Odometry("m", (0.0, 0.0, 0.0), 0.0, True)
    assert motion.update(first, 0.0) == (0.0, 0.0, 0.0)
    assert motion.update(Odometry("m", (0.02, 0.01, 0.0), 0.0, True), 0.1) == \
        pytest.approx((0.2, 0.1, 0.0))
    assert motion.update(Odometry("m", (0.02, 0.01, 0.0), 0.0, False), 0.2) == (0.0, 0.0, 0.0)


def test_a_moving_base_asks_its_drum_for_the_cable_speed_along_the_cable(paper_rig: Rig
                                                                         ) -> None:
    """left-up's base driving away from the payload pays its cable out by the base's speed
    along the cable; the drum's feed-forward then pushes through its friction that way."""
    world = World(paper_rig)
    core = AgentCore(paper_rig, paper_rig.module("left-up"))
    frame = read_frame(world, "left-up")
    assert core.base_cable_speed(frame) == 0.0
    core.on_base_motion((-0.3, 0.0, 0.0), paper_rig.module("left-up").heading)
    u = world.anchors[0] - (world.position + world.attachments[0])
    u /= float((u @ u) ** 0.5)
    assert core.base_cable_speed(frame) == pytest.approx(-0.3 * float(u[0]), abs=0.01)
    assert core.base_cable_speed(frame) > 0.0  # away from the payload: paying out
    controller = TensionController(TensionGains(0.3, 20.0, 0.0, 100.0), 20.0, 20.0,
                                   Winch(coulomb=10.0, viscous=2.0))
    assert controller.carried(0.2) == pytest.approx(-10.4)  # paying out: less than it holds
    assert controller.carried(-0.2) == pytest.approx(10.4)
    assert controller.carried(0.0) == 0.0


def test_a_module_without_a_mobile_base_has_no_vehicle(paper_rig: Rig) -> None:
    assert create(paper_rig, paper_rig.module("left-up"), None) is None  # type: ignore[arg-type]
