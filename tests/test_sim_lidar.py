"""LiDAR: parity with upstream scans and hand-computed geometry."""

from __future__ import annotations

import numpy as np
import pytest

from megadagger.sim.lidar import beam_angles, scan
from megadagger.tracks import OccupancyMap
from tests.conftest import shared_path


def _box_map(size_cells: int = 160, res: float = 0.05) -> OccupancyMap:
    """A square room with one-cell walls on every side; interior free."""
    occ = np.zeros((size_cells, size_cells), dtype=bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    return OccupancyMap(occ, res, (0.0, 0.0, 0.0))


def _reference():
    return np.load(shared_path("reference", "scans_General1.npz"))


def test_parity_with_upstream_world_angles(general1_map) -> None:
    ref = _reference()
    r = scan(general1_map, ref["poses"], ref["world_beam_angles"], relative=False)
    assert np.abs(r - ref["ranges"]).max() < 1e-6


def test_parity_with_upstream_opponent_raycast(general1_map) -> None:
    # Upstream casts the map on quantised world angles, then the opponent rectangle on the nominal
    # relative angles: reproduce both parts and combine them as upstream does (minimum).
    ref = _reference()
    walls = scan(general1_map, ref["poses"], ref["world_beam_angles"], relative=False)
    empty = OccupancyMap(np.zeros((4, 4), dtype=bool), 100.0, (-200.0, -200.0, 0.0))
    opp = scan(empty, ref["poses"], ref["nominal_relative_angles"], agents=ref["opponent_poses"][:, None, :])
    combined = np.minimum(walls, opp)
    assert np.abs(combined - ref["ranges_with_opponent"]).max() < 1e-6
    assert (opp < 30.0).any()  # the opponent is actually seen


def test_nominal_angles_close_to_upstream(general1_map) -> None:
    ref = _reference()
    r = scan(general1_map, ref["poses"], beam_angles())
    # exact directions differ from upstream's quantised table by <= 0.003 rad: most beams agree
    assert np.median(np.abs(r - ref["ranges"])) < 0.01


def test_beam_layout() -> None:
    a = beam_angles()
    assert a.shape == (1080,)
    assert a[0] == pytest.approx(-2.35) and a[-1] == pytest.approx(2.35)
    assert np.diff(a) == pytest.approx(np.full(1079, 4.7 / 1079))
    assert np.array_equal(beam_angles()[::10], a[np.arange(0, 1080, 10)])


def test_ranges_to_walls_of_a_room_match_geometry() -> None:
    m = _box_map()  # interior spans cells 1..158 -> walls' inner faces at 0.05 and 7.95 m
    pose = np.array([[4.0, 4.0, 0.0]])
    angles = np.array([0.0, np.pi / 2, np.pi, -np.pi / 2])
    r = scan(m, pose, angles)[0]
    # Sphere tracing stops inside the first occupied cell: within one cell of the face.
    expected = np.array([3.95, 3.95, 3.95, 3.95])
    assert np.all(r >= expected - 1e-9) and np.all(r <= expected + 0.05 + 1e-9)


def test_relative_angles_follow_the_yaw() -> None:
    m = _box_map()
    a = scan(m, np.array([[2.0, 4.0, 0.0]]), np.array([0.0]))[0, 0]
    b = scan(m, np.array([[2.0, 4.0, np.pi / 2]]), np.array([-np.pi / 2]))[0, 0]
    c = scan(m, np.array([[2.0, 4.0, 0.3]]), np.array([0.0]), relative=False)[0, 0]
    assert a == pytest.approx(b, abs=1e-9)
    assert a == pytest.approx(c, abs=1e-9)


def test_other_car_is_a_rectangle() -> None:
    m = _box_map()
    pose = np.array([[2.0, 4.0, 0.0]])
    agents = np.array([[[4.0, 4.0, 0.0]]])  # 0.58 x 0.31 car, 2 m ahead, aligned
    r = scan(m, pose, np.array([0.0]), agents=agents)[0, 0]
    assert r == pytest.approx(2.0 - 0.29, abs=1e-9)
    side = np.array([[[4.0, 4.0, np.pi / 2]]])  # turned 90 degrees: half-width faces us
    r2 = scan(m, pose, np.array([0.0]), agents=side)[0, 0]
    assert r2 == pytest.approx(2.0 - 0.155, abs=1e-9)
    miss = scan(m, pose, np.array([0.3]), agents=agents)[0, 0]
    assert miss > 2.5  # a beam 0.3 rad off passes the car


def test_ray_leaving_the_map_returns_max_range() -> None:
    occ = np.zeros((40, 40), dtype=bool)
    occ[:, 0] = True  # only a wall on the left; open to the right
    m = OccupancyMap(occ, 0.1, (0.0, 0.0, 0.0))
    r = scan(m, np.array([[1.0, 2.0, 0.0]]), np.array([0.0, np.pi]), max_range=30.0)[0]
    assert r[0] == 30.0
    assert r[1] == pytest.approx(0.9, abs=0.1 + 1e-9)
    off = scan(m, np.array([[-5.0, 2.0, 0.0]]), np.array([0.0]))[0, 0]
    assert off == 30.0


def test_map_origin_yaw_is_honoured() -> None:
    occ = np.zeros((100, 100), dtype=bool)
    occ[:, 80:84] = True  # a wall from map-x = 8.0 m (cells 80-83; sphere tracing can tunnel 1-cell walls)
    m = OccupancyMap(occ, 0.1, (0.0, 0.0, np.pi / 2))  # map x axis = world y axis
    r = scan(m, np.array([[-5.0, 2.0, np.pi / 2]]), np.array([0.0]))[0, 0]
    assert r == pytest.approx(6.0, abs=0.1 + 1e-9)


def test_noise_statistics_and_independent_streams() -> None:
    m = _box_map()
    poses = np.array([[4.0, 4.0, 0.0], [4.0, 4.0, 0.0]])
    clean = scan(m, poses, beam_angles())
    noisy = scan(m, poses, beam_angles(), noise_std=0.01, rng=np.random.default_rng(3))
    d = noisy - clean
    assert abs(d.std() - 0.01) < 0.001 and abs(d.mean()) < 0.001
    assert not np.allclose(d[0], d[1])  # each scan has its own stream
    again = scan(m, poses, beam_angles(), noise_std=0.01, rng=np.random.default_rng(3))
    assert np.array_equal(noisy, again)


def test_bad_shapes_raise() -> None:
    m = _box_map()
    with pytest.raises(ValueError, match="poses"):
        scan(m, np.zeros(3), np.zeros(2))
    with pytest.raises(ValueError, match="angles"):
        scan(m, np.zeros((2, 3)), np.zeros((3, 4)))
    with pytest.raises(ValueError, match="finite"):
        scan(m, np.array([[np.nan, 0.0, 0.0]]), np.zeros(2))
