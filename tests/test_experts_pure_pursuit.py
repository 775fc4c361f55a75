"""Pure pursuit on hand-made lanes: lookahead schedule, target interpolation, P/D terms, lane choice."""

from __future__ import annotations

import math

import numpy as np
import pytest

from megadagger.experts import PackedLanes, PurePursuitParams, pure_pursuit
from megadagger.tracks import Lane


def straight_lane(y: float = 0.0, spacing: float = 0.25, n: int = 400, speed0: float = 1.0) -> Lane:
    """A long lane along +x at height ``y`` (closed far away); point i has speed ``speed0 + i``."""
    x = np.arange(n) * spacing
    xy = np.column_stack([x, np.full(n, y)])
    # close the loop with a return leg far from the test region
    back = np.column_stack([x[::-1][1:-1], np.full(n - 2, y + 50.0)])
    pts = np.vstack([xy, back])
    speed = np.concatenate([speed0 + np.arange(n), np.full(n - 2, 99.0)])
    return Lane.from_points(pts, speed=speed)


def pp(pose, v, lanes, lane=0, prev=0.0, params=None) -> np.ndarray:
    return pure_pursuit(np.array([pose], float), np.array([v], float), lanes,
                        np.array([lane]), np.array([prev], float), params)[0]


def test_target_interpolated_on_lookahead_circle_at_rest():
    # car 0.3 m right of the lane, v = 0: L = 0.5. Points (0,0) 0.30, (0.25,0) 0.39, (0.5,0) 0.58 m
    # away; the target is on segment 1 -> 2 at x with x^2 + 0.3^2 = 0.5^2, i.e. (0.4, 0).
    lanes = PackedLanes([straight_lane()])
    steer, speed, err = pp((0.0, -0.3, 0.0), 0.0, lanes)
    assert err == pytest.approx(2 * 0.3 / 0.5**2)  # 2.4
    # P = 0.6 at rest; D term with previous error 0: 2 * 2.4
    assert steer == pytest.approx(0.6 * 2.4 + 2.0 * 2.4)
    assert speed == pytest.approx(3.0)  # lane speed of point 2, the segment's end


def test_derivative_term_uses_previous_error():
    lanes = PackedLanes([straight_lane()])
    steer, _, err = pp((0.0, -0.3, 0.0), 0.0, lanes, prev=2.4)
    assert err == pytest.approx(2.4)
    assert steer == pytest.approx(0.6 * 2.4)  # no change of error -> no D contribution
    steer2, _, _ = pp((0.0, -0.3, 0.0), 0.0, lanes, prev=3.4)
    assert steer2 == pytest.approx(0.6 * 2.4 + 2.0 * (2.4 - 3.4))


def test_speed_scheduled_lookahead_and_gain():
    # v = 4 m/s: L = 0.5 + 4 * 1/8 = 1.0, P = 0.6 - 4 * 0.2/8 = 0.5; car 0.6 m right of the lane:
    # target at x = 0.8 (0.8^2 + 0.6^2 = 1), on the segment ending at point 4 (x = 1.0).
    lanes = PackedLanes([straight_lane()])
    steer, speed, err = pp((0.0, -0.6, 0.0), 4.0, lanes, prev=1.2)
    assert err == pytest.approx(2 * 0.6 / 1.0)
    assert steer == pytest.approx(0.5 * 1.2)
    assert speed == pytest.approx(5.0)


def test_lane_farther_than_lookahead_uses_actual_target_distance():
    # car 0.8 m right of the lane at rest (L = 0.5): no lane point is within L, the target is the
    # point after the nearest one, (0.25, 0); the curvature is that of the arc through it:
    # 2 * 0.8 / (0.25^2 + 0.8^2) (as the authors' tracker, which divides by the target distance).
    lanes = PackedLanes([straight_lane()])
    _, _, err = pp((0.0, -0.8, 0.0), 0.0, lanes)
    assert err == pytest.approx(2 * 0.8 / (0.25**2 + 0.8**2))


def test_sign_left_positive_and_heading_frame():
    lanes = PackedLanes([straight_lane()])
    # lane to the car's left -> positive; to its right -> negative
    assert pp((0.0, -0.3, 0.0), 0.0, lanes)[0] > 0
    assert pp((0.0, 0.3, 0.0), 0.0, lanes)[0] < 0
    # on the lane, aligned: zero steering
    s, _, e = pp((1.0, 0.0, 0.0), 0.0, lanes)
    assert s == pytest.approx(0.0, abs=1e-12) and e == pytest.approx(0.0, abs=1e-12)
    # on the lane but yawed 0.2 rad to the left: the target lies to the right
    assert pp((1.0, 0.0, 0.2), 0.0, lanes)[0] < 0


def test_rotation_invariance():
    # the same situation rotated by 1 rad about the origin gives the same commands
    base = straight_lane()
    c, s = math.cos(1.0), math.sin(1.0)
    rot = np.array([[c, -s], [s, c]])
    rotated = Lane.from_points(base.xy @ rot.T, speed=np.asarray(base.speed))
    pose = np.array([0.3, -0.3])
    a = pp((pose[0], pose[1], 0.1), 2.0, PackedLanes([base]))
    rp = rot @ pose
    b = pp((rp[0], rp[1], 1.1), 2.0, PackedLanes([rotated]))
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)


def test_lane_index_selects_packed_lane():
    lanes = PackedLanes([straight_lane(0.0), straight_lane(1.0, speed0=10.0)])
    # car at y = 0.7: lane 1 (y = 1) is 0.3 m to the left, lane 0 0.7 m to the right
    s1, v1, e1 = pp((0.0, 0.7, 0.0), 0.0, lanes, lane=1)
    assert e1 == pytest.approx(2.4)
    assert v1 == pytest.approx(12.0)
    s0, _, _ = pp((0.0, 0.7, 0.0), 0.0, lanes, lane=0)
    assert s0 < 0 < s1


def test_wraps_around_the_end_of_a_closed_lane():
    # a circle of radius 5 m with 100 points; car on the last point: the target is past point 0
    th = np.linspace(0, 2 * np.pi, 100, endpoint=False)
    lane = Lane.from_points(np.column_stack([5 * np.cos(th), 5 * np.sin(th)]),
                            speed=np.arange(100, dtype=float))
    yaw = th[-1] + np.pi / 2
    _, speed, err = pp((5 * np.cos(th[-1]), 5 * np.sin(th[-1]), yaw), 0.0, PackedLanes([lane]))
    assert speed in (0.0, 1.0)  # lane speed of point 0 or 1, not of an earlier point
    assert err > 0  # a left (counter-clockwise) curve


def test_vel_scale_and_params_array_order():
    lanes = PackedLanes([straight_lane()])
    _, v, _ = pp((0.0, -0.3, 0.0), 0.0, lanes, params=PurePursuitParams(vel_scale=0.7))
    assert v == pytest.approx(0.7 * 3.0)
    assert PurePursuitParams().as_array().tolist() == [0.5, 1.5, 8.0, 0.4, 0.6, 8.0, 2.0, 1.0]
