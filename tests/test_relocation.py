"""A relocation's check before anything moves (issue 31): the others hold the payload with
margin all along the moving base's path, or it is refused at the first point they cannot,
naming the cable that runs out there."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from co3mandr.bench.harness import Harness
from coordinator.base_estimate import BaseEstimate, Pointing, estimate_base
from coordinator.calibration import DIRECTION_SIGMA, LENGTH_SIGMA
from coordinator.moves import ARRIVAL_SLACK, SETTLE_LIMIT, SETTLE_TIME, Phase
from coordinator.relocation import PATH_STEP, RELOCATION, RelocationCheck
from schemas.frames import base_rotation, exit_point, rpy_to_matrix
from schemas.messages import CoordinatorMode
from schemas.rig import Mobility, Rig


def _check(rig: Rig, module_id: str, to_x: float, margin: float):  # type: ignore[no-untyped-def]
    spec = rig.module(module_id)
    base = np.asarray(spec.base_position)
    return RelocationCheck(rig).check(
        module_id, rig.anchors(), rig.control.hold_position, rpy_to_matrix(rig.control.hold_rpy),
        [base, (to_x, base[1], base[2])], spec.heading, spec.heading, margin)


def test_the_others_carry_a_module_moving_outward_with_margin(paper_rig: Rig) -> None:
    found = _check(paper_rig, "left-up", -5.0, 50.0)
    assert found.ok and found.reason == ""
    assert found.headroom > 100.0  # three cables of 400 N hold 267 N with room


def test_the_check_refuses_at_its_boundary_and_names_the_cable(paper_rig: Rig) -> None:
    """left-up's base driven inward, toward the payload, with 100 N of margin: its cable
    pulls the payload ever more sideways, and left-low must pull against it; the check
    refuses at the first point where left-low has no 100 N left below its ceiling. A path
    that stops a step short of it passes."""
    refused = _check(paper_rig, "left-up", 1.0, 100.0)
    assert not refused.ok and refused.cable == "left-low"
    assert refused.where is not None
    x = refused.where[0]
    assert -2.0 < x < 1.0
    assert "left-low" in refused.reason and "100 N" in refused.reason
    assert _check(paper_rig, "left-up", x - PATH_STEP, 100.0).ok
    assert not _check(paper_rig, "left-up", x, 100.0).ok
    assert _check(paper_rig, "left-up", 1.0, 50.0).ok  # with less margin the way is clear


def test_a_margin_that_leaves_no_range_or_no_other_module_is_refused(paper_rig: Rig) -> None:
    assert "no tension range" in _check(paper_rig, "left-up", -3.0, 200.0).reason
    spec = paper_rig.module("left-up")
    alone = RelocationCheck(paper_rig).check(
        "left-up", paper_rig.anchors(), paper_rig.control.hold_position, np.eye(3),
        [spec.base_position], spec.heading, spec.heading, 10.0, members=["left-up"])
    assert not alone.ok and "no other module" in alone.reason
    with pytest.raises(KeyError):
        _check(paper_rig, "nobody", 0.0, 10.0)


def _pointings(rig: Rig, module_id: str, base: np.ndarray, heading: float,
               tilt: tuple[float, float], poses: list[np.ndarray], seed: int = 3
               ) -> list[Pointing]:
    """What the moved module reads at each payload pose, with its sensors' noise."""
    rng = np.random.default_rng(seed)
    spec = rig.module(module_id)
    attachment = rig.attachments_from_com()[rig.module_ids.index(module_id)]
    rotation = base_rotation(heading, tilt)
    anchor = exit_point(base, rotation, spec.exit)
    out = []
    for p in poses:
        d = anchor - (p + attachment)
        u = rotation.T @ (d / np.linalg.norm(d)) + rng.normal(0.0, DIRECTION_SIGMA, 3)
        out.append(Pointing(tuple(p + attachment), tuple(u / np.linalg.norm(u)),
                            float(np.linalg.norm(d)) + rng.normal(0.0, LENGTH_SIGMA)))
    return out


def test_a_moved_base_is_found_from_its_cable_and_its_odometry(paper_rig: Rig) -> None:
    """left-up's base driven 1 m out, its odometry 5 % off in distance and 0.86 deg in
    heading. On a spatial rig, from five still poses of the payload on a half circle of
    0.5 m (12-bit encoders: the heading is told by how the cable turns between poses, so the
    poses must be far apart) the base is found within 10 mm and 0.5 deg (issue 31's bounds),
    inside its 3-sigma bound; from one pose the heading is not observable by the cable, and
    the bound says so. On the planar paper rig one pose is enough: its cable lies in the
    rig's plane, so its direction across the plane is its heading's."""
    truth, heading, tilt = np.array([-3.0, 0.0, 0.0]), 0.01, (0.002, -0.001)
    hold = np.asarray(paper_rig.control.hold_position)
    poses = [hold + 0.5 * np.array([np.cos(a), 0.0, np.sin(a)])
             for a in np.linspace(0.0, np.pi, 5)]
    prior = truth + np.array([0.05, 0.0, 0.0])
    prior_heading = heading + np.radians(0.86)
    spatial = dataclasses.replace(paper_rig, dof=(0, 1, 2))

    def found(rig: Rig, at: list[np.ndarray]) -> BaseEstimate:
        return estimate_base(rig, "left-up", tilt, prior, prior_heading, 0.05,
                             np.radians(1.0), _pointings(rig, "left-up", truth, heading,
                                                         tilt, at))

    for estimate in (found(spatial, poses), found(paper_rig, poses[:1])):
        error = float(np.linalg.norm(np.subtract(estimate.base, truth)))
        assert error <= 0.010 and abs(estimate.heading - heading) <= np.radians(0.5)
        assert error <= estimate.base_3sigma
        assert abs(estimate.heading - heading) <= estimate.heading_3sigma
    assert found(paper_rig, poses[:1]).tight(0.010, np.radians(0.5))
    assert not found(spatial, poses[:1]).tight(0.010, np.radians(0.5))


def test_a_relocation_in_the_harness_holds_the_payload(paper_rig: Rig) -> None:
    """The paper rig's left-up module on a mobile base, its odometry up to 5 % off: its share
    ramped out to its floor, its base driven 1 m outward while the other three hold the
    payload (its cable taut at its floor, out of the pose estimate, its pull in the balance),
    its new base estimated from its cable and odometry, its share ramped back in. The payload
    stays within 5 mm of where it was held all along (issue 31's bound), the moving cable
    neither slack nor past twice its floor, and the new base within 10 mm of the truth."""
    module = "left-up"
    spec = paper_rig.module(module)
    base = spec.base_position
    site = (base[0] - 1.0, base[1], base[2])
    rig = dataclasses.replace(
        paper_rig, modules=tuple(
            dataclasses.replace(m, mobility=Mobility(0.3, 0.2, (base, site)))
            if m.id == module else m for m in paper_rig.modules),
        sim=dataclasses.replace(paper_rig.sim, odometry_error=0.05, odometry_drift=0.005))
    h = Harness(rig, latency_steps=1, bus_latency_steps=1)
    h.run(8.0)  # lifted and held
    core, world = h.coordinator, h.world
    held = world.position.copy()
    worst, driving = [0.0], []

    def follow(h: Harness) -> None:  # the coordinator's geometry follows the odometry
        odometry = world.odometry(module)
        if odometry.moving:
            core.placement.set_base(module, np.asarray(odometry.position), odometry.heading)
            driving.append(float(world.tensions[0]))
        worst[0] = max(worst[0], float(np.linalg.norm(world.position - held)))

    h.before_step.append(follow)
    core.membership.begin_move(module, h.t)
    h.run(rig.safety.ramp_in + 0.1)
    assert core.membership.moved(module, h.t)
    h.run(world.drive_base(module, site, spec.heading) + 0.2)
    odometry = world.odometry(module)
    assert not odometry.moving
    readings = []
    attachment = rig.attachments_from_com()[0]
    for _ in range(round(SETTLE_TIME / h.dt)):  # its readings at the held pose
        h.step()
        state = core.membership.members[module].state
        assert state is not None
        e = core.estimator
        readings.append((state.u, state.length, e.position + e.rotation @ attachment))
    u = np.mean([r[0] for r in readings], axis=0)
    pointing = Pointing(tuple(np.mean([r[2] for r in readings], axis=0)),
                        tuple(u / np.linalg.norm(u)), float(np.mean([r[1] for r in readings])))
    found = estimate_base(rig, module, state.tilt, odometry.position, odometry.heading, 0.05,
                          np.radians(1.0), [pointing])
    truth = world.base_poses[0]
    assert float(np.linalg.norm(np.subtract(found.base, truth.base))) <= 0.010
    core.placement.set_base(module, np.asarray(found.base), found.heading)
    core.membership.end_move(module, h.t)
    h.run(rig.safety.ramp_in + 1.0)
    assert worst[0] <= 0.005, worst[0]
    assert driving and 0.5 * spec.t_min < min(driving) and max(driving) <= 2.0 * spec.t_min
    assert core.mode is CoordinatorMode.ACTIVE and module in core.membership.active
    assert world.tensions[0] > 2.0 * spec.t_min  # carrying its share again


def _mobile(paper_rig: Rig, module: str, site: tuple[float, float, float]) -> Rig:
    base = paper_rig.module(module).base_position
    return dataclasses.replace(
        paper_rig, modules=tuple(
            dataclasses.replace(m, mobility=Mobility(0.3, 0.2, (base, site)))
            if m.id == module else m for m in paper_rig.modules),
        sim=dataclasses.replace(paper_rig.sim, odometry_error=0.05, odometry_drift=0.005))


def test_the_relocate_command_moves_a_base_and_holds_the_payload(paper_rig: Rig) -> None:
    """``relocate`` in the harness: checked, then its share ramped out, its base driven,
    found and ramped back in, phase by phase, the payload within 5 mm all along."""
    module = "left-up"
    site = (-3.0, 0.0, 0.0)
    rig = _mobile(paper_rig, module, site)
    h = Harness(rig, latency_steps=1, bus_latency_steps=1)
    h.run(8.0)
    held, worst, phases = h.world.position.copy(), 0.0, []
    assert "no mobile base" in h.command("relocate", module="left-low", to=list(site)).message
    assert "one of module left-up's sites" in h.command(
        "relocate", module=module, to=[-2.5, 0.0, 0.0]).message
    refused = h.command("relocate", module=module, to=list(site), margin=140.0)
    assert not refused.ok and "refused" in refused.message
    reply = h.command("relocate", module=module, to=list(site))
    assert reply.ok, reply.message
    assert "under way" in h.command("relocate", module=module, to=list(site)).message
    for _ in range(round((reply.data["duration_s"] + 8.0) / h.dt)):  # bounded
        h.step()
        worst = max(worst, float(np.linalg.norm(h.world.position - held)))
        r = h.coordinator.relocation
        phase = r.phase if r is not None else "over"
        if not phases or phases[-1] != phase:
            phases.append(phase)
        if r is None:
            break
    assert phases == ["ramp-out", "drive", "settle", "ramp-in", "over"], phases
    assert worst <= 0.005, worst
    assert h.world.base_poses[0].base == pytest.approx(site)
    assert float(np.linalg.norm(h.coordinator.placement.bases[0] - np.asarray(site))) <= 0.010


def test_a_base_that_does_not_arrive_leaves_its_module_at_its_floor(paper_rig: Rig) -> None:
    """No vehicle answers the drive: after its time and 5 s more the relocation is stuck,
    its module held at its floor, the payload held by the others."""
    module, site = "left-up", (-3.0, 0.0, 0.0)
    h = Harness(_mobile(paper_rig, module, site), latency_steps=1, bus_latency_steps=1)
    h.silent_vehicles.add(module)
    h.run(8.0)
    held = h.world.position.copy()
    reply = h.command("relocate", module=module, to=list(site))
    assert reply.ok, reply.message
    relocation = h.coordinator.relocation
    assert relocation is not None
    h.run(2 * paper_rig.safety.ramp_in + relocation.drive_time + ARRIVAL_SLACK + 0.5)
    assert relocation.phase is Phase.STUCK
    assert h.coordinator.mode is CoordinatorMode.ACTIVE
    floor = paper_rig.module(module).t_min
    assert abs(h.world.tensions[0] - floor) < 0.2 * floor
    assert float(np.linalg.norm(h.world.position - held)) <= 0.005


def test_an_estop_in_each_phase_holds_and_every_edge_of_the_table_is_taken(
        paper_rig: Rig, monkeypatch: pytest.MonkeyPatch) -> None:
    """An e-stop in each phase of a relocation (ramp-out, drive, settle, ramp-in), each
    released 0.5 s later: the rig locks, the base stops where it is and drives on once
    released, the readings at the new site are taken anew, and the relocation ends with the
    module back in and the payload held. A second relocation back, whose vehicle never
    answers, is stuck. Together they take every edge of the relocation's table."""
    module, site = "left-up", (-3.0, 0.0, 0.0)
    rig = _mobile(paper_rig, module, site)
    h = Harness(rig, latency_steps=1, bus_latency_steps=1)
    h.run(8.0)
    held, worst, stopped_at = h.world.position.copy(), 0.0, {}
    reply = h.command("relocate", module=module, to=list(site))
    assert reply.ok, reply.message
    r = h.coordinator.relocation
    assert r is not None
    pending = [Phase.RAMP_OUT, Phase.DRIVE, Phase.SETTLE, Phase.RAMP_IN]
    for _ in range(round(40.0 / h.dt)):  # bounded: the relocation and four holds
        phase = r.phase
        if pending and phase is pending[0] and (phase is not Phase.DRIVE or
                                                h.world.odometry(module).moving):
            pending.pop(0)
            h.coordinator.on_estop(True)
            h.run(0.1)
            assert h.coordinator.mode is CoordinatorMode.SAFE
            if phase is Phase.DRIVE:
                assert r.phase is Phase.HELD and not h.world.odometry(module).moving
                stopped_at[phase] = h.world.base_poses[0].base
            h.run(0.4)
            if phase is Phase.DRIVE:  # stood still while stopped
                assert h.world.base_poses[0].base == pytest.approx(stopped_at[phase])
            h.coordinator.on_estop(False)
        h.step()
        worst = max(worst, float(np.linalg.norm(h.world.position - held)))
        if h.coordinator.relocation is None:
            break
    assert not pending and h.coordinator.relocation is None
    assert h.coordinator.mode is CoordinatorMode.ACTIVE
    assert h.world.base_poses[0].base == pytest.approx(site)
    assert worst <= 0.005, worst  # issue 31's bound, four locks and releases included
    first = list(r.taken)
    h.run(rig.safety.ramp_in + 0.5)
    h.silent_vehicles.add(module)
    back = h.command("relocate", module=module, to=list(paper_rig.module(module).base_position))
    assert back.ok, back.message
    stuck = h.coordinator.relocation
    assert stuck is not None
    h.run(2 * rig.safety.ramp_in + stuck.drive_time + ARRIVAL_SLACK + 0.5)
    assert stuck.phase is Phase.STUCK
    h.silent_vehicles.discard(module)
    monkeypatch.setattr("coordinator.relocation.BASE_BOUND", 0.0)  # never tight
    again = h.command("relocate", module=module,  # a stuck one retried
                      to=list(paper_rig.module(module).base_position))
    assert again.ok, again.message
    loose = h.coordinator.relocation
    assert loose is not None
    for _ in range(round((2 * rig.safety.ramp_in + loose.drive_time + SETTLE_LIMIT + 5.0)
                         / h.dt)):  # bounded: ramp-out, drive and its readings' time
        h.step()
        if loose.over:
            break
    assert loose.phase is Phase.STUCK and loose.found is not None
    assert not loose.found.tight(0.0, 1.0)
    assert h.coordinator.mode is CoordinatorMode.ACTIVE
    assert set(first + stuck.taken + loose.taken) == set(RELOCATION.table)
