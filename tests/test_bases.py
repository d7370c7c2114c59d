"""Mobile bases in the sim (issue 31's model): a base drives to a site at its limits, its
odometry drifts by its seeded errors, the world's exit point goes with it, and the rig file's
``[modules.mobile]`` table is read with clear errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas.errors import RigError
from schemas.frames import base_rotation, exit_point
from schemas.profiles import trapezoid_time
from schemas.rig import Mobility
from schemas.rigfile import rig_from_dict
from sim.bases import MobileBase
from sim.world import World
from tests.support.rigs import SPATIAL_RIG, rig_data

MOBILE = Mobility(0.5, 0.25, ((3.0, 3.0, 0.0), (3.0, 1.0, 0.0), (1.0, 3.0, 0.0)))


def drive(base: MobileBase, site: tuple[float, float, float], heading: float,
          dt: float = 0.001) -> list[tuple[float, np.ndarray, float]]:
    """Step ``base`` to the end of its drive: (t, position, heading) at every step."""
    duration = base.drive_to(site, heading, 0.0)
    out = []
    for k in range(1, round(duration / dt) + 3):  # bounded: the drive's steps and two more
        base.step(k * dt)
        out.append((k * dt, base.position.copy(), base.heading))
        if not base.moving:
            break
    return out


def test_a_base_drives_to_its_site_at_its_limits() -> None:
    base = MobileBase(MOBILE, MOBILE.sites[0], -math.radians(135))
    trace = drive(base, MOBILE.sites[1], -math.radians(90))
    assert not base.moving and base.site == 1
    assert base.position == pytest.approx(MOBILE.sites[1])
    assert base.heading == pytest.approx(-math.radians(90))
    assert trace[-1][0] == pytest.approx(trapezoid_time(2.0, 0.5, 0.25), abs=0.002)
    positions = np.array([p for _, p, _ in trace])
    speeds = np.linalg.norm(np.diff(positions, axis=0), axis=1) / 0.001
    assert speeds.max() <= MOBILE.speed + 1e-6
    assert np.abs(np.diff(speeds)).max() / 0.001 <= MOBILE.acceleration * 1.01
    assert np.allclose(positions[:, 0], 3.0)  # a straight line between the sites


def test_a_base_goes_only_to_its_sites_and_one_drive_at_a_time() -> None:
    base = MobileBase(MOBILE, MOBILE.sites[0], 0.0)
    with pytest.raises(ValueError, match="not one of the base's sites"):
        base.drive_to((2.0, 2.0, 0.0), 0.0, 0.0)
    base.drive_to(MOBILE.sites[2], 0.0, 0.0)
    with pytest.raises(ValueError, match="driving already"):
        base.drive_to(MOBILE.sites[1], 0.0, 0.0)


def test_a_stopped_base_stands_where_it_was_and_drives_on_from_there() -> None:
    """A vehicle's e-stop: the base stands at once where it was, not at a site; a new drive
    to its site goes on from there and arrives."""
    base = MobileBase(MOBILE, MOBILE.sites[0], 0.0)
    base.drive_to(MOBILE.sites[1], 0.0, 0.0)
    half = trapezoid_time(2.0, 0.5, 0.25) / 2
    base.step(half)
    base.stop(half)
    there = base.position.copy()
    assert not base.moving and base.site is None
    assert 0.5 < float(np.linalg.norm(there - MOBILE.sites[0])) < 1.5
    base.step(half + 1.0)
    assert base.position == pytest.approx(there)
    duration = base.drive_to(MOBILE.sites[1], 0.0, half + 1.0)
    assert duration < trapezoid_time(2.0, 0.5, 0.25)
    base.step(half + 1.0 + duration)
    assert base.site == 1 and base.position == pytest.approx(MOBILE.sites[1])


def test_odometry_drifts_by_its_errors_and_is_exact_without() -> None:
    exact = MobileBase(MOBILE, MOBILE.sites[0], 0.0)
    drive(exact, MOBILE.sites[1], 0.0)
    assert exact.odometry("m").position == pytest.approx(MOBILE.sites[1])
    scale, drift = 0.03, math.radians(0.5)
    off = MobileBase(MOBILE, MOBILE.sites[0], 0.0, scale_error=scale, drift=drift)
    drive(off, MOBILE.sites[1], 0.0)
    o = off.odometry("m")
    error = float(np.linalg.norm(np.subtract(o.position, MOBILE.sites[1])))
    distance = 2.0
    assert scale * distance * 0.9 <= error <= (scale + drift * distance) * distance * 1.1
    assert o.heading - off.heading == pytest.approx(drift * distance)
    assert not o.moving


def _mobile_rig(**mobile: object) -> dict[str, object]:
    data = rig_data(SPATIAL_RIG)
    data["modules"][0]["mobile"] = mobile
    return data


def test_the_rig_file_reads_a_mobile_base_and_says_what_is_wrong() -> None:
    rig = rig_from_dict(_mobile_rig(speed="0.4 m/s", acceleration=0.2,
                                    sites=[[3.0, 1.0, 0.0], ["2500 mm", 3.0, 0.0]]))
    m = rig.modules[0].mobility
    assert m is not None and m.speed == 0.4 and m.acceleration == 0.2
    assert m.sites == ((3.0, 3.0, 0.0), (3.0, 1.0, 0.0), (2.5, 3.0, 0.0))  # its base first
    assert rig.modules[1].mobility is None
    with pytest.raises(RigError, match=r"mobile.speed.*missing"):
        rig_from_dict(_mobile_rig(acceleration=0.2))
    with pytest.raises(RigError, match=r"mobile.sites\[0\]"):
        rig_from_dict(_mobile_rig(speed=0.4, acceleration=0.2, sites=[[1.0, 2.0]]))
    with pytest.raises(RigError, match=r"mobile.*wheels"):
        rig_from_dict(_mobile_rig(speed=0.4, acceleration=0.2, wheels=4))
    anchored = rig_data(SPATIAL_RIG)
    entry = anchored["modules"][0]
    for key in ("base", "heading", "exit"):
        entry.pop(key)
    entry.update(anchor=[3.0, 3.0, 4.0], mobile={"speed": 0.4, "acceleration": 0.2})
    with pytest.raises(RigError, match="needs the module's base"):
        rig_from_dict(anchored)


def test_the_worlds_exit_point_goes_with_its_base() -> None:
    data = _mobile_rig(speed=0.5, acceleration=0.25, sites=[[3.0, 2.0, 0.0]])
    data["sim"] = {**data.get("sim", {}), "tilt_error": math.radians(1.0),
                   "odometry_error": 0.02}
    world = World(rig_from_dict(data))
    module = world.ids[0]
    before = world.anchors[0].copy()
    with pytest.raises(ValueError, match="no mobile base"):
        world.drive_base(world.ids[1], (0.0, 0.0, 0.0), 0.0)
    duration = world.drive_base(module, (3.0, 2.0, 0.0), world.base_poses[0].heading)
    assert world.odometry(module).moving
    dt = 1.0 / world.rig.rates.sim
    for _ in range(round(duration / dt) + 2):  # bounded: the drive and two steps more
        world.step(dt)
    pose = world.base_poses[0]
    assert pose.base == pytest.approx((3.0, 2.0, 0.0))
    tilt = pose.tilt
    assert max(abs(tilt[0]), abs(tilt[1])) <= math.radians(1.0)
    assert tilt != (0.0, 0.0)  # new ground under it
    exit_ = world.rig.modules[0].exit
    assert world.anchors[0] == pytest.approx(
        exit_point(pose.base, base_rotation(pose.heading, tilt), exit_))
    assert not np.allclose(world.anchors[0], before)
    odometry = world.odometry(module)
    assert not odometry.moving
    off = float(np.linalg.norm(np.subtract(odometry.position, world.base_poses[0].base)))
    assert 0.0 < off <= 0.02 * 1.0 + 0.005 * 1.0 + 1e-9  # within its errors over 1 m
