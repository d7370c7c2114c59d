"""A base carried by a crew by hand (issue 31): the IMU's stillness, the crew vehicle's
odometry, and a relocation by the sim's crew in the harness."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from agents.crew import MOVED_TILT, STILL_FOR, CrewVehicle, Stillness
from agents.vehicle import VEHICLES
from co3mandr.bench.harness import Harness
from coordinator.moves import Phase
from schemas.messages import CoordinatorMode
from schemas.rig import Mobility, Rig
from sim.bases import CREW_SET_DOWN


def test_stillness_tells_a_carried_base_from_a_standing_one() -> None:
    """A standing base's IMU noise (0.03 deg a sample) never reads as moving; a base carried
    by hand (tipping by degrees) moves from its first such sample, and stands still again
    2 s after its last; set down on new ground (its tilt 2 deg off) it stays still."""
    rng = np.random.default_rng(1)
    s, dt = Stillness(), 0.001
    t = 0.0
    for _ in range(3000):  # 3 s standing
        t += dt
        assert not s.update(tuple(rng.normal(0.0, math.radians(0.03), 2)), t)
    moved = [s.update(tuple(rng.normal(0.0, math.radians(3.0), 2)), t := t + dt)
             for _ in range(2000)]  # 2 s carried
    assert all(moved[50:])
    ground = math.radians(2.0)
    after = []
    for _ in range(4000):  # set down on new ground, 4 s
        t += dt
        after.append(s.update((ground + rng.normal(0.0, math.radians(0.03)), 0.0), t))
    still_at = after.index(False) * dt
    assert STILL_FOR <= still_at <= STILL_FOR + 1.0 and not any(after[round(still_at / dt):])
    assert 10.0 * math.radians(0.03) < MOVED_TILT


def _crewed(paper_rig: Rig, module: str, site: tuple[float, float, float]) -> Rig:
    base = paper_rig.module(module).base_position
    return dataclasses.replace(
        paper_rig, modules=tuple(
            dataclasses.replace(m, mobility=Mobility(0.2, 0.2, (base, site), "crew"))
            if m.id == module else m for m in paper_rig.modules))


def test_the_crew_vehicle_counts_where_the_crew_set_the_base_down(paper_rig: Rig) -> None:
    """Its odometry is the rig file's base until it is carried on an order, moving while its
    IMU says so, then the order's site once still; a stop mid-way tells the crew to set it
    down where they are, and its odometry stays where it was set down last."""
    site = (-3.0, 0.0, 0.0)
    rig = _crewed(paper_rig, "left-up", site)
    crew = VEHICLES.get("crew")(rig, rig.module("left-up"), None)
    assert isinstance(crew, CrewVehicle)
    home = rig.module("left-up").base_position
    crew.sense(False)
    assert crew.odometry().position == pytest.approx(home) and not crew.odometry().moving
    crew.drive(site, 0.1)
    crew.sense(False)  # told, not yet lifted
    assert crew.odometry().position == pytest.approx(home)
    crew.sense(True)
    assert crew.odometry().moving and crew.odometry().position == pytest.approx(home)
    crew.sense(False)
    o = crew.odometry()
    assert o.position == pytest.approx(site) and o.heading == 0.1 and not o.moving
    crew.drive(home, 0.0)
    crew.sense(True)
    crew.stop()
    crew.sense(False)
    assert crew.odometry().position == pytest.approx(site)  # set down where nobody knows
    assert crew.odometry().seq > o.seq


def test_a_crew_relocates_a_module_by_hand_and_the_payload_is_held(paper_rig: Rig) -> None:
    """``relocate`` of the paper rig's left-up, whose base a crew carries 1 m out by hand
    (the sim's crew sets it down up to 2 cm and 1 deg off its mark, its IMU shaking while
    carried): every phase in turn, the new base found from its cable within issue 31's
    10 mm and 0.5 deg, the payload within its 5 mm all along, the carried cable taut and
    within twice its floor."""
    module, site = "left-up", (-3.0, 0.0, 0.0)
    rig = _crewed(paper_rig, module, site)
    spec = rig.module(module)
    h = Harness(rig, latency_steps=1, bus_latency_steps=1)
    h.run(8.0)
    reply = h.command("relocate", module=module, to=list(site))
    assert reply.ok, reply.message
    assert "crew" in reply.message and "5 cm" in reply.message
    r = h.coordinator.relocation
    assert r is not None
    held, worst, phases, carried = h.world.position.copy(), 0.0, [], []
    for _ in range(round(40.0 / h.dt)):  # bounded: ramps, the carry, its readings
        h.step()
        worst = max(worst, float(np.linalg.norm(h.world.position - held)))
        if not phases or phases[-1] != r.phase:
            phases.append(r.phase)
        if r.phase is Phase.DRIVE and h.world.mobile[0].moving:
            carried.append(float(h.world.tensions[0]))
        if h.coordinator.relocation is None:
            break
    assert phases == [Phase.RAMP_OUT, Phase.DRIVE, Phase.SETTLE, Phase.RAMP_IN, Phase.DONE]
    truth = h.world.base_poses[0]
    assert 0.0 < math.dist(truth.base, site) <= CREW_SET_DOWN  # set down off its mark
    placed = h.coordinator.placement
    assert math.dist(placed.bases[0], truth.base) <= 0.010
    assert abs(math.remainder(float(placed.headings[0]) - truth.heading, math.tau)) <= \
        math.radians(0.5)
    assert worst <= 0.005, worst
    assert carried and 0.5 * spec.t_min < min(carried) and max(carried) <= 2.0 * spec.t_min
    assert h.coordinator.mode is CoordinatorMode.ACTIVE
