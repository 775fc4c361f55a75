"""Spawning, outcome detection on scripted trajectories, and the per-step recording.

Lane 0 of ``twin-straights`` is straight over its first ~30 m (waypoints 0..150), corridor 3 m
wide (1.5 m each side of the centerline), so poses there are placed by hand.
"""

from __future__ import annotations

import numpy as np
import pytest

from megadagger.experts import PackedLanes, PurePursuitParams, pure_pursuit
from megadagger.scenarios import ExpertController, OvertakingScenario, make_expert
from megadagger.scenarios.overtaking import (
    COLLISION_OPPONENT,
    COLLISION_WALL,
    OVERTAKE,
    RUNNING,
    TIMEOUT,
)
from megadagger.scenarios.record import record_rollout
from megadagger.tracks import load_track

START = 20  # lane-0 waypoint on the first straight


@pytest.fixture(scope="module")
def track():
    return load_track("twin-straights")


def fresh(track, start=START) -> OvertakingScenario:
    sc = OvertakingScenario(track, 1, seed=0)
    sc.reset(np.array([start]))
    return sc


def lane0_pose(track, s: float, d: float = 0.0) -> np.ndarray:
    """Pose on lane 0 at arc ``s``, shifted ``d`` m to the left, heading along the lane."""
    p = track.start_pose(0, s)
    n = np.array([-np.sin(p[2]), np.cos(p[2])])
    return np.array([*(p[:2] + d * n), p[2]])


def teleport_ego(sc: OvertakingScenario, pose: np.ndarray) -> None:
    poses = sc.world.state[:, :, [0, 1, 4]].copy()
    poses[0, 0] = pose
    sc.world.reset(poses)


def test_spawn_opponent_two_metres_ahead_at_rest(track):
    sc = fresh(track)
    st = sc.world.state[0]
    ln = track.lane(0)
    s, d = ln.frenet(st[:, :2])
    assert s[1] - s[0] == pytest.approx(2.0, abs=1e-6)
    np.testing.assert_allclose(d, 0.0, atol=1e-6)
    np.testing.assert_allclose(st[:, 3], 0.0)  # both at rest
    yaw_err = np.angle(np.exp(1j * (st[:, 4] - ln.heading[[START, START + 10]])))
    np.testing.assert_allclose(yaw_err, 0.0, atol=0.05)  # headings along the lane
    assert sc.observation().shape == (1, 108)
    dw, do = sc.distances()
    assert do[0] == pytest.approx(2.0, abs=1e-6)
    assert 0.5 < dw[0] < 2.0


def test_overtake_when_one_car_length_ahead(track):
    sc = fresh(track)
    s0 = track.lane(0).s[START]
    teleport_ego(sc, lane0_pose(track, s0 + 2.0 + 0.7))  # 0.7 m ahead of the opponent's centre
    out = sc.step(np.zeros((1, 2)))
    assert out.just_done[0] and out.outcome[0] == OVERTAKE
    assert sc.end_step[0] == 1


def test_not_an_overtake_below_the_margin(track):
    sc = fresh(track)
    s0 = track.lane(0).s[START]
    teleport_ego(sc, lane0_pose(track, s0 + 2.0 + 0.45, d=-0.8))  # beside, 0.45 m ahead
    out = sc.step(np.zeros((1, 2)))
    assert out.outcome[0] == RUNNING


def test_wall_collision(track):
    sc = fresh(track)
    s0 = track.lane(0).s[START]
    # centerline is 1.5 m from each wall; lane 0 is offset, so place by the centerline
    p = track.to_xy(track.frenet(lane0_pose(track, s0)[None, :2])[0][0], 1.45)
    teleport_ego(sc, np.array([p[0], p[1], track.lane(0).heading[START]]))
    out = sc.step(np.zeros((1, 2)))
    assert out.outcome[0] == COLLISION_WALL


def test_opponent_collision(track):
    sc = fresh(track)
    s0 = track.lane(0).s[START]
    teleport_ego(sc, lane0_pose(track, s0 + 2.0 - 0.4))  # 0.4 m behind the opponent's centre
    out = sc.step(np.zeros((1, 2)))
    assert out.outcome[0] == COLLISION_OPPONENT


def test_timeout_after_8_s_standing_still(track):
    sc = fresh(track)
    for t in range(800):
        out = sc.step(np.zeros((1, 2)))
        if t < 799:
            assert out.outcome[0] == RUNNING, t
    assert out.outcome[0] == TIMEOUT and sc.end_step[0] == 800


def test_driven_wall_collision_and_frozen_outcome(track):
    sc = fresh(track)
    for _ in range(400):
        out = sc.step(np.array([[0.4189, 3.0]]))  # full left lock
        if out.done[0]:
            break
    assert out.outcome[0] == COLLISION_WALL
    end = sc.end_step[0]
    assert end < 400
    d_wall, _ = sc.distances()
    assert d_wall[0] < 0.58  # the centre is within a car length of the wall it hit
    for _ in range(5):  # further steps change nothing recorded
        sc.step(np.array([[0.0, 5.0]]))
    assert sc.outcome[0] == COLLISION_WALL and sc.end_step[0] == end


def test_driven_rear_end_is_an_opponent_collision(track):
    sc = fresh(track)
    lanes = PackedLanes([track.lane(0)])
    prm = PurePursuitParams(vel_scale=1.5)  # ego at 1.5x lane speed on lane 0, opponent at 0.7x
    err = np.zeros(1)
    for _ in range(400):
        st = sc.world.state
        cmd = pure_pursuit(st[:, 0, [0, 1, 4]], st[:, 0, 3], lanes, np.zeros(1, np.int64), err, prm)
        err = cmd[:, 2].copy()
        out = sc.step(cmd[:, :2])
        if out.done[0]:
            break
    assert out.outcome[0] == COLLISION_OPPONENT


def test_expert_overtake_ends_the_rollout(track):
    sc = fresh(track)
    ctl = ExpertController(make_expert(track, p_undesired=0.0))
    ctl.reset(np.array([0]))
    gaps = []
    for _ in range(800):
        out = sc.step(ctl(sc))
        gaps.append(sc.along[0, 0] - sc.along[0, 1])
        if out.done[0]:
            break
    assert out.outcome[0] == OVERTAKE
    assert gaps[-1] >= 0.58 > gaps[-2]  # ends at the first step one car length ahead


def test_record_rollout_fields(track):
    rec = record_rollout(ExpertController(make_expert(track, 0.0)), track, episode=2, seed=1)
    t = rec.num_steps
    # the perfect expert overtakes on twin-straights in 100 of 100 evaluation episodes
    # (docs/experts.md); on these lanes (>= 1.06 m from the walls) its centre stays farther
    # than alpha = 0.42 m from every wall
    assert rec.outcome == "overtake"
    assert rec.d_wall.min() > 0.42
    assert rec.poses.shape == (t + 1, 2, 3) and rec.speeds.shape == (t + 1, 2)
    assert rec.obs.shape == (t + 1, 108) and rec.actions.shape == (t, 2)
    assert rec.expert_in_control.all() and rec.safety.shape == (t,)
    d = np.hypot(*(rec.poses[:, 1, :2] - rec.poses[:, 0, :2]).T)
    np.testing.assert_allclose(rec.d_opp, d, atol=1e-9)
    np.testing.assert_allclose(rec.speeds[0], 0.0)
    # the recorded wall distance is the distance to the nearest occupied cell centre
    cells = track.map.occupied_cell_centres()
    k = t // 2
    brute = np.min(np.hypot(*(cells - rec.poses[k, 0, :2]).T))
    assert rec.d_wall[k] == pytest.approx(brute, abs=1e-9)
    # episode 2 of the evaluation list with seed 1
    from megadagger.scenarios import start_points

    assert rec.start_index == start_points(track, 3, 1)[2]
