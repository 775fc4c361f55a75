"""One test per rule of the overtaking scenario (docs/experts.md): outcome precedence when events
coincide in one step, the unwrapped along-track gap, frozen outcomes, the opponent's speed rule,
and the per-step safety and progress scores.

Cars are placed by hand on the first straight of ``twin-straights`` (centerline straight over
lane-0 waypoints 0..150, walls 1.5 m either side of the centerline, lane speed 8 m/s there).
"""

from __future__ import annotations

import numpy as np
import pytest

from megadagger.scenarios import OvertakingScenario, ScenarioParams
from megadagger.scenarios.overtaking import (
    COLLISION_OPPONENT,
    COLLISION_WALL,
    OVERTAKE,
    RUNNING,
    TIMEOUT,
)
from megadagger.tracks import load_track

START = 20


@pytest.fixture(scope="module")
def track():
    return load_track("twin-straights")


def centre_pose(track, s: float, d: float) -> np.ndarray:
    """Pose at centerline arc ``s``, ``d`` m left of it, heading along the (straight) lane."""
    xy = track.to_xy(s, d)
    return np.array([xy[0], xy[1], track.lane(0).heading[START]])


def scenario(track, n: int, params: ScenarioParams | None = None) -> OvertakingScenario:
    sc = OvertakingScenario(track, n, params, seed=0)
    sc.reset(np.full(n, START))
    return sc


def place(sc: OvertakingScenario, env: int, ego: np.ndarray | None = None,
          opp: np.ndarray | None = None) -> None:
    """Teleport cars of one env (the others stay); speeds become 0."""
    poses = sc.world.state[:, :, [0, 1, 4]].copy()
    if ego is not None:
        poses[env, 0] = ego
    if opp is not None:
        poses[env, 1] = opp
    sc.world.reset(poses)


def opp_s(track, sc: OvertakingScenario, env: int = 0) -> float:
    return float(track.frenet(sc.world.state[env, 1, :2][None])[0][0])


def test_outcome_precedence_when_events_coincide(track):
    # env 0: one car length (0.7 m > 0.58) ahead AND touching the wall (centre 1.45 m from the
    #        centerline, half-width 0.155 -> the side reaches 1.605 > 1.5): wall wins (overtake
    #        needs "without contact")
    # env 1: overlapping the opponent AND the wall (ego at d = 1.42 reaching 1.575 > 1.5, the
    #        opponent 0.28 m to its right: lateral overlap 0.31 - 0.28 = 0.03 m): opponent wins
    # env 2: the 800th step AND an overtake: the overtake is reported (it is the first event)
    # env 3: the 800th step AND a wall contact: wall
    # env 4: the 800th step, nothing else: timeout
    # env 5: touching the wall only, 0.45 m ahead: wall
    sc = scenario(track, 6)
    so = opp_s(track, sc)
    place(sc, 0, ego=centre_pose(track, so + 0.7, 1.45))
    place(sc, 1, ego=centre_pose(track, so, 1.42), opp=centre_pose(track, so, 1.14))
    place(sc, 2, ego=centre_pose(track, so + 0.7, -0.5))
    place(sc, 3, ego=centre_pose(track, so - 1.0, 1.45))
    place(sc, 5, ego=centre_pose(track, so + 0.45, -1.45))
    sc.steps[2:5] = 799
    out = sc.step(np.zeros((6, 2)))
    assert out.outcome.tolist() == [COLLISION_WALL, COLLISION_OPPONENT, OVERTAKE, COLLISION_WALL,
                                    TIMEOUT, COLLISION_WALL]
    assert out.just_done.all() and sc.end_step.tolist() == [1, 1, 800, 800, 800, 1]


def test_overtake_margin_is_one_car_length(track):
    # 0.60 m ahead (>= 0.58): overtake; 0.56 m: running. Beside the opponent (d = -0.8), no contact.
    sc = scenario(track, 3)
    so = opp_s(track, sc)
    place(sc, 0, ego=centre_pose(track, so + 0.60, -0.8))
    place(sc, 1, ego=centre_pose(track, so + 0.56, -0.8))
    place(sc, 2, ego=centre_pose(track, so - 0.60, -0.8))  # behind: the gap is negative
    out = sc.step(np.zeros((3, 2)))
    assert out.outcome.tolist() == [OVERTAKE, RUNNING, RUNNING]


def test_along_track_gap_is_unwrapped_across_the_lap_end(track):
    # Start 1 m before the end of lane 0: the opponent spawns 2 m ahead, across s = 0.
    # Raw arc lengths would put the ego ~156 m "ahead"; unwrapped it is 2 m behind.
    lane = track.lane(0)
    last = len(lane.xy) - 5  # s ~ 156.8 of 157.76
    sc = OvertakingScenario(track, 1, seed=0)
    sc.reset(np.array([last]))
    s, _ = track.frenet(sc.world.state[0, :, :2])
    assert s[1] < s[0]  # the opponent's raw s has wrapped
    gap = sc.along[0, 0] - sc.along[0, 1]
    assert gap == pytest.approx(-2.0, abs=0.05)
    out = sc.step(np.zeros((1, 2)))
    assert out.outcome[0] == RUNNING


def test_outcome_and_progress_frozen_after_the_end(track):
    sc = scenario(track, 1)
    so = opp_s(track, sc)
    place(sc, 0, ego=centre_pose(track, so + 0.7, -0.8))
    out = sc.step(np.zeros((1, 2)))
    assert out.outcome[0] == OVERTAKE
    prog = sc.ego_progress()[0]
    for _ in range(30):  # keep driving into whatever: nothing recorded changes
        out = sc.step(np.array([[0.4, 5.0]]))
    assert out.outcome[0] == OVERTAKE and not out.just_done[0] and sc.end_step[0] == 1
    assert sc.ego_progress()[0] == prog
    assert sc.world.state[0, 0, 3] > 1.0  # the car itself was stepped on


@pytest.mark.parametrize("scale", [0.7, 0.5])
def test_opponent_speed_rule(track, scale):
    # the opponent: pure pursuit on lane 0 at scale x the lane speed (8 m/s on this straight)
    params = ScenarioParams() if scale == 0.7 else ScenarioParams(opponent_speed_scale=scale)
    sc = scenario(track, 1, params)
    assert sc.params.opponent_speed_scale == scale
    assert sc.opponent_actions()[0, 1] == pytest.approx(scale * 8.0)
    lane = track.lane(0)
    for _ in range(120):  # ego stands still; the opponent drives 1.2 s down the straight
        sc.step(np.zeros((1, 2)))
    _, d = lane.frenet(sc.world.state[0, 1:2, :2])
    assert abs(d[0]) < 0.02  # it stays on lane 0
    assert sc.opponent_actions()[0, 1] == pytest.approx(scale * 8.0)
    assert sc.world.state[0, 1, 3] == pytest.approx(scale * 8.0, abs=0.05)


def test_step_scores_follow_the_cbf_formula(track):
    # sigma_t = min over {wall, opponent} of (d1^2 - a^2) - (1 - 0.9) (d0^2 - a^2),
    # a = 0.42 (wall), 0.65 (opponent); progress = the ego's speed after the step
    sc = scenario(track, 1)
    for k in range(40):
        dw0, do0 = (v[0] for v in sc.distances())
        out = sc.step(np.array([[0.05, 3.0]]))
        dw1, do1 = (v[0] for v in sc.distances())
        s_wall = (dw1**2 - 0.42**2) - 0.1 * (dw0**2 - 0.42**2)
        s_opp = (do1**2 - 0.65**2) - 0.1 * (do0**2 - 0.65**2)
        assert out.safety[0] == pytest.approx(min(s_wall, s_opp), abs=1e-9), k
        assert out.progress[0] == sc.world.state[0, 0, 3]
    # the opponent term is the smaller one when the cars are close: put the ego 0.9 m behind
    sc = scenario(track, 1)
    so = opp_s(track, sc)
    place(sc, 0, ego=centre_pose(track, so - 0.9, track.frenet(sc.world.state[0, 1, :2][None])[1][0]))
    dw0, do0 = (v[0] for v in sc.distances())
    out = sc.step(np.zeros((1, 2)))
    dw1, do1 = (v[0] for v in sc.distances())
    s_opp = (do1**2 - 0.65**2) - 0.1 * (do0**2 - 0.65**2)
    s_wall = (dw1**2 - 0.42**2) - 0.1 * (dw0**2 - 0.42**2)
    assert s_opp < s_wall and out.safety[0] == pytest.approx(s_opp, abs=1e-9)


def test_views_progress_and_end_records(track):
    # ego drives straight along the first straight (no wrap): its progress is the change of its
    # centerline arc length; what the expert sees is the ego's speed and both poses; when the
    # episode ends (an overtake, placed by hand) the end pose, step and progress are recorded
    sc = scenario(track, 2)
    s0 = track.frenet(sc.world.state[:, 0, :2])[0]
    for _ in range(30):
        sc.step(np.array([[0.0, 2.0], [0.0, 1.0]]))
    st = sc.world.state
    s1 = track.frenet(st[:, 0, :2])[0]
    np.testing.assert_allclose(sc.ego_progress(), s1 - s0, atol=1e-9)
    v = sc.view()
    np.testing.assert_array_equal(v.ego_speed, st[:, 0, 3])
    np.testing.assert_array_equal(v.ego_pose, st[:, 0][:, [0, 1, 4]])
    np.testing.assert_array_equal(v.opp_pose, st[:, 1][:, [0, 1, 4]])
    so = opp_s(track, sc, 1)
    place(sc, 1, ego=centre_pose(track, so + 0.7, -0.8))
    out = sc.step(np.zeros((2, 2)))
    assert out.outcome.tolist() == [RUNNING, OVERTAKE] and sc.end_step[1] == 31
    ego = sc.world.state[1, 0]
    np.testing.assert_array_equal(sc.end_pose[1], ego[[0, 1, 4]])
    s_end = track.frenet(ego[None, :2])[0][0]
    assert sc.ego_progress()[1] == pytest.approx(s_end - s0[1], abs=1e-9)
    # a new episode starts from clean records
    sc.reset(np.full(2, START))
    assert sc.end_step.tolist() == [0, 0] and (sc.ego_progress() == 0).all()
    assert sc.opponent_actions()[:, 1].tolist() == pytest.approx([5.6, 5.6])


def test_bad_scenario_input_names_the_field(track):
    sc = scenario(track, 2)
    with pytest.raises(ValueError, match=r"start_index must have shape \(2,\), got \(3,\)"):
        sc.reset(np.zeros(3, int))
    with pytest.raises(ValueError, match=r"ego actions must have shape \(2, 2\)"):
        sc.step(np.zeros((1, 2)))
    with pytest.raises(ValueError, match=r"ego action of env 1 is not finite: \[0.0, nan\]"):
        sc.step(np.array([[0.0, 1.0], [0.0, np.nan]]))
