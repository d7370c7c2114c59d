"""Six degrees of freedom on the spatial eight-module rig, multi-process: lift, a goto with a
10 degree turn about each axis in turn, and a path with rotation; at rest the sim's true pose
is within 1 cm and 0.5 degree of the goal."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Iterator

import numpy as np
import pytest

from co3mandr.rig.client import RigClient
from schemas.frames import matrix_to_rotation_vector, quat_to_matrix, rpy_to_matrix
from schemas.messages import OperatorReply
from schemas.rigfile import load_rig
from tests.support.rigs import SPATIAL_RIG
from tests.support.running import RunningRig, start_rig, stop_rig

pytestmark = pytest.mark.integration

REST = 1.5  # s at rest before the pose is measured
POSITION_TOLERANCE = 0.01
ANGLE_TOLERANCE = math.radians(0.5)
POSES = 100  # half a second of true poses at 200 Hz


@pytest.fixture(scope="module")
def spatial(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunningRig]:
    rig = start_rig(tmp_path_factory.mktemp("spatial"), load_rig(SPATIAL_RIG).module_ids,
                    SPATIAL_RIG, clock="sim")  # ten processes on two cores: judged in its time
    yield rig
    stop_rig(rig)


def true_errors(rig: RunningRig, position: np.ndarray, rotation: np.ndarray
                ) -> tuple[float, float]:
    """The mean true pose error over the newest half second of true poses (distance m,
    angle rad): counted in the sim's poses, not in this process's clock."""
    poses = [s.message for s in list(rig.observer.poses)[-POSES:]]
    assert poses, "no true pose"
    p = np.mean([q.position for q in poses], axis=0)  # type: ignore[attr-defined]
    angles = [np.linalg.norm(matrix_to_rotation_vector(
        rotation @ quat_to_matrix(q.quaternion).T)) for q in poses]  # type: ignore[attr-defined]
    return float(np.linalg.norm(p - position)), float(np.mean(angles))


async def command(client: RigClient, rig: RunningRig, name: str, args: dict[str, object]
                  ) -> OperatorReply:
    """Send a command; again (at most 5 times) while a module is momentarily out on this
    loaded machine (ten processes on two cores): the workspace of seven is not of eight."""
    reply = client.command(name, args)
    for _ in range(5):
        if reply.ok or len(rig.members()) == len(rig.rig.modules):
            break
        await asyncio.sleep(0.5)
        reply = client.command(name, args)
    assert reply.ok, reply.message + rig.where()
    return reply


async def test_six_dof_goto_turns_and_path(spatial: RunningRig) -> None:
    rig = spatial.rig
    ids = rig.module_ids
    assert await spatial.until(lambda: spatial.settled(ids, 0.02), 60.0), spatial.where()
    hold = np.asarray(rig.control.hold_position)
    with RigClient(rig.name, [spatial.procs.hub]) as client:
        goals = [(np.add(hold, [0.1, 0.0, 0.0]), [10.0, 0.0, 0.0]),
                 (np.add(hold, [0.1, 0.1, 0.0]), [0.0, 10.0, 0.0]),
                 (np.add(hold, [0.0, 0.1, 0.1]), [0.0, 0.0, 10.0])]
        for position, rpy_deg in goals:
            rotation = rpy_to_matrix(np.radians(rpy_deg))
            reply = await command(client, spatial, "goto", {
                "position": position.tolist(), "rpy": np.radians(rpy_deg).tolist()})
            outcome = client.follow(int(reply.data["motion"]), reply.data["duration_s"])
            assert outcome.ok, outcome.message + spatial.where()
            await spatial.elapse(REST)
            distance, angle = true_errors(spatial, position, rotation)
            print(f"goto rpy {rpy_deg} deg: {distance * 1000:.1f} mm, "
                  f"{math.degrees(angle):.3f} deg")
            assert distance <= POSITION_TOLERANCE, (rpy_deg, distance)
            assert angle <= ANGLE_TOLERANCE, (rpy_deg, math.degrees(angle))
        waypoints = [[*(np.add(hold, [0.2, 0.0, 0.0])).tolist(), 0.0, 0.0, math.radians(-10.0)],
                     [*(np.add(hold, [0.2, 0.2, 0.1])).tolist(), math.radians(5.0), 0.0, 0.0],
                     [*hold.tolist(), 0.0, 0.0, 0.0]]
        reply = await command(client, spatial, "path", {"waypoints": waypoints})
        outcome = client.follow(int(reply.data["motion"]), reply.data["duration_s"])
        assert outcome.ok, outcome.message + spatial.where()
        await spatial.elapse(REST)
        distance, angle = true_errors(spatial, hold, np.eye(3))
        print(f"path with rotation: {distance * 1000:.1f} mm, {math.degrees(angle):.3f} deg")
        assert distance <= POSITION_TOLERANCE and angle <= ANGLE_TOLERANCE, \
            (distance, math.degrees(angle))
