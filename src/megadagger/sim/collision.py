"""Collision tests: car footprint against the occupancy grid, car against car, and upstream's iTTC.

* ``footprint_hits_wall`` (default): exact overlap test of the car's ``length × width`` rectangle
  with the square cells of the occupancy grid (separating-axis theorem per candidate cell). A
  cheap EDT bound rejects poses that are clearly free. Points off the map count as walls.
* ``rectangles_overlap``: separating-axis test of two oriented rectangles (car–car).
* ``ittc_hits_wall``: f1tenth_gym's instantaneous time-to-collision rule on a scan, kept for
  parity studies: ``ttc_i = (r_i − side_i) / (v cos θ_i)``, collision iff ``0 <= ttc_i < thresh``
  for some beam with ``v cos θ_i > 0``, where ``side_i`` is the distance from the car centre to
  a box of half-length 0.165 m and half-width 0.155 m along beam i. It never fires at rest.

Touching (zero-area contact) is not a collision; any positive-area overlap is.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

__all__ = ["footprint_hits_wall", "ittc_hits_wall", "rectangles_overlap"]

ITTC_HALF_LENGTH = 0.165  # m, half the wheelbase as upstream uses
ITTC_HALF_WIDTH = 0.155  # m
ITTC_THRESHOLD = 0.005  # s


@nb.njit(cache=True, inline="always")
def _project_rect(cx: float, cy: float, c: float, s: float, hl: float, hw: float,
                  ax: float, ay: float) -> tuple[float, float]:
    """Interval of an oriented rectangle's projection on axis (ax, ay)."""
    centre = cx * ax + cy * ay
    extent = hl * abs(c * ax + s * ay) + hw * abs(-s * ax + c * ay)
    return centre - extent, centre + extent


@nb.njit(cache=True)
def rectangles_overlap(x1: float, y1: float, yaw1: float, x2: float, y2: float, yaw2: float,
                       hl: float, hw: float) -> bool:
    """Whether two ``2hl × 2hw`` rectangles centred at the poses overlap with positive area."""
    dx = x2 - x1
    dy = y2 - y1
    if dx * dx + dy * dy >= 4.0 * (hl * hl + hw * hw):
        return False
    c1, s1 = math.cos(yaw1), math.sin(yaw1)
    c2, s2 = math.cos(yaw2), math.sin(yaw2)
    axes = ((c1, s1), (-s1, c1), (c2, s2), (-s2, c2))
    for ax, ay in axes:
        lo1, hi1 = _project_rect(x1, y1, c1, s1, hl, hw, ax, ay)
        lo2, hi2 = _project_rect(x2, y2, c2, s2, hl, hw, ax, ay)
        if hi1 <= lo2 or hi2 <= lo1:
            return False
    return True


@nb.njit(cache=True)
def footprint_hits_wall(x: float, y: float, yaw: float, hl: float, hw: float,
                        occupied: np.ndarray, edt: np.ndarray, ox: float, oy: float,
                        oyaw: float, res: float) -> bool:
    """Whether the ``2hl × 2hw`` rectangle at pose (x, y, yaw) overlaps any occupied cell.

    Works in the map frame, where cells are axis-aligned squares of side ``res``.
    """
    height, width = occupied.shape
    oc = math.cos(oyaw)
    os_ = math.sin(oyaw)
    tx = x - ox
    ty = y - oy
    mx = tx * oc + ty * os_
    my = -tx * os_ + ty * oc
    myaw = yaw - oyaw
    radius = math.sqrt(hl * hl + hw * hw)
    col = int(math.floor(mx / res))
    row = int(math.floor(my / res))
    if 0 <= row < height and 0 <= col < width:
        # The cell centre is within res/sqrt(2) of (mx, my); an occupied cell's nearest point is
        # within res/sqrt(2) of its centre. So EDT - res*sqrt(2) bounds the clearance from below.
        if edt[row, col] - res * 1.4142135623730951 > radius:
            return False
    c = math.cos(myaw)
    s = math.sin(myaw)
    ex = hl * abs(c) + hw * abs(s)  # half extents of the rectangle's bounding box
    ey = hl * abs(s) + hw * abs(c)
    c_lo = int(math.floor((mx - ex) / res))
    c_hi = int(math.floor((mx + ex) / res))
    r_lo = int(math.floor((my - ey) / res))
    r_hi = int(math.floor((my + ey) / res))
    half = 0.5 * res
    for r in range(r_lo, r_hi + 1):
        for cc in range(c_lo, c_hi + 1):
            inside = 0 <= r < height and 0 <= cc < width
            if inside and not occupied[r, cc]:
                continue
            # cell square centre and SAT on the car's two axes (map axes are covered by the bbox)
            qx = (cc + 0.5) * res
            qy = (r + 0.5) * res
            if qx + half <= mx - ex or qx - half >= mx + ex or qy + half <= my - ey or qy - half >= my + ey:
                continue
            separated = False
            for ax, ay, h in ((c, s, hl), (-s, c, hw)):
                centre = (qx - mx) * ax + (qy - my) * ay
                extent = half * (abs(ax) + abs(ay))
                if centre - extent >= h or centre + extent <= -h:
                    separated = True
                    break
            if not separated:
                return True
    return False


@nb.njit(cache=True)
def ittc_hits_wall(ranges: np.ndarray, cos_rel: np.ndarray, sin_rel: np.ndarray, v: float,
                   threshold: float) -> bool:
    """Upstream's iTTC rule on one scan (ranges and relative beam cos/sin (B,), speed v)."""
    if v == 0.0:
        return False
    for b in range(ranges.shape[0]):
        proj = v * cos_rel[b]
        if proj <= 0.0:
            continue
        ac = abs(cos_rel[b])
        as_ = abs(sin_rel[b])
        side = math.inf
        if ac > 1e-12:
            side = ITTC_HALF_LENGTH / ac
        if as_ > 1e-12:
            side = min(side, ITTC_HALF_WIDTH / as_)
        ttc = (ranges[b] - side) / proj
        if 0.0 <= ttc < threshold:
            return True
    return False
