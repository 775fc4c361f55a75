"""Collision geometry on hand-made cases."""

from __future__ import annotations

import math

import numpy as np

from megadagger.sim.collision import footprint_hits_wall, ittc_hits_wall, rectangles_overlap
from megadagger.tracks import OccupancyMap

HL, HW = 0.29, 0.155


def _wall_map() -> OccupancyMap:
    occ = np.zeros((100, 100), dtype=bool)
    occ[:, 50] = True  # a one-cell wall spanning map x in [5.0, 5.1)
    return OccupancyMap(occ, 0.1, (0.0, 0.0, 0.0))


def _hits(m: OccupancyMap, x: float, y: float, yaw: float) -> bool:
    return footprint_hits_wall(x, y, yaw, HL, HW, m.occupied, m.edt, *m.origin, m.resolution)


def test_footprint_exact_distances_to_a_wall() -> None:
    m = _wall_map()
    # facing the wall: the front face is at x + 0.29
    assert not _hits(m, 5.0 - HL - 1e-6, 5.0, 0.0)
    assert _hits(m, 5.0 - HL + 1e-3, 5.0, 0.0)
    # side-on: half width 0.155
    assert not _hits(m, 5.0 - HW - 1e-6, 5.0, math.pi / 2)
    assert _hits(m, 5.0 - HW + 1e-3, 5.0, math.pi / 2)
    # beyond the wall on the other side
    assert not _hits(m, 5.1 + HL + 1e-6, 5.0, 0.0)
    assert _hits(m, 5.1 + HL - 1e-3, 5.0, math.pi)


def test_footprint_rotated_corner_reach() -> None:
    m = _wall_map()
    yaw = math.radians(30)
    # the farthest corner in +x is at hl cos + hw sin
    reach = HL * math.cos(yaw) + HW * math.sin(yaw)
    assert not _hits(m, 5.0 - reach - 1e-6, 5.0, yaw)
    assert _hits(m, 5.0 - reach + 1e-3, 5.0, yaw)


def test_off_map_counts_as_wall() -> None:
    m = _wall_map()
    assert _hits(m, -0.1, 5.0, 0.0)
    assert not _hits(m, 2.0, 5.0, 0.0)


def test_rectangles_overlap_cases() -> None:
    assert rectangles_overlap(0, 0, 0, 0.5, 0, 0, HL, HW)  # 0.08 m overlap nose to tail
    assert not rectangles_overlap(0, 0, 0, 0.58 + 1e-6, 0, 0, HL, HW)
    assert not rectangles_overlap(0, 0, 0, 0.58, 0, 0, HL, HW)  # touching is not a collision
    assert not rectangles_overlap(0, 0, 0, 0, 0.31 + 1e-6, 0, HL, HW)
    assert rectangles_overlap(0, 0, 0, 0, 0.30, 0, HL, HW)
    # T-shape: the second car turned 90 degrees touches with its half-width
    assert rectangles_overlap(0, 0, 0, HL + HW - 1e-3, 0, math.pi / 2, HL, HW)
    assert not rectangles_overlap(0, 0, 0, HL + HW + 1e-3, 0, math.pi / 2, HL, HW)
    # diagonal: bounding-circle overlap but separated on a rotated axis
    assert not rectangles_overlap(0, 0, math.pi / 4, 0.45, 0.45, math.pi / 4, HL, HW)


def test_ittc_rule() -> None:
    angles = np.array([-0.1, 0.0, 0.1])
    c, s = np.cos(angles), np.sin(angles)
    far = np.array([5.0, 5.0, 5.0])
    assert not ittc_hits_wall(far, c, s, 5.0, 0.005)
    # 0.165 m side distance straight ahead; range 0.18 at 5 m/s -> ttc = 0.003 s < 0.005
    near = np.array([5.0, 0.18, 5.0])
    assert ittc_hits_wall(near, c, s, 5.0, 0.005)
    assert not ittc_hits_wall(near, c, s, 0.0, 0.005)  # never at rest
    assert not ittc_hits_wall(near, c, s, -5.0, 0.005)  # moving away
