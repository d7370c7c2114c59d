"""The wrench sources and their motion profiles, pure: limits hold, switches do not jump, the
jog's dead man's switch, the admittance of force amplification, the workspace."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coordinator.motion import Limits, Profile, Reference, blend
from coordinator.sources import Admittance, Amplify, Box, Goto, Hold, Jog, Path, Stop
from coordinator.workspace import Reach, workspace_map
from schemas.frames import matrix_to_rotation_vector, rpy_to_matrix
from schemas.profiles import trapezoid_time
from schemas.rig import Rig

LIMITS = Limits(0.25, 0.5, math.radians(20.0), math.radians(40.0))
DT = 0.002
EYE = np.eye(3)
ZERO6 = np.zeros(6)
BOX = Box(np.array([-2.0, -2.0, 0.0]), np.array([2.0, 2.0, 2.5]), np.ones(3, dtype=bool))


def sample(source: Goto | Path | Stop | Jog | Amplify | Hold, t0: float, t1: float,
           external: np.ndarray = ZERO6) -> list[Reference]:
    return [source.reference(t, DT, external) for t in np.arange(t0, t1, DT)]


def speeds(refs: list[Reference]) -> tuple[np.ndarray, np.ndarray]:
    p = np.array([r.position for r in refs])
    v = np.diff(p, axis=0) / DT
    return np.linalg.norm(v, axis=1), np.linalg.norm(np.diff(v, axis=0) / DT, axis=1)


def test_trapezoid_time_is_a_triangle_for_short_moves() -> None:
    assert trapezoid_time(2.0, 0.25, 0.5) == pytest.approx(2.0 / 0.25 + 0.25 / 0.5)
    assert trapezoid_time(0.01, 0.25, 0.5) == pytest.approx(2.0 * math.sqrt(0.01 / 0.5))
    assert trapezoid_time(0.0, 0.25, 0.5) == 0.0


@pytest.mark.parametrize("distance", [0.01, 0.3, 2.0])
def test_a_goto_keeps_its_speed_and_acceleration_limits_and_arrives(distance: float) -> None:
    start = Reference.at_rest(np.array([0.0, 0.0, 1.0]), EYE)
    goal = np.array([distance, 0.0, 1.0])
    goto = Goto(start, goal, EYE, LIMITS, 0.0)
    refs = sample(goto, 0.0, goto.duration + 0.1)
    v, a = speeds(refs)
    assert v.max() <= LIMITS.speed * 1.001
    assert a.max() <= LIMITS.acceleration * 1.02
    assert refs[0].position == pytest.approx(start.position)
    assert refs[-1].position == pytest.approx(goal)
    assert np.linalg.norm(refs[-1].velocity) == pytest.approx(0.0)
    # the fed-forward velocity is the profile's own derivative
    mid = goto.reference(goto.duration / 2, DT, ZERO6)
    ahead = goto.reference(goto.duration / 2 + 1e-4, DT, ZERO6)
    assert mid.velocity == pytest.approx((ahead.position - mid.position) / 1e-4, rel=1e-3,
                                         abs=1e-6)
    assert goto.done(goto.duration) and not goto.done(goto.duration * 0.99)


def test_a_goto_with_a_turn_turns_and_travels_together() -> None:
    start = Reference.at_rest(np.zeros(3), EYE)
    goal_rotation = rpy_to_matrix([0.0, 0.0, math.radians(10.0)])
    goto = Goto(start, np.array([0.1, 0.0, 0.0]), goal_rotation, LIMITS, 0.0)
    # the turn is the slower of the two: it sets the duration
    assert goto.duration == pytest.approx(trapezoid_time(math.radians(10.0), LIMITS.angular_speed,
                                                         LIMITS.angular_acceleration))
    half = goto.reference(goto.duration / 2, DT, ZERO6)
    assert half.position[0] == pytest.approx(0.05)
    assert np.linalg.norm(matrix_to_rotation_vector(half.rotation)) == \
        pytest.approx(math.radians(5.0))
    end = goto.reference(goto.duration, DT, ZERO6)
    assert end.rotation == pytest.approx(goal_rotation)


def test_a_stop_brakes_at_the_acceleration_limit_then_holds() -> None:
    moving = Reference(np.zeros(3), EYE, np.array([0.2, 0.0, 0.0]), np.zeros(3))
    stop = Stop(moving, LIMITS, 0.0)
    assert stop.duration == pytest.approx(0.2 / LIMITS.acceleration)
    end = stop.reference(10.0, DT, ZERO6)
    assert end.position[0] == pytest.approx(0.2**2 / (2 * LIMITS.acceleration))
    assert np.linalg.norm(end.velocity) == 0.0
    assert stop.done(stop.duration)


def test_a_path_visits_its_waypoints_in_order_and_loops() -> None:
    start = Reference.at_rest(np.array([0.0, 0.0, 1.0]), EYE)
    corners = [np.array([0.5, 0.0, 1.0]), np.array([0.5, 0.0, 1.5]),
               np.array([0.0, 0.0, 1.0])]
    path = Path(start, [(c, EYE) for c in corners], LIMITS, 0.0, loops=2)
    assert len(path.segments) == 6
    for k, segment in enumerate(path.segments):
        ref = path.reference(segment.end, DT, ZERO6)
        assert ref.position == pytest.approx(corners[k % 3])
    assert path.duration == pytest.approx(sum(s.duration for s in path.segments))
    v, _ = speeds(sample(path, 0.0, path.duration))
    assert v.max() <= LIMITS.speed * 1.001
    with pytest.raises(ValueError, match="at least one waypoint"):
        Path(start, [], LIMITS, 0.0)


def test_a_jog_moves_while_renewed_and_stops_when_its_ttl_runs_out() -> None:
    start = Reference.at_rest(np.array([0.0, 0.0, 1.0]), EYE)
    jog = Jog(start, LIMITS, BOX, np.ones(3))
    jog.renew(np.array([0.1, 0.0, 0.0]), np.zeros(3), ttl=0.3, now=0.0)
    t = 0.0
    for _ in range(round(1.0 / DT)):  # renewed every 0.1 s for a second
        if t % 0.1 < DT:
            jog.renew(np.array([0.1, 0.0, 0.0]), np.zeros(3), ttl=0.3, now=t)
        ref = jog.reference(t, DT, ZERO6)
        t += DT
    assert np.linalg.norm(ref.velocity) == pytest.approx(0.1)
    assert not jog.done(t)
    last_renewal = t - DT
    for _ in range(round(1.0 / DT)):  # the client died: no more renewals
        ref = jog.reference(t, DT, ZERO6)
        t += DT
    assert np.linalg.norm(ref.velocity) == 0.0 and jog.done(t)
    # it stopped within the ttl plus the braking from 0.1 m/s
    braking = 0.1 / LIMITS.acceleration
    assert ref.position[0] < 0.1 * (last_renewal + 0.3 + braking)


def test_a_jog_stops_at_the_workspace_bounds() -> None:
    start = Reference.at_rest(np.array([1.95, 0.0, 1.0]), EYE)
    jog = Jog(start, LIMITS, BOX, np.ones(3))
    jog.renew(np.array([0.25, 0.0, 0.0]), np.zeros(3), ttl=2.0, now=0.0)
    refs = sample(jog, 0.0, 1.5)
    assert max(r.position[0] for r in refs) <= BOX.hi[0] + 1e-12
    assert refs[-1].velocity[0] == 0.0


def test_amplify_follows_a_steady_push_at_force_over_damping() -> None:
    start = Reference.at_rest(np.array([0.0, 0.0, 1.0]), EYE)
    admittance = Admittance(mass=15.0, damping=150.0, deadband=3.0)
    amplify = Amplify(start, LIMITS, BOX, admittance)
    push = np.array([23.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    refs = sample(amplify, 0.0, 3.0, push)
    # past the deadband, 20 N through 150 N s/m: 0.133 m/s, reached with tau = m/d = 0.1 s
    assert refs[-1].velocity[0] == pytest.approx(20.0 / 150.0, rel=1e-3)
    assert refs[-1].rotation == pytest.approx(EYE)  # the push moves it, it does not turn it
    still = Amplify(start, LIMITS, BOX, admittance)
    quiet = sample(still, 0.0, 3.0, np.array([2.9, 0.0, -2.9, 0.0, 0.0, 0.0]) / math.sqrt(2))
    assert quiet[-1].position == pytest.approx(start.position)  # noise under the deadband
    assert not amplify.done(3.0) and amplify.duration == math.inf


def test_amplify_is_stable_on_a_slow_cycle() -> None:
    start = Reference.at_rest(np.zeros(3), EYE)
    amplify = Amplify(start, LIMITS, BOX, Admittance(1.0, 500.0, 0.0))
    ref = amplify.reference(0.0, 0.05, np.array([50.0, 0, 0, 0, 0, 0]))  # tau 2 ms, dt 50 ms
    assert 0.0 < ref.velocity[0] <= 0.1 + 1e-12


def test_a_hand_over_is_continuous() -> None:
    old = Reference(np.array([0.0, 0.0, 1.0]), EYE, np.array([0.2, 0.0, 0.0]), np.zeros(3))
    new = Reference.at_rest(np.array([0.1, 0.0, 1.0]), rpy_to_matrix([0.0, 0.0, 0.2]))
    assert blend(old, new, 0.0).position == pytest.approx(old.position)
    assert blend(old, new, 1.0) is new
    halfway = blend(old, new, 0.5)
    assert halfway.position == pytest.approx([0.05, 0.0, 1.0])
    assert halfway.velocity == pytest.approx([0.1, 0.0, 0.0])
    assert matrix_to_rotation_vector(halfway.rotation) == pytest.approx([0.0, 0.0, 0.1])


def test_hold_keeps_its_pose() -> None:
    hold = Hold(np.array([0.1, 0.0, 1.0]), EYE)
    assert hold.reference(5.0, DT, ZERO6).position == pytest.approx([0.1, 0.0, 1.0])
    assert hold.done(0.0) and hold.duration == 0.0


def test_profile_before_its_start_is_its_start() -> None:
    profile = Profile(np.zeros(3), EYE, np.ones(3), EYE, LIMITS, 5.0)
    assert profile.at(0.0).position == pytest.approx(np.zeros(3))
    assert profile.at(100.0).position == pytest.approx(np.ones(3))


# --------------------------------------------------------------------------- the workspace


def test_the_paper_rig_can_hold_at_its_hold_pose_but_not_beside_a_module(paper_rig: Rig
                                                                           ) -> None:
    reach = Reach(paper_rig)
    hold = paper_rig.control.hold_position
    assert reach.problem(hold, EYE) == ""
    assert "wrench-feasible" in reach.problem((1.5, 0.0, 2.2), EYE)
    assert "workspace box" in reach.problem((5.0, 0.0, 1.0), EYE)
    assert reach.holds(hold, EYE, ("left-up", "right-up"))  # the upper two alone
    assert not reach.holds(hold, EYE, ("left-up",))


def test_workspace_map_fractions(paper_rig: Rig) -> None:
    ws = workspace_map(paper_rig, resolution=0.2)
    assert 0.0 < ws.spare_fraction < ws.full_fraction < 1.0
    assert not (ws.spare & ~ws.full).any()  # what holds with one lost holds with all
    heavy = workspace_map(paper_rig, resolution=0.2, mass=paper_rig.payload.mass * 3)
    assert heavy.full_fraction < ws.full_fraction
