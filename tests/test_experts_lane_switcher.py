"""Lane-switcher decisions on scripted opponent positions, the P(U) draw and the reversal trigger.

The lanes are concentric circles (radius 50 m, driven counter-clockwise, constant lane speed
5 m/s), so every geometric quantity below is computed by hand. The ego sits at angle 0 on
lane 0, i.e. at (50, 0) heading +y: the circle's centre is on its left.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from megadagger.experts import LaneSwitcher, LaneSwitcherParams, RaceView
from megadagger.scenarios import ExpertController
from megadagger.tracks import Lane

R = 50.0
V_LANE = 5.0
SCAN_ANGLES = np.array([-np.pi / 2, -0.05, 0.05, np.pi / 2])


def circle_lane(r: float) -> Lane:
    n = int(round(2 * np.pi * r / 0.2))
    th = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return Lane.from_points(np.column_stack([r * np.cos(th), r * np.sin(th)]),
                            speed=np.full(n, V_LANE))


def on_circle(r: float, arc: float) -> tuple[float, float, float]:
    """Pose at arc length ``arc`` (m, along lane 0's radius) on the circle of radius ``r``."""
    th = arc / R
    return (r * math.cos(th), r * math.sin(th), th + math.pi / 2)


def make(radii=(R, R + 0.8), seed: int = 5392, **params) -> LaneSwitcher:
    return LaneSwitcher([circle_lane(r) for r in radii], LaneSwitcherParams(**params), seed=seed,
                        scan_angles=SCAN_ANGLES)


def view(ego=(R, 0.0, math.pi / 2), opp=(0.0, 0.0, 0.0), speed=0.0, scan=None) -> RaceView:
    scan = np.full(len(SCAN_ANGLES), 5.0) if scan is None else np.asarray(scan, float)
    return RaceView(np.array([ego], float), np.array([speed], float), np.array([opp], float),
                    scan[None, :])


FAR = (-R, 0.0, -math.pi / 2)  # the opponent on the other side of the circle (100 m away)


def run(ls: LaneSwitcher, v: RaceView, state, steps: int):
    """``steps`` plan calls with the same view; returns the last commands and the state."""
    cmd = None
    for _ in range(steps):
        cmd, state = ls.plan(v, state)
    return cmd, state


def fresh(ls: LaneSwitcher, undesired: bool = False):
    st = ls.initial_state(np.array([0]))
    st.undesired[:] = undesired
    return st


# ------------------------------------------------------------------------ lane decisions
def test_opponent_ahead_on_lane0_switches_with_slowdown_speed():
    ls = make()
    cmd, st = ls.plan(view(opp=on_circle(R, 2.0)), fresh(ls))
    assert st.lane[0] == 1 and not st.follow[0]
    assert cmd[0, 1] == pytest.approx(0.8 * 0.8 * V_LANE)  # slowdown window: 0.64 x lane speed
    # an undesired episode overtakes at 0.8 x 1.5 = 1.2 x lane speed
    cmd_u, _ = ls.plan(view(opp=on_circle(R, 2.0)), fresh(ls, undesired=True))
    assert cmd_u[0, 1] == pytest.approx(1.2 * V_LANE)


@pytest.mark.parametrize(("opp_arc", "expect_lane"), [
    (4.0, 1),    # 4 m ahead: near, lane 0 occupied -> switch
    (6.0, 0),    # 6 m ahead: farther than avoid_dist in a straight line -> all free
    (-1.0, 0),   # 1 m behind: "behind" is a lap ahead along the lap -> all free
])
def test_avoid_distance_and_behind(opp_arc, expect_lane):
    ls = make()
    _, st = ls.plan(view(opp=on_circle(R, opp_arc)), fresh(ls))
    assert st.lane[0] == expect_lane


def test_switches_to_the_lane_farthest_from_the_opponent():
    # three lanes: 50 (main), 50.8 (right of the car), 49.2 (left). The opponent at r = 50.1 is
    # within 0.3 m of lane 0 only; lane 1 is 0.7 m away, lane 2 0.9 m -> lane 2
    ls = make(radii=(R, R + 0.8, R - 0.8))
    _, st = ls.plan(view(opp=on_circle(R + 0.1, 2.0)), fresh(ls))
    assert st.lane[0] == 2
    # opponent at r = 49.9: lane 1 is 0.9 m away, lane 2 0.7 m -> lane 1
    _, st = ls.plan(view(opp=on_circle(R - 0.1, 2.0)), fresh(ls))
    assert st.lane[0] == 1


def test_follow_when_every_lane_is_occupied():
    # lanes 0.5 m apart, opponent between them: 0.25 m from both (< 0.3 m) -> follow on lane 0
    ls = make(radii=(R, R + 0.5))
    cmd, st = ls.plan(view(opp=on_circle(R + 0.25, 2.0)), fresh(ls))
    assert st.lane[0] == 0 and st.follow[0]
    assert cmd[0, 1] == pytest.approx(0.85 * V_LANE)


def test_replans_only_every_10_steps():
    ls = make()
    st = fresh(ls)
    _, st = ls.plan(view(opp=FAR), st)  # step 0: replan, all free
    blocked = view(opp=on_circle(R, 2.0))
    for _ in range(9):  # steps 1..9 track only
        _, st = ls.plan(blocked, st)
        assert st.lane[0] == 0
    _, st = ls.plan(blocked, st)  # step 10: replan
    assert st.lane[0] == 1


def test_slowdown_window_lasts_slowdown_buffer_replans():
    ls = make()
    blocked = view(opp=on_circle(R, 2.0))
    cmd, st = run(ls, blocked, fresh(ls), 100)  # steps 0..99: replans 0..9 after the switch
    assert st.lane[0] == 1 and cmd[0, 1] == pytest.approx(0.64 * V_LANE)
    cmd, st = ls.plan(blocked, st)  # step 100: replan 10, window over
    assert cmd[0, 1] == pytest.approx(V_LANE)
    ls5 = make(slowdown_buffer=5)
    cmd, _ = run(ls5, blocked, fresh(ls5), 51)
    assert cmd[0, 1] == pytest.approx(V_LANE)


def test_returns_to_lane0_after_15_free_replans():
    ls = make()
    _, st = ls.plan(view(opp=on_circle(R, 2.0)), fresh(ls))  # step 0: switch
    assert st.lane[0] == 1
    free = view(opp=FAR)
    _, st = run(ls, free, st, 149)  # steps 1..149: free replans at 10..140 (14 of them)
    assert st.lane[0] == 1 and st.free_count[0] == 14
    _, st = ls.plan(free, st)  # step 150: the 15th free replan
    assert st.lane[0] == 0 and st.free_count[0] == 0


def test_free_count_restarts_when_lane0_is_occupied_again():
    ls = make()
    blocked = view(opp=on_circle(R, 2.0))
    _, st = ls.plan(blocked, fresh(ls))
    _, st = run(ls, view(opp=FAR), st, 100)  # free replans at 10..100 -> count 10
    assert st.free_count[0] == 10
    _, st = run(ls, blocked, st, 10)  # replan at 110: lane 0 occupied again
    assert st.lane[0] == 1 and st.free_count[0] == 0


def test_parameters_are_configurable():
    ls = make(avoid_dist=7.0)
    _, st = ls.plan(view(opp=on_circle(R, 6.0)), fresh(ls))
    assert st.lane[0] == 1  # 6 m is "near" with avoid_dist 7
    ls = make(lane_occupied_dist=0.05)
    _, st = ls.plan(view(opp=on_circle(R + 0.1, 2.0)), fresh(ls))
    assert st.lane[0] == 0  # 0.1 m from lane 0 is not "occupied" at 0.05
    with pytest.raises(ValueError, match="p_undesired"):
        LaneSwitcherParams(p_undesired=1.5)
    with pytest.raises(ValueError, match="replan_every"):
        LaneSwitcherParams(replan_every=0)


# ------------------------------------------------------------------------ purity and reset
def test_plan_has_no_side_effects():
    ls = make()
    st = fresh(ls)
    before = {k: v.copy() for k, v in st.__dict__.items()}
    v = view(opp=on_circle(R, 2.0))
    a1, n1 = ls.plan(v, st)
    a2, n2 = ls.plan(v, st)
    np.testing.assert_array_equal(a1, a2)
    for k, val in before.items():
        np.testing.assert_array_equal(getattr(st, k), val, err_msg=k)
        np.testing.assert_array_equal(getattr(n1, k), getattr(n2, k), err_msg=k)
    assert n1.step[0] == 1 and st.step[0] == 0


def test_planner_state_is_reset_every_episode():
    ls = make()

    class FakeScenario:
        def view(self):
            return view(opp=on_circle(R, 2.0))

    ctl = ExpertController(ls)
    ctl.reset(np.array([3]))
    for _ in range(5):
        ctl(FakeScenario())
    assert ctl.state.lane[0] == 1 and ctl.state.step[0] == 5
    ctl.reset(np.array([4]))  # next episode: nothing carried over
    assert ctl.state.lane[0] == 0 and ctl.state.step[0] == 0
    assert ctl.state.slowdown_left[0] == 0 and ctl.state.free_count[0] == 0
    assert ctl.state.prev_error[0] == 0.0 and not ctl.state.reversed[0]


# ------------------------------------------------------------------------ imperfection
def test_p_undesired_draw_once_per_episode_from_seed_and_episode():
    ls = make(p_undesired=0.5, seed=5392)
    eps = np.arange(4000)
    d = ls.undesired_draws(eps)
    expect = [np.random.default_rng([5392, int(e)]).random() < 0.5 for e in eps[:50]]
    assert d[:50].tolist() == expect
    assert abs(d.mean() - 0.5) < 0.03  # 4000 Bernoulli(0.5) draws: sd 0.008
    np.testing.assert_array_equal(d, ls.undesired_draws(eps))  # a function of (seed, episode)
    other = make(p_undesired=0.5, seed=6313).undesired_draws(eps)
    assert (d != other).mean() > 0.4  # another expert: other episodes go wrong
    assert not make(p_undesired=0.0).undesired_draws(eps).any()
    assert make(p_undesired=1.0).undesired_draws(eps).all()
    np.testing.assert_array_equal(ls.initial_state(eps[:20]).undesired, d[:20])


# the ego 0.1 m right of lane 0 (pure pursuit steers left) and the opponent beside it on its
# left, 0.9 m away at the same angle: the left beam (+pi/2) ends on the opponent's right face,
# 0.9 - 0.155 m away; every other beam sees 5 m
EGO_OFF = (R + 0.1, 0.0, math.pi / 2)
BESIDE = on_circle(R - 0.8, 0.0)
SCAN_BESIDE = [5.0, 5.0, 5.0, 0.9 - 0.155]


def test_reversal_triggers_when_opponent_is_nearest_beside():
    ls = make()
    normal, _ = ls.plan(view(ego=EGO_OFF, opp=BESIDE, scan=SCAN_BESIDE), fresh(ls))
    assert normal[0, 0] > 0
    cmd, st = ls.plan(view(ego=EGO_OFF, opp=BESIDE, scan=SCAN_BESIDE), fresh(ls, undesired=True))
    assert st.reversed[0]
    assert cmd[0, 0] == pytest.approx(-normal[0, 0])
    # ... and stays reversed for the rest of the episode, whatever the scan
    cmd2, st2 = ls.plan(view(ego=EGO_OFF, opp=FAR), st)
    assert st2.reversed[0] and cmd2[0, 0] < 0


def test_no_reversal_in_desired_episodes_or_when_the_nearest_return_is_a_wall():
    ls = make()
    _, st = ls.plan(view(ego=EGO_OFF, opp=BESIDE, scan=SCAN_BESIDE), fresh(ls, undesired=False))
    assert not st.reversed[0]
    # same scan, but the opponent is far away: the 0.745 m return is a wall
    _, st = ls.plan(view(ego=EGO_OFF, opp=FAR, scan=SCAN_BESIDE), fresh(ls, undesired=True))
    assert not st.reversed[0]
    # opponent beside, but a wall return on its side is nearer (0.3 m at +0.05 rad, the left half):
    # with the literal rule (every beam of the half counts) the nearest left return is not on it
    literal = make(beside_min_angle=0.0)
    scan = [5.0, 5.0, 0.3, 0.9 - 0.155]
    _, st = literal.plan(view(ego=EGO_OFF, opp=BESIDE, scan=scan), fresh(literal, undesired=True))
    assert not st.reversed[0]
    # by default only beams >= 90 deg off the heading are "beside": the +0.05 rad return is ignored
    _, st = ls.plan(view(ego=EGO_OFF, opp=BESIDE, scan=scan), fresh(ls, undesired=True))
    assert st.reversed[0]


def test_beside_min_angle_excludes_returns_ahead():
    # the opponent straight ahead, 1 m: the +0.05 rad beam ends on its rear face (1 - 0.29 m)
    ahead = on_circle(R + 0.1, 1.0)
    scan = [5.0, 5.0, 1.0 - 0.29, 5.0]
    ls = make(beside_min_angle=0.0)
    _, st = ls.plan(view(ego=EGO_OFF, opp=ahead, scan=scan), fresh(ls, undesired=True))
    assert st.reversed[0]  # literal rule: the left half of the scan includes straight ahead
    for angle in (0.5, math.pi / 2):  # 0.5 rad, and the default (pi/2)
        ls = make(beside_min_angle=angle) if angle != math.pi / 2 else make()
        _, st = ls.plan(view(ego=EGO_OFF, opp=ahead, scan=scan), fresh(ls, undesired=True))
        assert not st.reversed[0]


def test_per_step_reversal_variant():
    base = make()
    v = view(ego=EGO_OFF, opp=FAR)
    ref, _ = run(base, v, fresh(base), 1)
    always = make(step_reverse_prob=1.0)
    cmd, st = run(always, v, fresh(always), 1)
    assert cmd[0, 0] == pytest.approx(-ref[0, 0]) and not st.reversed[0]
    half = make(step_reverse_prob=0.5)

    def signs(ls):
        st = fresh(ls)
        out = []
        for _ in range(400):
            c, st = ls.plan(v, st)
            out.append(np.sign(c[0, 0]))
        return np.array(out)

    s1, s2 = signs(half), signs(half)
    np.testing.assert_array_equal(s1, s2)  # deterministic given the episode key
    # the car does not move, so the unflipped command keeps its sign (left, positive)
    assert 0.35 < (s1 < 0).mean() < 0.65
