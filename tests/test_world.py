"""The simulated world: statics, slack cables, energy, winch friction and sensors."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.frames import rpy_to_matrix
from schemas.rig import GRAVITY, Rig
from schemas.rigfile import rig_from_dict
from sim.world import World
from tests.support.rigs import rig_data


def hung_world(rig: Rig, modules: tuple[str, ...], position: tuple[float, float, float],
               damping: float = 0.5) -> World:
    """The payload hung at ``position`` on the braked cables of ``modules`` (the others
    slack), cables stiff and damped."""
    data = rig_data()
    data["sim"].update(start_position=list(position), cable_ea=2e6, cable_damping_ratio=damping,
                       ground_z=-10.0, load_cell_noise=0.0, substeps=10)
    world = World(rig_from_dict(data), command_timeout=1e9)
    world.drag, world.angular_drag = 30.0, 3.0  # settle quickly
    for i, module_id in enumerate(world.ids):
        if module_id not in modules:
            world.paid_out[i] += 1.0  # slack
    return world


def test_hung_payload_settles_where_statics_says(paper_rig: Rig) -> None:
    world = hung_world(paper_rig, ("left-up", "right-up"), (0.3, 0.0, 1.0))
    for _ in range(3000):  # 3 s
        world.step(1e-3)
    assert np.linalg.norm(world.velocity) < 1e-3
    units = world.geometry()[0]
    tensions = world.cable_tensions()
    assert tensions[1] == 0.0 and tensions[3] == 0.0  # slack cables exert nothing
    # statics at the settled pose: the two cable tensions that hold m g, from a 2 x 2 solve
    J = units[[0, 2]][:, [0, 2]].T
    statics = np.linalg.solve(J, [0.0, 27.2 * GRAVITY])
    np.testing.assert_allclose(tensions[[0, 2]], statics, rtol=0.01)
    assert world.position[1] == 0.0  # the planar constraint


def test_slack_cables_exert_nothing(paper_rig: Rig) -> None:
    world = hung_world(paper_rig, (), (0.0, 0.0, 1.0))
    world.drag = 0.0
    world.step(0.01)
    assert np.all(world.cable_tensions() == 0.0)
    assert world.accel[2] == pytest.approx(-GRAVITY, rel=1e-6)  # free fall


def test_energy_does_not_grow_without_input(paper_rig: Rig) -> None:
    world = hung_world(paper_rig, ("left-up", "right-up", "left-low", "right-low"),
                       (0.0, 0.0, 1.0), damping=0.0)
    world.drag = world.angular_drag = 0.0
    world.velocity = np.array([0.3, 0.0, 0.2])  # a push, then nothing
    world.omega = np.array([0.0, 0.5, 0.0])
    energies = []
    for _ in range(2000):
        world.step(1e-3)
        energies.append(world.energy())
    start = energies[0]
    assert max(energies) <= start * (1 + 1e-3) + 0.05


def test_braked_drum_holds_and_unbraked_one_pays_out(paper_rig: Rig) -> None:
    world = World(paper_rig)
    i = world.index("left-up")
    # a loaded cable on an unpowered, unbraked drum pays out against friction
    world.paid_out[i] -= 0.01  # 10 mm of stretch: a taut cable
    world.command("left-up", 0.0, brake=False)
    before = world.paid_out[i]
    for _ in range(20):
        world.step(1e-3)
    assert world.paid_out[i] > before
    world.command("left-up", 0.0, brake=True)
    held = world.paid_out[i]
    for _ in range(20):
        world.step(1e-3)
    assert world.paid_out[i] == held


def test_stiction_holds_below_the_coulomb_force(paper_rig: Rig) -> None:
    world = World(paper_rig)
    i = world.index("right-up")
    world.command_timeout = 1e9
    world.command("right-up", 0.0)
    # tension of ~5 N against a 10 N Coulomb friction: the drum does not move
    world.paid_out[i] = world.geometry()[2][i] - 5.0 / (world.ea[i] / world.paid_out[i])
    start = world.paid_out[i]
    for _ in range(50):
        world.step(1e-3)
    assert 4.0 < world.tensions[i] < 6.0
    assert abs(world.paid_out[i] - start) < 1e-4


def test_sensors_are_quantised_and_point_along_the_cable(paper_rig: Rig) -> None:
    world = World(paper_rig)
    reading = world.read("left-up")
    step = 2 * np.pi / 2**paper_rig.sim.encoder_bits
    assert reading.yaw / step == pytest.approx(round(reading.yaw / step), abs=1e-9)
    d = np.array([np.cos(reading.pitch) * np.cos(reading.yaw),
                  np.cos(reading.pitch) * np.sin(reading.yaw), np.sin(reading.pitch)])
    u = world.geometry()[0][0]
    np.testing.assert_allclose(-d, u, atol=2 * step)
    radius = paper_rig.module("left-up").drive.drum_radius
    assert reading.drum_angle * radius == pytest.approx(world.paid_out[0], abs=1e-4)


def test_drive_watchdog_brakes_a_silent_module(paper_rig: Rig) -> None:
    world = World(paper_rig)
    world.command("left-up", 2.0)
    assert not world.brake[0]
    for _ in range(int(paper_rig.safety.safe_after / 1e-3) + 10):
        world.step(1e-3)
    assert world.brake[0]


def test_rotation_stays_orthonormal(paper_rig: Rig) -> None:
    world = hung_world(paper_rig, ("left-up", "right-up", "left-low", "right-low"),
                       (0.0, 0.0, 1.0))
    world.rotation = rpy_to_matrix([0.0, 0.2, 0.0])
    for _ in range(500):
        world.step(1e-3)
    np.testing.assert_allclose(world.rotation @ world.rotation.T, np.eye(3), atol=1e-9)


def test_injected_faults_cut_cable_and_frozen_sensors(paper_rig: Rig) -> None:
    world = hung_world(paper_rig, ("left-up", "right-up"), (0.0, 0.0, 1.0))
    world.step(1e-3)
    assert world.cable_tensions()[0] > 0.0
    world.cut_cable("left-up")
    assert world.cable_tensions()[0] == 0.0  # a cut cable carries nothing
    world.freeze_sensors("right-up")
    frozen = world.read("right-up")
    for _ in range(50):
        world.step(1e-3)
    assert world.read("right-up") == frozen  # the readings stop changing...
    world.freeze_sensors("right-up", frozen=False)
    assert world.read("right-up") != frozen  # ...until the fault clears


def test_a_resting_payload_stands_level_and_does_not_spin_under_its_cables(
        spatial_rig: Rig) -> None:
    """On the floor the payload stands on a footprint: a moment under its weight times its
    half-width tips it by no more than the floor gives, and friction holds its turn about the
    vertical (a point on the floor spun half a metre of cable in 5 s)."""
    world = World(spatial_rig, command_timeout=1e9)
    assert world.position[2] == pytest.approx(spatial_rig.sim.ground_z)
    world.set_external_wrench(np.array([0.0, 0.0, 0.0, 30.0, -20.0, 25.0]))  # N m
    for _ in range(3000):
        world.step(1e-3)
    up = world.rotation[:, 2]
    assert np.degrees(np.arccos(min(1.0, up[2]))) < 0.5
    assert abs(world.omega[2]) < 2e-3  # friction's slip band lets it creep, no more
    assert abs(np.arctan2(world.rotation[1, 0], world.rotation[0, 0])) < 5e-3  # free: 11 rad
    # a moment beyond what the footprint holds tips it
    world.set_external_wrench(np.array([0.0, 0.0, 0.0, 5.0 * world.mass * GRAVITY, 0.0, 0.0]))
    for _ in range(200):
        world.step(1e-3)
    assert abs(world.omega[0]) > 0.1


def test_the_float_and_array_steps_are_the_same_physics() -> None:
    """From VECTOR_FROM cables a world step runs over arrays: the same physics as the float
    step, term for term. Two worlds of the 32-module bridge rig, one forced to the float
    step, driven alike (motors pulling, one cable slack, two braked by their watchdogs,
    friction stuck and sliding), stay together to rounding."""
    import sim.world as world_module
    from schemas.rigfile import load_rig
    from tests.support.rigs import RIGS

    rig = load_rig(RIGS / "bridge32.toml")
    worlds = [World(rig, seed=3, command_timeout=0.05) for _ in range(2)]
    for w in worlds:
        w.paid_out[5] += 0.5  # slack
        w.set_external_wrench(np.array([30.0, -10.0, 2000.0, 5.0, -8.0, 3.0]))
    steps = [world_module._Step, world_module._ArrayStep]
    for k in range(400):
        for w, step in zip(worlds, steps, strict=True):
            for i, module_id in enumerate(w.ids):
                if i not in (5, 7):  # those two never commanded: their watchdogs brake them
                    w.command(module_id, 2.0 + 4.0 * np.sin(0.01 * k + i), False)
            n = rig.sim.substeps
            step(w).run(1e-3 / n, n)
    a, b = worlds
    assert np.linalg.norm(a.velocity) > 0.01  # it moved
    np.testing.assert_allclose(a.position, b.position, atol=1e-9)
    np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-9)
    np.testing.assert_allclose(a.paid_out, b.paid_out, atol=1e-9)
    np.testing.assert_allclose(a.tensions, b.tensions, atol=1e-6)
    np.testing.assert_allclose(a.speed, b.speed, atol=1e-9)
    assert a.brake[7] and b.brake[7] and not a.brake[6] and not b.brake[6]
    assert a.tensions[5] == b.tensions[5] == 0.0


# ---------------------------------------------------------------- cables that hang (issue 32)


def _hanging_world(cable_mass: float, seconds: float = 1.0) -> World:
    """The paper rig's payload hung on its four braked cables, weighing ``cable_mass``
    per metre in the sim, stepped ``seconds``."""
    data = rig_data()
    data["sim"].update(start_position=[0.1, 0.0, 1.0], cable_ea=2e6, ground_z=-10.0,
                       load_cell_noise=0.0, substeps=4, cable_mass=cable_mass)
    world = World(rig_from_dict(data), command_timeout=1e9)
    world.paid_out *= 0.9999  # taut, about 100 N
    world.drag, world.angular_drag = 30.0, 3.0  # settle quickly
    for _ in range(round(seconds / 1e-3)):
        world.step(1e-3)
    return world


def test_with_no_weight_the_hanging_cables_are_todays_straight_ones() -> None:
    """A cable of a millionth of a gram per metre runs through the catenary's step and its
    Newton tracking; it moves the payload as the straight cable does, to micrometres, and
    once still its load cells read as the straight cable's (moving, they read its static
    tension: the damping is outside the shape)."""
    straight, hanging = _hanging_world(0.0, 3.0), _hanging_world(1e-9, 3.0)
    assert not straight.hangs and hanging.hangs
    np.testing.assert_allclose(hanging.position, straight.position, atol=1e-6)
    np.testing.assert_allclose(hanging.tensions, straight.tensions, rtol=1e-5, atol=1e-3)
    np.testing.assert_allclose(hanging._units, straight._units, atol=1e-8)


def test_a_hanging_cables_readings_are_its_catenarys_ends() -> None:
    """Steel rope (0.25 kg/m) on the paper rig: each load cell reads the pulley-end tension of
    the elastic catenary between its exit point and the payload, each encoder its pulley-end
    tangent (off the chord, toward the sag), and the pulls on the payload with its weight
    balance the payload, once it is still."""
    from schemas import catenary

    world = _hanging_world(0.25, seconds=3.0)
    assert np.linalg.norm(world.velocity) < 1e-2
    units, _, lengths = world.geometry()
    chords = units * lengths[:, None]
    flat, _ = catenary.level(chords)
    h, v = catenary.end_forces(flat, chords[:, 2], world.paid_out, world.weight, world.ea)
    np.testing.assert_allclose(world.cable_tensions(), np.hypot(h, v), rtol=1e-6)
    np.testing.assert_allclose(world._units[:, 2], v / np.hypot(h, v), atol=1e-6)
    assert np.all(world._units[:, 2] > units[:, 2])  # the pulley end points up off the chord
    sags, turns = world.cable_shapes()
    assert np.all((sags > 0.0) & (sags < 0.05)) and np.all(turns > 0.0)
    pulls = catenary.pull_at_attachment(world._units, world.cable_tensions(), world.paid_out,
                                        world.weight)
    assert pulls.sum(axis=0)[2] == pytest.approx(27.2 * GRAVITY, rel=0.01)
