"""Pure pursuit with a speed-scheduled lookahead and P/D gains on the curvature error.

This is the "advanced" pure pursuit of the paper's experts and opponent (spec 02):

* lookahead ``L = min_l + v·(max_l − min_l)/l_scale`` (m), proportional gain
  ``P = max_p − v·(max_p − min_p)/p_scale``, derivative gain ``D`` (v = measured speed, m/s);
* target: from the lane point nearest to the car walk forward to the first point at distance
  ``>= L``, then interpolate on the segment from its predecessor to the point at distance exactly
  ``L`` (circle–segment intersection);
* ``error = 2·y/d²`` with ``y`` the lateral offset of the target in the car frame (left positive)
  and ``d`` its distance: ``L``, or more when the whole lane is farther than ``L`` (then the target
  is the point after the nearest one; the authors' tracker also divides by the distance of the
  point it found);
  ``steer = P·error + D·(error − previous_error)``; ``speed = vel_scale ×`` the lane's speed at
  the target point.

Everything is batched over N cars in one numba kernel; lanes are packed into padded arrays so that
cars on different lanes are served by one call (:class:`PackedLanes`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numba as nb
import numpy as np

__all__ = ["PackedLanes", "PurePursuitParams", "pure_pursuit"]


@dataclass(frozen=True)
class PurePursuitParams:
    """Pure-pursuit gains (defaults: the authors' configuration for both paper maps)."""

    min_l: float = 0.5  # m, lookahead at rest
    max_l: float = 1.5  # m
    l_scale: float = 8.0  # m/s, speed at which the lookahead reaches max_l
    min_p: float = 0.4
    max_p: float = 0.6
    p_scale: float = 8.0  # m/s
    d_gain: float = 2.0
    vel_scale: float = 1.0  # multiplies the lane speed

    def as_array(self) -> np.ndarray:
        return np.array(list(asdict(self).values()), dtype=np.float64)


class PackedLanes:
    """K lanes in padded arrays for the kernels: ``xy`` (K, M, 2), ``speed`` (K, M), ``n`` (K,)."""

    def __init__(self, lanes) -> None:
        m = max(len(ln.xy) for ln in lanes)
        k = len(lanes)
        self.xy = np.zeros((k, m, 2))
        self.speed = np.zeros((k, m))
        self.n = np.zeros(k, dtype=np.int64)
        for i, ln in enumerate(lanes):
            n = len(ln.xy)
            self.xy[i, :n] = ln.xy
            self.speed[i, :n] = ln.speed
            self.n[i] = n
        self.lanes = list(lanes)

    def __len__(self) -> int:
        return len(self.lanes)


@nb.njit(cache=True)
def nearest_point(xy: np.ndarray, n: int, x: float, y: float) -> tuple[int, float]:
    """Index of the lane point nearest to (x, y) and its distance (brute force over n points)."""
    best = 0
    best_d2 = math.inf
    for i in range(n):
        dx = xy[i, 0] - x
        dy = xy[i, 1] - y
        d2 = dx * dx + dy * dy
        if d2 < best_d2:
            best_d2 = d2
            best = i
    return best, math.sqrt(best_d2)


@nb.njit(cache=True)
def _target(xy: np.ndarray, n: int, start: int, x: float, y: float, lookahead: float) -> tuple[float, float, int]:
    """Point at distance ``lookahead`` ahead along the lane from index ``start`` (wrapping)."""
    prev = start
    for k in range(1, n + 1):
        i = (start + k) % n
        dx = xy[i, 0] - x
        dy = xy[i, 1] - y
        if dx * dx + dy * dy >= lookahead * lookahead:
            # intersect the circle of radius lookahead with the segment prev -> i
            px, py = xy[prev, 0] - x, xy[prev, 1] - y
            sx, sy = xy[i, 0] - xy[prev, 0], xy[i, 1] - xy[prev, 1]
            a = sx * sx + sy * sy
            b = 2.0 * (px * sx + py * sy)
            c = px * px + py * py - lookahead * lookahead
            t = 1.0
            if a > 0.0:
                disc = b * b - 4.0 * a * c
                if disc >= 0.0:
                    t = (-b + math.sqrt(disc)) / (2.0 * a)
                    t = min(max(t, 0.0), 1.0)
            return xy[prev, 0] + t * sx, xy[prev, 1] + t * sy, i
        prev = i
    return xy[start, 0], xy[start, 1], start


@nb.njit(cache=True)
def _pure_pursuit_kernel(poses: np.ndarray, speeds: np.ndarray, lane_idx: np.ndarray,
                         lanes_xy: np.ndarray, lanes_speed: np.ndarray, lanes_n: np.ndarray,
                         prev_error: np.ndarray, p: np.ndarray, out: np.ndarray) -> None:
    min_l, max_l, l_scale, min_p, max_p, p_scale, d_gain, vel_scale = (
        p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7])
    for k in range(poses.shape[0]):
        x, y, yaw = poses[k, 0], poses[k, 1], poses[k, 2]
        v = speeds[k]
        lane = lane_idx[k]
        xy = lanes_xy[lane]
        n = lanes_n[lane]
        look = min_l + v * (max_l - min_l) / l_scale
        gain = max_p - v * (max_p - min_p) / p_scale
        start, _ = nearest_point(xy, n, x, y)
        tx, ty, ti = _target(xy, n, start, x, y, look)
        dx, dy = tx - x, ty - y
        y_local = -math.sin(yaw) * dx + math.cos(yaw) * dy
        # curvature of the arc through the target: its actual distance, which exceeds the
        # lookahead when the whole lane is farther away than L (e.g. right after a lane switch)
        d2 = max(dx * dx + dy * dy, look * look)
        err = 2.0 * y_local / d2
        out[k, 0] = gain * err + d_gain * (err - prev_error[k])
        out[k, 1] = vel_scale * lanes_speed[lane, ti]
        out[k, 2] = err


def pure_pursuit(poses: np.ndarray, speeds: np.ndarray, lanes: PackedLanes, lane_idx: np.ndarray,
                 prev_error: np.ndarray, params: PurePursuitParams | None = None) -> np.ndarray:
    """Pure-pursuit commands for N cars.

    Args:
        poses: (N, 3) x, y, yaw (m, rad). speeds: (N,) m/s.
        lanes: the packed lanes; ``lane_idx`` (N,) which lane each car follows.
        prev_error: (N,) curvature error of the previous call (for the D term).

    Returns:
        (N, 3): ``steer`` (rad, unclipped), ``speed`` (m/s), ``error`` (to pass back next step).
    """
    poses = np.ascontiguousarray(poses, dtype=np.float64)
    out = np.empty((poses.shape[0], 3))
    _pure_pursuit_kernel(poses, np.ascontiguousarray(speeds, dtype=np.float64),
                         np.ascontiguousarray(lane_idx, dtype=np.int64), lanes.xy, lanes.speed,
                         lanes.n, np.ascontiguousarray(prev_error, dtype=np.float64),
                         (params or PurePursuitParams()).as_array(), out)
    return out
