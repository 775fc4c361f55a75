"""One test per collision rule of docs/simulator.md: the state a wall hit leaves, car-car contacts,
per-car reporting, and exact touching on a binary-exact grid."""

from __future__ import annotations

import numpy as np

from megadagger.sim import World, simulate_open_loop
from megadagger.sim.collision import footprint_hits_wall, rectangles_overlap
from megadagger.tracks import OccupancyMap

X, Y, DELTA, V, YAW, YAW_RATE, BETA = range(7)


def room(size: int = 200, res: float = 0.05) -> OccupancyMap:
    occ = np.zeros((size, size), dtype=bool)
    occ[:3, :] = occ[-3:, :] = occ[:, :3] = occ[:, -3:] = True
    return OccupancyMap(occ, res, (0.0, 0.0, 0.0))


ROOM = room()  # 10 m x 10 m, inner wall faces at 0.15 and 9.85 m


def drive_until_wall(stop: bool, pose, cmd, steps: int = 400):
    w = World(ROOM, 1, 1, noise_std=0.0, angles=np.zeros(1), stop_on_wall_collision=stop)
    w.reset(np.array([pose]))
    states = []
    for t in range(steps):
        out = w.step(np.array([[cmd]]))
        states.append(w.state[0, 0].copy())
        if out.wall[0, 0]:
            return t, np.array(states), w
    raise AssertionError("no wall hit")


def test_wall_hit_zeroes_speed_yaw_rate_and_slip_and_keeps_pose_yaw_and_steering():
    # A car that starts at yaw 0.3 rad and turns left (steer 0.15 rad, 4 m/s) towards the
    # right-hand wall. Rule: on the hit step the car stops where it is: v, yaw rate and slip are
    # 0; x, y, steering and yaw are those the step integrated (upstream zeroes the yaw too).
    # The twin world without the stop gives the integrated values for the same step.
    pose, cmd = (8.3, 3.0, 0.3), (0.15, 4.0)
    t_stop, s_stop, w = drive_until_wall(True, pose, cmd)
    t_free, s_free, _ = drive_until_wall(False, pose, cmd)
    assert t_stop == t_free
    hit, free = s_stop[-1], s_free[-1]
    np.testing.assert_array_equal(s_stop[:-1], s_free[:-1])  # identical until the hit
    assert hit[V] == 0.0 and hit[YAW_RATE] == 0.0 and hit[BETA] == 0.0
    assert free[V] > 1.0 and free[YAW_RATE] != 0.0 and free[BETA] != 0.0
    for k in (X, Y, DELTA, YAW):
        assert hit[k] == free[k], k
    assert hit[YAW] > 0.3 + 0.05  # it turned: the kept yaw is neither 0 nor the start yaw
    assert abs(hit[DELTA]) > 0.05
    # it stays flagged while it overlaps the wall, and it does not move on through it
    x_hit = hit[X]
    for _ in range(5):
        out = w.step(np.array([[[0.0, 0.0]]]))
        assert out.wall[0, 0]
    assert abs(w.state[0, 0, X] - x_hit) < 0.01


def test_car_car_contact_flags_both_and_both_keep_driving():
    # Two cars overlapping nose to tail (centres 0.4 m apart < 0.58) on parallel straight paths
    # would collide forever; both are flagged on every step and drive on exactly as if alone.
    w = World(ROOM, 1, 2, noise_std=0.0, angles=np.zeros(1))
    w.reset(np.array([[3.0, 5.0, 0.0], [3.4, 5.0, 0.0]]))
    cmds = np.tile([0.0, 2.0], (30, 1))
    for _ in range(30):
        out = w.step(np.tile([0.0, 2.0], (1, 2, 1)))
        assert out.car[0].tolist() == [True, True] and not out.wall[0].any()
    alone = simulate_open_loop(cmds, pose=(3.0, 5.0, 0.0))[-1]
    alone2 = simulate_open_loop(cmds, pose=(3.4, 5.0, 0.0))[-1]
    np.testing.assert_array_equal(w.state[0, 0], alone)
    np.testing.assert_array_equal(w.state[0, 1], alone2)
    assert w.state[0, 0, V] > 0.5


def test_collisions_are_reported_per_car():
    # car 0 drives into the right wall; car 1 drives along the middle: only car 0 is flagged
    # and stopped
    w = World(ROOM, 1, 2, noise_std=0.0, angles=np.zeros(1))
    w.reset(np.array([[9.0, 5.0, 0.0], [2.0, 2.0, 0.0]]))
    for _ in range(100):
        out = w.step(np.array([[[0.0, 3.0], [0.0, 3.0]]]))
        if out.wall[0, 0]:
            break
    assert out.wall[0].tolist() == [True, False] and out.car[0].tolist() == [False, False]
    assert w.state[0, 0, V] == 0.0 and w.state[0, 1, V] > 0.5


def test_touching_a_wall_exactly_is_not_a_collision():
    # binary-exact grid: cells of 0.125 m, wall cells in column 40 -> x in [5.0, 5.125)
    occ = np.zeros((80, 80), dtype=bool)
    occ[:, 40] = True
    m = OccupancyMap(occ, 0.125, (0.0, 0.0, 0.0))
    hl, hw = 0.25, 0.125

    def hits(x, y, yaw):
        return footprint_hits_wall(x, y, yaw, hl, hw, m.occupied, m.edt, *m.origin, m.resolution)

    assert not hits(4.75, 5.0, 0.0)           # nose at exactly 5.0: touching
    assert hits(4.75 + 2**-20, 5.0, 0.0)       # any overlap is a collision
    assert not hits(5.125 + 0.25, 5.0, 0.0)   # tail exactly on the far face
    assert hits(5.125 + 0.25 - 2**-20, 5.0, 0.0)
    assert not hits(5.0 - 0.125, 5.0, np.pi / 2)  # side-on: the half width touches
    # two cars exactly side by side (centres 2 hw apart) or nose to tail (2 hl) only touch
    assert not rectangles_overlap(0.0, 0.0, 0.0, 0.0, 0.25, 0.0, hl, hw)
    assert not rectangles_overlap(0.0, 0.0, 0.0, 0.5, 0.0, 0.0, hl, hw)
    assert rectangles_overlap(0.0, 0.0, 0.0, 0.5 - 2**-20, 0.0, 0.0, hl, hw)
